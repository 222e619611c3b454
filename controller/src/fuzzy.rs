//! A small, general Mamdani fuzzy inference engine.
//!
//! Triangular and trapezoidal membership functions, AND = min, min implication, max
//! aggregation and centroid defuzzification. Two centroid engines ([`Centroid`]):
//! - [`Centroid::Exact`], the default: the exact integral of the aggregate, which is
//!   piecewise linear (docs/src/model.md, "Defuzzification");
//! - [`Centroid::Sampled`], the reference: scikit-fuzzy's discrete centroid over the
//!   sampled output universe, computed the way scikit-fuzzy computes it (checked
//!   against it in `controller/tests/skfuzzy_reference.rs`).
//!
//! Built from a [`FuzzyConfig`] (TOML). Use: [`Mamdani::try_from`] a config once, then
//! [`Mamdani::evaluate`] per step; after the first steps it does not allocate.

use params::{Checker, ParamErrors};
use serde::Deserialize;

/// A membership function with skfuzzy's `trimf`/`trapmf` semantics.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum Shape {
    /// Feet at a and c, peak at b (a ≤ b ≤ c).
    Triangle([f64; 3]),
    /// Feet at a and d, plateau from b to c (a ≤ b ≤ c ≤ d).
    Trapezoid([f64; 4]),
}

impl Shape {
    /// The corner points, in order.
    pub fn corners(&self) -> &[f64] {
        match self {
            Shape::Triangle(p) => p,
            Shape::Trapezoid(p) => p,
        }
    }

    /// Where the rising and the falling edge reach `level` in (0, 1] (none for an edge
    /// of zero width).
    fn level_crossings(&self, level: f64) -> [Option<f64>; 2] {
        let (a, b, c, d) = match *self {
            Shape::Triangle([a, b, c]) => (a, b, b, c),
            Shape::Trapezoid([a, b, c, d]) => (a, b, c, d),
        };
        [(a < b).then_some(a + level * (b - a)), (c < d).then_some(d - level * (d - c))]
    }

    /// Degree of membership of `x`.
    pub fn degree(&self, x: f64) -> f64 {
        match *self {
            Shape::Triangle([a, b, c]) => tri(x, a, b, c),
            Shape::Trapezoid([a, b, c, d]) => {
                // skfuzzy.trapmf: a triangle [a, b, b] left of b, [c, c, d] right of c.
                if x < a || x > d {
                    0.0
                } else if x <= b {
                    tri(x, a, b, b)
                } else if x >= c {
                    tri(x, c, c, d)
                } else {
                    1.0
                }
            }
        }
    }

    fn is_ordered(&self) -> bool {
        match self {
            Shape::Triangle(p) => p.windows(2).all(|w| w[0] <= w[1]) && p.iter().all(|v| v.is_finite()),
            Shape::Trapezoid(p) => p.windows(2).all(|w| w[0] <= w[1]) && p.iter().all(|v| v.is_finite()),
        }
    }
}

fn tri(x: f64, a: f64, b: f64, c: f64) -> f64 {
    // skfuzzy.trimf, point by point.
    if x == b {
        1.0
    } else if a != b && a < x && x < b {
        (x - a) / (b - a)
    } else if b != c && b < x && x < c {
        (c - x) / (c - b)
    } else {
        0.0
    }
}

/// Raw configuration of a fuzzy system (stage one).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FuzzyConfig {
    pub input: Vec<VariableConfig>,
    pub output: Vec<OutputConfig>,
    pub rule: Vec<RuleConfig>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetConfig {
    pub name: String,
    #[serde(flatten)]
    pub shape: Shape,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariableConfig {
    pub name: String,
    /// Inputs outside `[lo, hi]` are clamped into it.
    pub universe: [f64; 2],
    pub sets: Vec<SetConfig>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputConfig {
    pub name: String,
    pub universe: [f64; 2],
    /// Number of evenly spaced samples of the universe used by the sampled centroid
    /// ([`Centroid::Sampled`]; the exact one does not sample).
    #[serde(default = "default_samples")]
    pub samples: usize,
    pub sets: Vec<SetConfig>,
}

fn default_samples() -> usize {
    1001
}

/// How the crisp output is computed from the aggregate of the clipped output sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Centroid {
    /// The exact centroid of the piecewise-linear aggregate: its area and first moment
    /// integrated piece by piece between its break points (docs/src/model.md,
    /// "Defuzzification").
    #[default]
    Exact,
    /// scikit-fuzzy's discrete centroid over the output's `samples` points: the
    /// reference the exact engine is checked against.
    Sampled,
}

/// `if = [["input", "SET"], ...]` (AND of all), `then = [["output", "SET"], ...]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuleConfig {
    #[serde(rename = "if")]
    pub antecedent: Vec<[String; 2]>,
    #[serde(rename = "then")]
    pub consequent: Vec<[String; 2]>,
}

#[derive(Debug, Clone)]
struct Input {
    name: String,
    lo: f64,
    hi: f64,
    sets: Vec<Shape>,
}

#[derive(Debug, Clone)]
struct Output {
    name: String,
    lo: f64,
    hi: f64,
    sets: Vec<Shape>,
    /// An earlier output with the same universe, samples and sets (Table 1's k1 and
    /// k2): when its cuts are the same too, so is the crisp value.
    same_as: Option<usize>,
    xs: Vec<f64>,
    /// `set_mf[set][j]`: membership of sample j in each set, precomputed.
    set_mf: Vec<Vec<f64>>,
}

#[derive(Debug, Clone)]
struct Rule {
    antecedent: Vec<(usize, usize)>,
    consequent: Vec<(usize, usize)>,
}

/// A checked Mamdani system (stage two), ready to evaluate.
#[derive(Debug, Clone)]
pub struct Mamdani {
    inputs: Vec<Input>,
    outputs: Vec<Output>,
    rules: Vec<Rule>,
    firing: Vec<f64>,
    cuts: Vec<f64>,
    crossings: Vec<(usize, f64)>,
    /// Break points of the aggregate, for the exact centroid.
    breaks: Vec<f64>,
    centroid: Centroid,
    /// One crisp value per output, for [`Mamdani::evaluate_in_place`].
    crisp: Vec<f64>,
}

/// Result of one evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    /// At least one input was outside its universe and was clamped.
    pub input_clamped: bool,
}

impl TryFrom<&FuzzyConfig> for Mamdani {
    type Error = ParamErrors;

    fn try_from(cfg: &FuzzyConfig) -> Result<Self, ParamErrors> {
        let mut c = Checker::new();
        c.require(!cfg.input.is_empty(), "input", "[]", "at least one input variable");
        c.require(!cfg.output.is_empty(), "output", "[]", "at least one output variable");
        c.require(!cfg.rule.is_empty(), "rule", "[]", "at least one rule");
        let inputs: Vec<Input> = cfg.input.iter().map(|v| check_input(&mut c, v)).collect();
        let mut outputs: Vec<Output> = cfg.output.iter().map(|v| check_output(&mut c, v)).collect();
        for o in 1..outputs.len() {
            let same = |p: &Output| p.lo == outputs[o].lo && p.hi == outputs[o].hi && p.sets == outputs[o].sets;
            outputs[o].same_as = outputs[..o].iter().position(|p| same(p) && p.xs == outputs[o].xs);
        }
        let rules: Vec<Rule> = cfg.rule.iter().enumerate().map(|(i, r)| check_rule(&mut c, cfg, i, r)).collect();
        let max_sets = outputs.iter().map(|o| o.set_mf.len()).max().unwrap_or(0);
        let (n_rules, n_outputs) = (rules.len(), outputs.len());
        let max_sets = max_sets.max(1);
        c.finish(Mamdani {
            inputs,
            outputs,
            rules,
            firing: vec![0.0; n_rules],
            cuts: vec![0.0; max_sets * n_outputs],
            crossings: Vec::with_capacity(4 * max_sets),
            breaks: Vec::with_capacity(2 + 6 * max_sets),
            centroid: Centroid::default(),
            crisp: vec![0.0; n_outputs],
        })
    }
}

/// The largest magnitude of a universe bound: beyond it the sampled universe's width
/// and the centroid's sums overflow (±1e308 gave all-zero gains).
pub const MAX_UNIVERSE: f64 = 1e9;

fn check_universe(c: &mut Checker, key: &str, u: [f64; 2]) {
    let ok = u.iter().all(|b| b.is_finite() && b.abs() <= MAX_UNIVERSE) && u[0] < u[1];
    c.require(
        ok,
        &format!("{key}.universe"),
        format!("{u:?}"),
        &format!("[lo, hi] with lo < hi, |lo|, |hi| ≤ {MAX_UNIVERSE:e}"),
    );
}

fn check_shapes(c: &mut Checker, var: &str, sets: &[SetConfig]) -> Vec<Shape> {
    c.require(!sets.is_empty(), &format!("{var}.sets"), "[]", "at least one set");
    for s in sets {
        c.require(
            s.shape.is_ordered(),
            &format!("{var}.sets.{}", s.name),
            format!("{:?}", s.shape),
            "finite corner points in non-decreasing order",
        );
    }
    sets.iter().map(|s| s.shape).collect()
}

fn check_input(c: &mut Checker, v: &VariableConfig) -> Input {
    let key = format!("input.{}", v.name);
    check_universe(c, &key, v.universe);
    Input { name: v.name.clone(), lo: v.universe[0], hi: v.universe[1], sets: check_shapes(c, &key, &v.sets) }
}

fn check_output(c: &mut Checker, v: &OutputConfig) -> Output {
    let key = format!("output.{}", v.name);
    check_universe(c, &key, v.universe);
    c.int_range(&format!("{key}.samples"), v.samples as u64, 2, 100_000);
    let n = v.samples.max(2);
    let [lo, hi] = v.universe;
    // numpy.linspace: j·step + lo, the last sample exactly hi.
    let step = (hi - lo) / (n - 1) as f64;
    let xs: Vec<f64> = (0..n).map(|j| if j + 1 == n { hi } else { j as f64 * step + lo }).collect();
    let sets = check_shapes(c, &key, &v.sets);
    let set_mf = sets.iter().map(|s| xs.iter().map(|&x| s.degree(x)).collect()).collect();
    Output { name: v.name.clone(), lo, hi, sets, same_as: None, xs, set_mf }
}

/// The (variable, set) indices of a rule term `[variable, set]` among `vars` (names
/// and set names), of `kind` "input" or "output".
fn lookup(
    c: &mut Checker,
    key: &str,
    vars: &[(&str, Vec<&str>)],
    term: &[String; 2],
    kind: &str,
) -> Option<(usize, usize)> {
    let Some(var) = vars.iter().position(|(n, _)| *n == term[0]) else {
        let names: Vec<&str> = vars.iter().map(|(n, _)| *n).collect();
        c.require(false, key, &term[0], &format!("the name of an {kind} variable ({})", names.join(", ")));
        return None;
    };
    let set_names = &vars[var].1;
    let Some(set) = set_names.iter().position(|n| *n == term[1]) else {
        c.require(false, key, &term[1], &format!("a set of {} ({})", term[0], set_names.join(", ")));
        return None;
    };
    Some((var, set))
}

fn check_rule(c: &mut Checker, cfg: &FuzzyConfig, i: usize, r: &RuleConfig) -> Rule {
    let key = format!("rule[{i}]");
    let terms = !r.antecedent.is_empty() && !r.consequent.is_empty();
    c.require(terms, &key, "empty", "a rule with at least one `if` and one `then` term");
    fn sets(v: &[SetConfig]) -> Vec<&str> {
        v.iter().map(|s| s.name.as_str()).collect()
    }
    let ins: Vec<(&str, Vec<&str>)> = cfg.input.iter().map(|v| (v.name.as_str(), sets(&v.sets))).collect();
    let outs: Vec<(&str, Vec<&str>)> = cfg.output.iter().map(|v| (v.name.as_str(), sets(&v.sets))).collect();
    let (if_key, then_key) = (format!("{key}.if"), format!("{key}.then"));
    Rule {
        antecedent: r.antecedent.iter().filter_map(|p| lookup(c, &if_key, &ins, p, "input")).collect(),
        consequent: r.consequent.iter().filter_map(|p| lookup(c, &then_key, &outs, p, "output")).collect(),
    }
}

impl Mamdani {
    /// The same system with centroid engine `centroid`.
    pub fn with_centroid(mut self, centroid: Centroid) -> Self {
        self.centroid = centroid;
        self
    }

    pub fn centroid(&self) -> Centroid {
        self.centroid
    }

    pub fn input_names(&self) -> impl Iterator<Item = &str> {
        self.inputs.iter().map(|i| i.name.as_str())
    }

    pub fn output_names(&self) -> impl Iterator<Item = &str> {
        self.outputs.iter().map(|o| o.name.as_str())
    }

    /// Index of an output by name.
    pub fn output_index(&self, name: &str) -> Option<usize> {
        self.outputs.iter().position(|o| o.name == name)
    }

    /// Index of an input by name.
    pub fn input_index(&self, name: &str) -> Option<usize> {
        self.inputs.iter().position(|o| o.name == name)
    }

    /// Evaluates the system: `inputs` in declaration order, crisp `outputs` written in
    /// declaration order. An output no rule fires for is 0 (skfuzzy's 0/eps).
    ///
    /// # Panics
    /// If the slice lengths differ from the number of variables (a programming error).
    pub fn evaluate(&mut self, inputs: &[f64], outputs: &mut [f64]) -> Evaluation {
        assert_eq!(inputs.len(), self.inputs.len(), "one value per fuzzy input");
        assert_eq!(outputs.len(), self.outputs.len(), "one slot per fuzzy output");
        let mut input_clamped = false;
        for (rule, firing) in self.rules.iter().zip(self.firing.iter_mut()) {
            *firing = rule.antecedent.iter().fold(1.0f64, |acc, &(var, set)| {
                let input = &self.inputs[var];
                let raw = inputs[var];
                // NaN is clamped to the lower edge: the engine never produces NaN.
                let x = if raw.is_nan() { input.lo } else { raw.clamp(input.lo, input.hi) };
                input_clamped |= x != raw;
                acc.min(input.sets[set].degree(x))
            });
        }
        let stride = self.cuts.len() / self.outputs.len();
        for (o, output) in self.outputs.iter().enumerate() {
            // Cut level of each set: the strongest rule concluding it (max accumulation).
            let (done, rest) = self.cuts.split_at_mut(o * stride);
            let cuts = &mut rest[..output.set_mf.len()];
            cuts.fill(0.0);
            for (rule, &firing) in self.rules.iter().zip(self.firing.iter()) {
                for &(_, set) in rule.consequent.iter().filter(|(var, _)| *var == o) {
                    cuts[set] = cuts[set].max(firing);
                }
            }
            if let Some(p) = output.same_as {
                if done[p * stride..p * stride + cuts.len()] == *cuts {
                    outputs[o] = outputs[p];
                    continue;
                }
            }
            outputs[o] = match self.centroid {
                Centroid::Exact => exact_centroid(output.lo, output.hi, &output.sets, cuts, &mut self.breaks),
                Centroid::Sampled => centroid_of_cuts(&output.xs, &output.set_mf, cuts, &mut self.crossings),
            };
        }
        Evaluation { input_clamped }
    }
}

impl Mamdani {
    /// Like [`Mamdani::evaluate`], into the system's own buffer: any number of
    /// outputs, no allocation. The crisp outputs in declaration order.
    pub fn evaluate_in_place(&mut self, inputs: &[f64]) -> (Evaluation, &[f64]) {
        let mut crisp = std::mem::take(&mut self.crisp);
        let e = self.evaluate(inputs, &mut crisp);
        self.crisp = crisp;
        (e, &self.crisp)
    }
}

/// The aggregated output of clipped sets, defuzzified by centroid the way
/// scikit-fuzzy's control API does it: the sampled universe is refined with the points
/// where each set crosses its own cut level (`_interp_universe_fast`), each set is
/// interpolated there (`np.interp`), clipped (min) and aggregated (max), and the
/// centroid of the piecewise-linear result is taken ([`centroid_segments`]).
fn centroid_of_cuts(xs: &[f64], set_mf: &[Vec<f64>], cuts: &[f64], crossings: &mut Vec<(usize, f64)>) -> f64 {
    // Only sets with a positive cut contribute (min(0, μ) = 0); usually two of them.
    let mut active: [(&[f64], f64); 16] = [(&[], 0.0); 16];
    let mut n = 0;
    for (mf, &y) in set_mf.iter().zip(cuts) {
        if y > 0.0 {
            if n == active.len() {
                return centroid_of_cuts_slow(xs, set_mf, cuts, crossings);
            }
            active[n] = (mf.as_slice(), y);
            n += 1;
        }
    }
    centroid_of_active(xs, &active[..n], crossings)
}

#[cold]
fn centroid_of_cuts_slow(xs: &[f64], set_mf: &[Vec<f64>], cuts: &[f64], crossings: &mut Vec<(usize, f64)>) -> f64 {
    let active: Vec<(&[f64], f64)> =
        set_mf.iter().zip(cuts).filter(|(_, &y)| y > 0.0).map(|(m, &y)| (m.as_slice(), y)).collect();
    centroid_of_active(xs, &active, crossings)
}

fn centroid_of_active(xs: &[f64], active: &[(&[f64], f64)], crossings: &mut Vec<(usize, f64)>) -> f64 {
    crossings.clear();
    for &(mf, y) in active {
        for j in 0..xs.len() - 1 {
            if (mf[j] >= y) != (mf[j + 1] >= y) {
                let c = xs[j] + (y - mf[j]) * (xs[j + 1] - xs[j]) / (mf[j + 1] - mf[j]);
                if c != xs[j] && c != xs[j + 1] {
                    crossings.push((j, c));
                }
            }
        }
    }
    crossings.sort_unstable_by(|a, b| a.1.total_cmp(&b.1));
    crossings.dedup_by(|a, b| a.1 == b.1);
    let agg_at_sample = |j: usize| active.iter().fold(0.0f64, |m, &(mf, y)| m.max(y.min(mf[j])));
    let agg_between = |j: usize, x: f64| {
        active.iter().fold(0.0f64, |m, &(mf, y)| {
            let slope = (mf[j + 1] - mf[j]) / (xs[j + 1] - xs[j]);
            m.max(y.min(slope * (x - xs[j]) + mf[j]))
        })
    };
    let mut points = crossings.iter().peekable();
    let mut acc = CentroidAcc::default();
    let mut prev = (xs[0], agg_at_sample(0));
    for j in 0..xs.len() - 1 {
        while let Some(&&(seg, x)) = points.peek() {
            if seg != j {
                break;
            }
            let p = (x, agg_between(j, x));
            acc.segment(prev, p);
            prev = p;
            points.next();
        }
        let p = (xs[j + 1], agg_at_sample(j + 1));
        acc.segment(prev, p);
        prev = p;
    }
    acc.value()
}

/// The crisp value of the output sets `sets` on `universe` clipped at `cuts` (one per
/// set, in [0, 1]) and aggregated by max, by engine `centroid` (`samples`: the sampled
/// engine's number of points). For checking and studying the engines; it allocates.
pub fn clipped_centroid(centroid: Centroid, universe: [f64; 2], samples: usize, sets: &[Shape], cuts: &[f64]) -> f64 {
    assert_eq!(sets.len(), cuts.len(), "one cut per set");
    let [lo, hi] = universe;
    match centroid {
        Centroid::Exact => exact_centroid(lo, hi, sets, cuts, &mut Vec::new()),
        Centroid::Sampled => {
            let n = samples.max(2);
            let step = (hi - lo) / (n - 1) as f64;
            let xs: Vec<f64> = (0..n).map(|j| if j + 1 == n { hi } else { j as f64 * step + lo }).collect();
            let set_mf: Vec<Vec<f64>> = sets.iter().map(|s| xs.iter().map(|&x| s.degree(x)).collect()).collect();
            centroid_of_cuts(&xs, &set_mf, cuts, &mut Vec::new())
        }
    }
}

/// The exact centroid of μ(x) = max_i min(cut_i, set_i(x)) over [lo, hi]
/// (docs/src/model.md, "Defuzzification"). Every clipped set is linear between its corners
/// and the points where its edges reach its cut, so the aggregate is linear between
/// those break points except where two clipped sets cross; those crossings are found
/// interval by interval. On each linear piece from (x1, y1) to (x2, y2) the area is
/// (x2 − x1)(y1 + y2)/2 and the first moment (x2 − x1)(x1(2y1 + y2) + x2(y1 + 2y2))/6.
/// No fired rule: 0, as scikit-fuzzy's 0/eps.
fn exact_centroid(lo: f64, hi: f64, sets: &[Shape], cuts: &[f64], breaks: &mut Vec<f64>) -> f64 {
    // Usually two sets have fired; with at most four, every interval has at most six
    // crossings of clipped sets, and everything fits on the stack.
    let mut active: [(Shape, f64); MAX_FAST_SETS] = [(Shape::Triangle([0.0; 3]), 0.0); MAX_FAST_SETS];
    let mut n = 0;
    let mut points = [0.0f64; 2 + 6 * MAX_FAST_SETS];
    points[..2].copy_from_slice(&[lo, hi]);
    let mut m = 2;
    for (shape, &y) in sets.iter().zip(cuts).filter(|(_, &y)| y > 0.0) {
        if n == MAX_FAST_SETS {
            return exact_centroid_many(lo, hi, sets, cuts, breaks);
        }
        active[n] = (*shape, y);
        n += 1;
        for x in shape.corners().iter().copied().chain(shape.level_crossings(y).into_iter().flatten()) {
            if lo < x && x < hi {
                points[m] = x;
                m += 1;
            }
        }
    }
    if n == 0 {
        return 0.0;
    }
    let points = &mut points[..m];
    insertion_sort(points);
    let active = &active[..n];
    let mut acc = Moments::default();
    let mut lines = [(0.0, 0.0); MAX_FAST_SETS];
    for w in points.windows(2) {
        let (p, q) = (w[0], w[1]);
        if q <= p || !clipped_lines(active, p, q, &mut lines[..n]) {
            continue;
        }
        let lines = &lines[..n];
        let mut kinks = [1.0f64; MAX_FAST_SETS * (MAX_FAST_SETS - 1) / 2 + 1];
        let mut k = 0;
        for i in 0..n {
            for j in i + 1..n {
                if let Some(t) = crossing(lines[i], lines[j]) {
                    kinks[k] = t;
                    k += 1;
                }
            }
        }
        // The last entry stays 1.0: the interval's end.
        insertion_sort(&mut kinks[..k]);
        acc.max_of_lines(p, q, lines, &kinks[..=k]);
    }
    acc.centroid()
}

/// Sorts a short slice of numbers (no NaN: the corners are checked finite).
fn insertion_sort(v: &mut [f64]) {
    for i in 1..v.len() {
        let x = v[i];
        let mut j = i;
        while j > 0 && v[j - 1] > x {
            v[j] = v[j - 1];
            j -= 1;
        }
        v[j] = x;
    }
}

const MAX_FAST_SETS: usize = 4;

/// Each clipped set's one-sided values at p and q, from two inner points (it is linear
/// on (p, q); a set whose edge has zero width jumps at its corner). False when all are 0.
fn clipped_lines(active: &[(Shape, f64)], p: f64, q: f64, lines: &mut [(f64, f64)]) -> bool {
    let (m1, m2) = (p + 0.25 * (q - p), p + 0.75 * (q - p));
    let mut any = false;
    for (line, (shape, y)) in lines.iter_mut().zip(active) {
        let (v1, v2) = (y.min(shape.degree(m1)), y.min(shape.degree(m2)));
        *line = ((1.5 * v1 - 0.5 * v2).max(0.0), (1.5 * v2 - 0.5 * v1).max(0.0));
        any |= v1 > 0.0 || v2 > 0.0;
    }
    any
}

/// Where, as a fraction of the interval, two lines given by their end values cross
/// strictly inside it.
fn crossing(a: (f64, f64), b: (f64, f64)) -> Option<f64> {
    let (d0, d1) = (a.0 - b.0, a.1 - b.1);
    ((d0 < 0.0 && d1 > 0.0) || (d0 > 0.0 && d1 < 0.0)).then(|| d0 / (d0 - d1))
}

/// Area and first moment of a piecewise-linear function.
#[derive(Default)]
struct Moments {
    area: f64,
    moment: f64,
}

impl Moments {
    fn piece(&mut self, (x1, y1): (f64, f64), (x2, y2): (f64, f64)) {
        self.area += 0.5 * (x2 - x1) * (y1 + y2);
        self.moment += (x2 - x1) * (x1 * (2.0 * y1 + y2) + x2 * (y1 + 2.0 * y2)) / 6.0;
    }

    /// The max of `lines` on [p, q], linear between the fractions `ts` (sorted, the
    /// last 1).
    fn max_of_lines(&mut self, p: f64, q: f64, lines: &[(f64, f64)], ts: &[f64]) {
        let at = |t: f64| lines.iter().fold(0.0f64, |m, &(a, b)| m.max(a + t * (b - a)));
        let mut prev = (p, at(0.0));
        for &t in ts {
            let next = (p + t * (q - p), at(t));
            self.piece(prev, next);
            prev = next;
        }
    }

    fn centroid(&self) -> f64 {
        self.moment / self.area.max(f64::EPSILON)
    }
}

/// [`exact_centroid`] for more than [`MAX_FAST_SETS`] fired sets (many overlapping
/// sets), on the heap.
#[cold]
fn exact_centroid_many(lo: f64, hi: f64, sets: &[Shape], cuts: &[f64], breaks: &mut Vec<f64>) -> f64 {
    let active: Vec<(Shape, f64)> = sets.iter().zip(cuts).filter(|(_, &y)| y > 0.0).map(|(s, &y)| (*s, y)).collect();
    breaks.clear();
    breaks.extend_from_slice(&[lo, hi]);
    for (shape, y) in &active {
        let inside = |x: &f64| lo < *x && *x < hi;
        breaks.extend(shape.corners().iter().copied().filter(inside));
        breaks.extend(shape.level_crossings(*y).into_iter().flatten().filter(inside));
    }
    breaks.sort_unstable_by(f64::total_cmp);
    let mut acc = Moments::default();
    let mut lines = vec![(0.0, 0.0); active.len()];
    let mut kinks = Vec::new();
    for w in breaks.windows(2) {
        let (p, q) = (w[0], w[1]);
        if q <= p || !clipped_lines(&active, p, q, &mut lines) {
            continue;
        }
        kinks.clear();
        for i in 0..lines.len() {
            kinks.extend((i + 1..lines.len()).filter_map(|j| crossing(lines[i], lines[j])));
        }
        kinks.sort_unstable_by(f64::total_cmp);
        kinks.push(1.0);
        acc.max_of_lines(p, q, &lines, &kinks);
    }
    acc.centroid()
}

#[derive(Default)]
struct CentroidAcc {
    moment_area: f64,
    area: f64,
}

impl CentroidAcc {
    /// One segment of skfuzzy.defuzzify.centroid.
    fn segment(&mut self, (x1, y1): (f64, f64), (x2, y2): (f64, f64)) {
        if (y1 == 0.0 && y2 == 0.0) || x1 == x2 {
            return;
        }
        let (moment, area) = if y1 == y2 {
            (0.5 * (x1 + x2), (x2 - x1) * y1)
        } else if y1 == 0.0 {
            (2.0 / 3.0 * (x2 - x1) + x1, 0.5 * (x2 - x1) * y2)
        } else if y2 == 0.0 {
            (1.0 / 3.0 * (x2 - x1) + x1, 0.5 * (x2 - x1) * y1)
        } else {
            ((2.0 / 3.0 * (x2 - x1) * (y2 + 0.5 * y1)) / (y1 + y2) + x1, 0.5 * (x2 - x1) * (y1 + y2))
        };
        self.moment_area += moment * area;
        self.area += area;
    }

    fn value(&self) -> f64 {
        self.moment_area / self.area.max(f64::EPSILON)
    }
}

/// skfuzzy.defuzzify.centroid: exact centroid of the piecewise-linear curve through
/// the samples, segment by segment.
pub fn centroid_segments(xs: &[f64], mf: &[f64]) -> f64 {
    let mut acc = CentroidAcc::default();
    for i in 1..xs.len() {
        acc.segment((xs[i - 1], mf[i - 1]), (xs[i], mf[i]));
    }
    acc.value()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangle_and_trapezoid_degrees_by_hand() {
        let t = Shape::Triangle([0.0, 1.0, 3.0]);
        for (x, d) in [(-1.0, 0.0), (0.0, 0.0), (0.5, 0.5), (1.0, 1.0), (2.0, 0.5), (3.0, 0.0)] {
            assert_eq!(t.degree(x), d, "triangle at {x}");
        }
        // Shoulder: a == b means full membership from the left edge.
        assert_eq!(Shape::Triangle([0.0, 0.0, 2.0]).degree(0.0), 1.0);
        let z = Shape::Trapezoid([0.0, 1.0, 2.0, 4.0]);
        for (x, d) in [(-0.1, 0.0), (0.5, 0.5), (1.5, 1.0), (3.0, 0.5), (4.0, 0.0), (5.0, 0.0)] {
            assert_eq!(z.degree(x), d, "trapezoid at {x}");
        }
    }

    #[test]
    fn centroid_of_a_right_triangle_is_a_third() {
        // Triangle with its peak at 0 falling to 0 at 25: centroid 25/3 (docs/src/model.md: the
        // gain at s = 0 is about 8.3).
        let xs: Vec<f64> = (0..=100).map(|i| i as f64).collect();
        let mf: Vec<f64> = xs.iter().map(|&x| tri(x, -25.0, 0.0, 25.0)).collect();
        assert!((centroid_segments(&xs, &mf) - 25.0 / 3.0).abs() < 1e-12);
        // Symmetric rectangle: its middle.
        let mf: Vec<f64> = xs.iter().map(|&x| if (40.0..=60.0).contains(&x) { 0.5 } else { 0.0 }).collect();
        assert!((centroid_segments(&xs, &mf) - 50.0).abs() < 1e-12);
    }
}

#[cfg(test)]
mod config_tests {
    use super::*;

    #[test]
    fn bad_rules_and_sets_name_the_key_and_the_choices() {
        let text = r#"
            [[input]]
            name = "abs_s"
            universe = [0.0, 4.0]
            sets = [{ name = "VS", triangle = [-1.0, 0.0, 1.0] }, { name = "BAD", triangle = [2.0, 1.0, 3.0] }]
            [[output]]
            name = "k1"
            universe = [-1e308, 1e308]
            samples = 1
            sets = [{ name = "VS", triangle = [-25.0, 0.0, 25.0] }]
            [[rule]]
            if = [["abs_s", "HUGE"]]
            then = [["k9", "VS"]]
        "#;
        let cfg: FuzzyConfig = toml::from_str(text).unwrap();
        let err = Mamdani::try_from(&cfg).unwrap_err().to_string();
        for want in [
            "`input.abs_s.sets.BAD` = Triangle([2.0, 1.0, 3.0]): must be finite corner points in non-decreasing order",
            "`output.k1.samples` = 1: must be an integer in [2, 100000]",
            "`output.k1.universe` = [-1e308, 1e308]: must be [lo, hi] with lo < hi, |lo|, |hi| ≤ 1e9",
            "`rule[0].if` = HUGE: must be a set of abs_s (VS, BAD)",
            "`rule[0].then` = k9: must be the name of an output variable (k1)",
        ] {
            assert!(err.contains(want), "missing {want:?} in:\n{err}");
        }
    }
}
