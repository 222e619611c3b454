//! The exact centroid engine (docs/src/model.md, "Defuzzification") against an independent
//! quadrature, against scikit-fuzzy's sampled centroid within the discretisation bound
//! derived in docs/src/model.md, and by hand.

use controller::config::fuzzy_from_text;
use controller::fuzzy::{clipped_centroid, Centroid, Shape};
use proptest::prelude::*;
use std::path::Path;

/// ∫x·μ / ∫μ by the midpoint rule on `n` cells: a plain quadrature that knows nothing
/// of break points. Its error is O(h²) per kink and O(h) per jump.
fn quadrature(universe: [f64; 2], sets: &[Shape], cuts: &[f64], n: usize) -> f64 {
    let [lo, hi] = universe;
    let h = (hi - lo) / n as f64;
    let (mut area, mut moment) = (0.0, 0.0);
    for i in 0..n {
        let x = lo + (i as f64 + 0.5) * h;
        let mu = sets.iter().zip(cuts).fold(0.0f64, |m, (s, &y)| m.max(y.min(s.degree(x))));
        area += mu * h;
        moment += x * mu * h;
    }
    if area == 0.0 {
        0.0
    } else {
        moment / area
    }
}

fn exact(universe: [f64; 2], sets: &[Shape], cuts: &[f64]) -> f64 {
    clipped_centroid(Centroid::Exact, universe, 0, sets, cuts)
}

#[test]
fn centroids_by_hand() {
    let u = [0.0, 100.0];
    let vs = Shape::Triangle([-25.0, 0.0, 25.0]);
    let s = Shape::Triangle([0.0, 25.0, 50.0]);
    let m = Shape::Triangle([25.0, 50.0, 75.0]);
    // The half triangle left in the universe: a right triangle, centroid at a third.
    assert!((exact(u, &[vs], &[1.0]) - 25.0 / 3.0).abs() < 1e-12);
    // A symmetric clipped triangle: its middle; two equal neighbours: their middle.
    assert!((exact(u, &[s], &[0.3]) - 25.0).abs() < 1e-12);
    assert!((exact(u, &[s, m], &[0.5, 0.5]) - 37.5).abs() < 1e-12);
    // A rectangle from a trapezoid with vertical sides: its middle.
    assert!((exact(u, &[Shape::Trapezoid([10.0, 10.0, 30.0, 30.0])], &[0.7]) - 20.0).abs() < 1e-12);
    // Nothing fired: 0, as scikit-fuzzy.
    assert_eq!(exact(u, &[s, m], &[0.0, 0.0]), 0.0);
    // S clipped at 1 (a full triangle, area 25, moment 25·25) and M clipped at 0.5
    // beyond S's falling edge: M's part right of x = 37.5, where S has fallen to 0.5, is
    // the trapezoid from 37.5 to 75 under min(0.5, M): area 0.5·(62.5 − 37.5) + 0.5·0.5·12.5
    // = 15.625, first moment 0.5·∫_{37.5}^{62.5} x dx + ∫_{62.5}^{75} x (75 − x)/25 dx.
    let right_area = 12.5 + 3.125;
    let right_moment = 0.5 * (62.5f64.powi(2) - 37.5f64.powi(2)) / 2.0 + {
        let f = |x: f64| (75.0 * x * x / 2.0 - x * x * x / 3.0) / 25.0;
        f(75.0) - f(62.5)
    };
    // S's own part left of 37.5: the triangle minus its tail right of 37.5 under 0.5.
    let tail_area = 0.5 * 12.5 * 0.5;
    let tail_moment = {
        let f = |x: f64| (50.0 * x * x / 2.0 - x * x * x / 3.0) / 25.0;
        f(50.0) - f(37.5)
    };
    let want = (25.0 * 25.0 - tail_moment + right_moment) / (25.0 - tail_area + right_area);
    let got = exact(u, &[s, m], &[1.0, 0.5]);
    assert!((got - want).abs() < 1e-12, "got {got}, by hand {want}");
}

fn shape() -> impl Strategy<Value = Shape> {
    // Corners anywhere around the universe [−10, 10], in order; some of zero width.
    let corner = prop_oneof![4 => -15.0..15.0f64, 1 => Just(0.0)];
    prop_oneof![
        prop::array::uniform3(corner.clone()).prop_map(|mut p| {
            p.sort_by(f64::total_cmp);
            Shape::Triangle(p)
        }),
        prop::array::uniform4(corner).prop_map(|mut p| {
            p.sort_by(f64::total_cmp);
            Shape::Trapezoid(p)
        }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    /// Any sets, overlapping or not, more of them than the engine keeps on the stack:
    /// the exact centroid agrees with a fine quadrature.
    #[test]
    fn exact_centroid_equals_a_fine_quadrature(
        sets_and_cuts in prop::collection::vec((shape(), prop_oneof![3 => 0.0..=1.0f64, 1 => Just(0.0)]), 1..7)
    ) {
        let (sets, cuts): (Vec<Shape>, Vec<f64>) = sets_and_cuts.into_iter().unzip();
        let u = [-10.0, 10.0];
        let n = 200_000;
        let got = exact(u, &sets, &cuts);
        let want = quadrature(u, &sets, &cuts, n);
        // The quadrature's own error. A set whose edge has zero width jumps by up to its
        // cut at that corner, which costs the midpoint rule up to h/2 of area there
        // (times |x| ≤ 10 of moment). A kink where the slope changes by Δm costs at most
        // Δm·h²/8: an edge of width w has slope 1/w and two kinks (at its foot and at
        // its cut); a crossing of two sets changes the slope by at most twice the
        // steepest edge's, and there are at most 4 per pair. An edge narrower than a
        // cell costs no more than a jump.
        let area = quadrature_area(u, &sets, &cuts, n);
        let h = 20.0 / n as f64;
        let mut steepest = 1.0 / 30.0f64;
        let edges: f64 = sets
            .iter()
            .zip(&cuts)
            .map(|(s, &y)| {
                let c = s.corners();
                [c[1] - c[0], c[c.len() - 1] - c[c.len() - 2]]
                    .into_iter()
                    .map(|w| {
                        if w <= h {
                            y * h / 2.0
                        } else {
                            steepest = steepest.max(1.0 / w);
                            2.0 * (1.0 / w) * h * h / 8.0
                        }
                    })
                    .sum::<f64>()
            })
            .sum();
        let crossings = 4.0 * sets.len().pow(2) as f64 * 2.0 * steepest * h * h / 8.0;
        let area_error = edges + crossings;
        let tol = if area > 1e-3 { 1e-9 + 2.0 * 10.0 * area_error / (area - area_error) } else { 20.0 };
        prop_assert!(got.is_finite());
        prop_assert!((got - want).abs() <= tol, "exact {got}, quadrature {want}, tolerance {tol}, area {area}");
    }
}

fn quadrature_area(universe: [f64; 2], sets: &[Shape], cuts: &[f64], n: usize) -> f64 {
    let [lo, hi] = universe;
    let h = (hi - lo) / n as f64;
    (0..n)
        .map(|i| {
            let x = lo + (i as f64 + 0.5) * h;
            sets.iter().zip(cuts).fold(0.0f64, |m, (s, &y)| m.max(y.min(s.degree(x)))) * h
        })
        .sum()
}

/// docs/src/model.md, "Defuzzification": for Table 1 (outputs on [0, 100] sampled every
/// h = 0.1, edges of slope ±1/25, inputs a partition of unity so the strongest cut is
/// at least 1/2, the smallest clipped set then has area A_min = 9.375, at most one
/// kink per output between samples with a change of slope of at most 2/25)
/// |exact − sampled| ≤ W·E/(A_min − E), E = Δs·h²/8, W = 100.
#[test]
fn exact_and_sampled_engines_differ_by_no_more_than_the_discretisation_bound() {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/fuzzy/table1.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    let mut exact = fuzzy_from_text(&file, &text).unwrap().with_centroid(Centroid::Exact);
    let mut sampled = exact.clone().with_centroid(Centroid::Sampled);
    let (width, h, slope_change, a_min) = (100.0, 0.1, 2.0 / 25.0, 9.375);
    let e = slope_change * h * h / 8.0;
    let bound = width * e / (a_min - e);
    // A fixed-seed generator: 10⁵ inputs over the universe [0, 4] and beyond it.
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut worst: f64 = 0.0;
    for i in 0..100_000 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let s = if i % 1000 == 0 { (i / 1000) as f64 * 0.05 } else { (x >> 11) as f64 / (1u64 << 53) as f64 * 5.0 };
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        exact.evaluate(&[s], &mut a);
        sampled.evaluate(&[s], &mut b);
        for k in 0..2 {
            let d = (a[k] - b[k]).abs();
            assert!(d <= bound, "|s| = {s}: exact {} and sampled {} differ by {d} > {bound}", a[k], b[k]);
            worst = worst.max(d);
        }
    }
    println!("largest difference {worst:.3e}, bound {bound:.3e}");
}
