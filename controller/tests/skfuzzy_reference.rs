//! The fuzzy gain scheduler (deploy/fuzzy/table1.toml) against values computed by
//! scikit-fuzzy (tools/skfuzzy_reference.py → tests/data/skfuzzy_table1.csv).

use controller::config::fuzzy_from_text;
use controller::fuzzy::Centroid;
use std::path::Path;

#[test]
fn table1_with_the_sampled_centroid_matches_scikit_fuzzy() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let file = root.join("deploy/fuzzy/table1.toml");
    let text = std::fs::read_to_string(&file).expect("table1.toml exists");
    let mut system = fuzzy_from_text(&file, &text).expect("table1.toml loads").with_centroid(Centroid::Sampled);
    let csv =
        std::fs::read_to_string(root.join("controller/tests/data/skfuzzy_table1.csv")).expect("reference values exist");
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("abs_s,k1,k2"));
    let mut checked = 0;
    for line in lines {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().expect("a number")).collect();
        let mut out = [0.0; 2];
        let eval = system.evaluate(&[v[0]], &mut out);
        for (name, got, want) in [("k1", out[0], v[1]), ("k2", out[1], v[2])] {
            assert!((got - want).abs() < 1e-9, "|s| = {}: {name} = {got}, scikit-fuzzy says {want}", v[0]);
        }
        assert_eq!(eval.input_clamped, v[0] > 4.0, "clamping reported at |s| = {}", v[0]);
        checked += 1;
    }
    assert!(checked >= 20, "only {checked} reference points");
}
