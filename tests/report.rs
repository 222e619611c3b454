//! `rig report` on `rig compare`'s output: the four figures in PNG and SVG, and the
//! summary table.

mod common;

use common::*;

#[test]
fn report_draws_the_papers_four_figures_and_a_table() {
    let dir = scratch("report");
    run_ok(rig().args(["compare", "--in-process", "--out"]).arg(dir.join("runs")));
    let out = dir.join("report");
    let stdout = run_ok(
        rig().arg("report").arg(dir.join("runs/conventional")).arg(dir.join("runs/fuzzy")).arg("--out").arg(&out),
    );
    for fig in ["fig2_errors", "fig3_path", "fig4_wheel_speeds", "fig5_estimates"] {
        let png = std::fs::read(out.join(format!("{fig}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{fig}.png is a PNG");
        assert!(png.len() > 20_000, "{fig}.png is only {} bytes", png.len());
        let svg = std::fs::read_to_string(out.join(format!("{fig}.svg"))).unwrap();
        assert!(svg.contains("(conventional)") && svg.contains("(fuzzy)"), "{fig}.svg has both panels");
        assert!(stdout.contains(&format!("{fig}.png")));
    }
    let svg = std::fs::read_to_string(out.join("fig2_errors.svg")).unwrap();
    for label in ["Fig. 2 — tracking errors (conventional)", "t [s]", "x_e [m]", "θ_e [rad]"] {
        assert!(svg.contains(label), "fig2_errors.svg lacks {label:?}");
    }
    let svg = std::fs::read_to_string(out.join("fig5_estimates.svg")).unwrap();
    assert!(svg.contains("true β2 = R/r"), "the estimates are drawn against the true values");
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(md.starts_with("| | conventional | fuzzy |"), "{md}");
    let row = md.lines().find(|l| l.starts_with("| position error at 0.2 s |")).expect("a 0.2 s row");
    let cells: Vec<f64> =
        row.split('|').filter_map(|c| c.trim().strip_suffix(" m")).map(|v| v.parse().unwrap()).collect();
    assert!(cells.len() == 2 && cells[0] > 5.0 * cells[1], "conventional is slower than fuzzy at 0.2 s: {row}");
}
