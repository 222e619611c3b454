//! Wheel limits (`[controller.limits]`, docs/src/model.md "Wheel limits"), end to end through
//! `rig sim --in-process`: without the section every shipped scenario's trace is the
//! bytes it was before the limits existed; with it the commands stay within the limit,
//! the trace says when and by how much a command was cut, and the fuzzy controller
//! tracks the paper circle on wheels that top out at 30 rad/s.

mod common;

use common::*;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// SHA-256 of trace.csv of `rig sim --in-process --scenario deploy/scenarios/S --controller K`,
/// computed with the rig of commit 385247d (the last one before the wheel limits), not
/// with the code under test. The teleop scenario (an hour at 50 Hz that no controller
/// drives) is run for its first 5 s: `duration_s = 5.0`.
const BEFORE_LIMITS: [(&str, &str, &str); 12] = [
    ("paper", "conventional", "75f177871c4ca81bcd959ebe98a81d9e779d64938a5419ea332730dedcce5787"),
    ("paper", "fuzzy", "0b339de69c99182c08a141eb7dd314bdbc5a5383129911ca6fdbc6859a17b631"),
    ("paper", "kanayama", "99dab8c177220ec35ed8fbd6765cbab6792d53c6524f0dc2cbf2e64b5467b904"),
    ("paper-hil", "conventional", "5d07d83cbf11439a5b66cac2742216dd08df2c1e4fb20d4493b85ab216747279"),
    ("paper-hil", "fuzzy", "1cf58fc1459b981ec7563d6c97c784d874c4763d750f9863ae4c86a110c6c6c8"),
    ("paper-hil", "kanayama", "8e079c5c12a2b9c082946e8b19ed72979453fc150c1f2289aab9f3aff5d1595e"),
    ("figure-eight", "conventional", "325ace6f07b9a80042215889dcbd3d922b598d5ebf3760086125e7c69f742662"),
    ("figure-eight", "fuzzy", "bd9482ab206dcc972ccb3719ae8a474051a41a60aa5311994019cb66e300dd8e"),
    ("figure-eight", "kanayama", "8c7c28d5dc4222f6dbc03e2688835672983cd1f5939d36505779848dd1870fe4"),
    ("teleop", "conventional", "d02cdf0a92f1a9afa624c7cc33021a019c110a26a7db159939b66d18cfa873b9"),
    ("teleop", "fuzzy", "38555b9ee744ab6896fcdf94ab6579e2913532ae3cb4aa8e530922c37c799c90"),
    ("teleop", "kanayama", "e8c532097956de0c3b9fcde9949586a69ba08a1bcd4cfabb14526867ce4ea9e5"),
];

/// A copy of a shipped scenario in `dir`, its fuzzy systems named by absolute path,
/// with `edit` applied to its text.
fn shipped_copy(dir: &Path, name: &str, edit: impl Fn(String) -> String) -> PathBuf {
    let scenarios = repo().join("deploy/scenarios");
    let text = std::fs::read_to_string(scenarios.join(format!("{name}.toml"))).unwrap();
    let fuzzy = repo().join("deploy/fuzzy/table1.toml");
    let text = text.replace("\"../fuzzy/table1.toml\"", &format!("{:?}", fuzzy.display().to_string()));
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, edit(text)).unwrap();
    path
}

/// `rig sim --in-process` of `scenario` with `kind`: its exit status and trace.csv.
fn sim(scenario: &Path, kind: &str, out: &Path) -> (i32, String) {
    let o = rig()
        .args(["sim", "--in-process", "--controller", kind, "--scenario"])
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap_or_else(|e| {
        panic!("{kind} on {}: no trace ({e}): {}", scenario.display(), String::from_utf8_lossy(&o.stderr))
    });
    (o.status.code().unwrap_or(-1), trace)
}

#[test]
fn without_controller_limits_every_shipped_scenarios_trace_is_the_bytes_it_was_before_the_limits() {
    let dir = scratch("limits-identity");
    let mut shipped: Vec<String> = std::fs::read_dir(repo().join("deploy/scenarios"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    shipped.sort();
    let mut listed: Vec<String> = BEFORE_LIMITS.iter().map(|(s, _, _)| s.to_string()).collect();
    listed.dedup();
    listed.sort();
    assert_eq!(shipped, listed, "every shipped scenario has its traces from before the limits here");
    for (name, kind, digest) in BEFORE_LIMITS {
        let scenario = shipped_copy(&dir, name, |t| {
            assert!(!t.contains("[controller.limits]"), "{name} ships without wheel limits");
            if name == "teleop" {
                let line = t.lines().find(|l| l.starts_with("duration_s")).unwrap().to_owned();
                t.replace(&line, "duration_s = 5.0")
            } else {
                t
            }
        });
        let (_, trace) = sim(&scenario, kind, &dir.join(format!("{name}-{kind}")));
        assert!(trace.lines().count() > 200, "{name} {kind}: {} lines", trace.lines().count());
        let got = format!("{:x}", Sha256::digest(trace.as_bytes()));
        assert_eq!(got, digest, "{name} with {kind}: trace.csv changed");
    }
}

/// The paper scenario on wheels limited to 30 rad/s in the plant and the controller.
fn paper_at_30(dir: &Path, saturation: &str, adaptation: &str) -> PathBuf {
    shipped_copy(dir, "paper", |t| {
        let t = t.replace("wheel_speed_limit_rad_s = inf ", "wheel_speed_limit_rad_s = 30.0");
        format!(
            "{t}\n[controller.limits]\nwheel_speed_limit_rad_s = 30.0\nsaturation = \"{saturation}\"\n\
             adaptation = \"{adaptation}\"\n"
        )
    })
}

#[test]
fn with_limits_the_commands_stay_within_them_the_trace_says_by_how_much_and_the_fuzzy_controller_tracks() {
    let dir = scratch("limits-paper-30");
    let (code, trace) = sim(&paper_at_30(&dir, "scale", "applied"), "fuzzy", &dir.join("scale"));
    let header = trace.lines().next().unwrap();
    assert!(header.ends_with(",limit_factor,omega_1_unlimited,omega_2_unlimited"), "{header}");
    let (w1, w2) = (column(&trace, "omega_1"), column(&trace, "omega_2"));
    let (u1, u2) = (column(&trace, "omega_1_unlimited"), column(&trace, "omega_2_unlimited"));
    let factor = column(&trace, "limit_factor");
    let peak = |a: f64, b: f64| a.abs().max(b.abs());
    let mut cut = 0;
    for k in 0..w1.len() {
        assert!(peak(w1[k], w2[k]) <= 30.0, "row {k}: ({}, {})", w1[k], w2[k]);
        if peak(u1[k], u2[k]) > 30.0 {
            cut += 1;
            assert!((factor[k] - 30.0 / peak(u1[k], u2[k])).abs() < 1e-12, "row {k}: factor {}", factor[k]);
            // Scaled as one: the sent command is parallel to the computed one.
            assert!((w1[k] * u2[k] - w2[k] * u1[k]).abs() <= 1e-9 * peak(u1[k], u2[k]).powi(2), "row {k}");
        } else {
            assert_eq!((factor[k], w1[k], w2[k]), (1.0, u1[k], u2[k]), "row {k}: not limited");
        }
    }
    assert!(cut > 10, "the paper's transient asks for more than 30 rad/s: {cut} rows cut");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("scale/summary.json")).unwrap()).unwrap();
    assert_eq!(summary["verdict"]["outcome"], "tracked", "{summary:#}");
    assert_eq!(code, 0);
    let (x, y, xr, yr) = (column(&trace, "x"), column(&trace, "y"), column(&trace, "x_r"), column(&trace, "y_r"));
    let n = x.len() - 1;
    assert!((x[n] - xr[n]).hypot(y[n] - yr[n]) < 0.05, "final position error");

    // The plant clips each wheel on its own: with the controller unaware of the limit the
    // same run is judged on the plant's clipping alone (the trace has no limit columns).
    let unaware =
        shipped_copy(&dir, "paper", |t| t.replace("wheel_speed_limit_rad_s = inf ", "wheel_speed_limit_rad_s = 30.0"));
    let (_, plain) = sim(&unaware, "fuzzy", &dir.join("unaware"));
    assert!(!plain.lines().next().unwrap().contains("limit_factor"));
    assert!(column(&plain, "omega_1").iter().any(|w| w.abs() > 30.0), "the unaware controller asks for more");
}

#[test]
fn a_bad_limits_section_names_the_file_the_key_and_what_is_allowed() {
    let dir = scratch("limits-bad");
    for (section, want) in [
        ("wheel_speed_limit_rad_s = 0.0\nsaturation = \"clip\"", "controller.limits.wheel_speed_limit_rad_s"),
        ("wheel_speed_limit_rad_s = 30.0\nsaturation = \"soft\"", "\"clip\" or \"scale\""),
        (
            "wheel_speed_limit_rad_s = 30.0\nsaturation = \"clip\"\nadaptation = \"never\"",
            "\"applied\" or \"conditional\"",
        ),
        (
            "wheel_speed_limit_rad_s = 30.0\nsaturation = \"clip\"\nwheel_accel_limit_rad_s2 = -1.0",
            "> 0 (inf for no limit)",
        ),
        ("wheel_speed_limit_rad_s = 30.0\nsaturation = \"clip\"\nmax = 1", "unknown field `max`"),
    ] {
        let scenario = shipped_copy(&dir, "paper", |t| format!("{t}\n[controller.limits]\n{section}\n"));
        let o = rig()
            .args(["sim", "--in-process", "--controller", "fuzzy", "--scenario"])
            .arg(&scenario)
            .arg("--out")
            .arg(dir.join("out"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{section}: {err}");
        assert!(err.contains(&scenario.display().to_string()), "{section}: the file is named: {err}");
        assert!(err.contains(want), "{section}: missing {want:?} in {err}");
    }
}
