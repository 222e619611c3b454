//! Integration tests that start the real `rig`, `plant-sim` and `controller`
//! binaries, talking over Zenoh in peer mode on loopback.

mod common;

use common::*;

fn summary(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// The tracking figures from the trace's error columns (what the controller reported):
/// RMS position error, final (x_e, y_e), the largest error after 1 s.
fn trace_figures(trace: &str) -> (f64, f64, f64, f64) {
    let (t, x, y) = (column(trace, "t"), column(trace, "x_e"), column(trace, "y_e"));
    let e: Vec<f64> = x.iter().zip(&y).map(|(x, y)| x.hypot(*y)).collect();
    let rms = (e.iter().map(|e| e.powi(2)).sum::<f64>() / e.len() as f64).sqrt();
    let after = t.iter().zip(&e).filter(|(t, _)| **t >= 1.0).map(|(_, e)| *e).fold(0.0, f64::max);
    (rms, *x.last().unwrap(), *y.last().unwrap(), after)
}

/// The rig judged the run itself (the scenario's reference at each recorded state),
/// and for a built-in law its figures are the ones the controller reported, to the bit.
fn judged_by_the_rig_as_reported(dir: &std::path::Path) {
    let s = summary(dir);
    assert_eq!(s["judged_by"], "rig", "{s}");
    assert!(s["reference_mismatch"].is_null(), "{s}");
    let (rms, x_e, y_e, after) = trace_figures(&std::fs::read_to_string(dir.join("trace.csv")).unwrap());
    assert_eq!(s["rms_position_error_m"].as_f64().unwrap().to_bits(), rms.to_bits(), "{s}");
    assert_eq!(s["final_error"]["x_e_m"].as_f64().unwrap().to_bits(), x_e.to_bits(), "{s}");
    assert_eq!(s["final_error"]["y_e_m"].as_f64().unwrap().to_bits(), y_e.to_bits(), "{s}");
    assert_eq!(s["max_position_error_after_1_s_m"].as_f64().unwrap().to_bits(), after.to_bits(), "{s}");
}

#[test]
fn lockstep_over_zenoh_gives_the_in_process_trace_byte_for_byte() {
    let dir = scratch("lockstep-bytes");
    let (a, b, c) = (dir.join("zenoh-1"), dir.join("zenoh-2"), dir.join("in-process"));
    let sim = |out: &std::path::Path, extra: &[&str]| {
        run_ok(rig().args(["sim", "--controller", "fuzzy", "--out"]).arg(out).args(extra));
    };
    sim(&a, &[]);
    sim(&b, &[]);
    sim(&c, &["--in-process"]);
    let read = |d: &std::path::Path| std::fs::read(d.join("trace.csv")).unwrap();
    let (ta, tb, tc) = (read(&a), read(&b), read(&c));
    assert_eq!(String::from_utf8_lossy(&ta).lines().count(), 5001, "header and 5000 rows");
    assert!(ta == tb, "two multi-process lockstep runs wrote different traces");
    assert!(ta == tc, "the multi-process and the in-process run wrote different traces");
    judged_by_the_rig_as_reported(&a);
    judged_by_the_rig_as_reported(&c);
    let s = summary(&a);
    assert_eq!(s["transport"], "zenoh");
    assert!(s["command_round_trip"]["samples"].as_u64().unwrap() >= 5000, "{s}");
    assert_eq!(s["recorder_gaps"]["unanswered_states"], 0);
    // Both processes left their logs beside the trace.
    assert!(std::fs::read_to_string(a.join("plant-sim.log")).unwrap().contains("lockstep run ended"));
    assert!(std::fs::read_to_string(a.join("controller.log")).unwrap().contains("controller stopped"));
}

#[test]
fn realtime_run_tracks_and_counts_late_commands() {
    let dir = scratch("realtime");
    let scenario = scenario_with(&dir, &[("duration_s", "1.0")]);
    let out = dir.join("run");
    let stdout = run_ok(
        rig().args(["sim", "--controller", "fuzzy", "--realtime", "--scenario"]).arg(&scenario).arg("--out").arg(&out),
    );
    assert!(stdout.contains("realtime, zenoh"), "{stdout}");
    let s = summary(&out);
    let steps = s["steps"].as_u64().unwrap();
    assert!(steps >= 900, "only {steps} of 1000 states answered: {s}");
    assert!(s["position_error_at_0_2_s_m"].as_f64().unwrap() < 0.05, "{s}");
    assert!(s["command_round_trip"]["p50_us"].as_f64().unwrap() > 0.0, "{s}");
    // The counters are reported, whatever this machine's scheduling made of them.
    for key in ["late_commands", "missing_commands", "rejected_commands"] {
        assert!(s[key].is_u64(), "{key} missing: {s}");
    }
    assert_eq!(s["rejected_commands"], 0);
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let t = column(&trace, "t");
    assert!(t.windows(2).all(|w| w[1] > w[0]), "real-time rows in time order");
    judged_by_the_rig_as_reported(&out);
}

#[test]
fn compare_prints_conventional_beside_fuzzy() {
    let dir = scratch("compare");
    let stdout = run_ok(rig().args(["compare", "--in-process", "--out"]).arg(&dir));
    let line = stdout.lines().find(|l| l.starts_with("controller")).expect("a controller line");
    assert!(
        line.contains("conventional") && line.contains("fuzzy") && line.find("conventional") < line.find("fuzzy"),
        "{stdout}"
    );
    assert!(stdout.contains("position error at 0.2 s"), "{stdout}");
    for kind in ["conventional", "fuzzy"] {
        assert!(dir.join(kind).join("trace.csv").is_file() && dir.join(kind).join("summary.json").is_file());
    }
}

#[test]
fn a_bad_scenario_fails_the_run_and_names_file_key_and_range() {
    let dir = scratch("bad-scenario");
    let scenario = scenario_with(&dir, &[("lambda", "-1.0")]);
    let out = rig()
        .args(["sim", "--controller", "fuzzy", "--scenario"])
        .arg(&scenario)
        .arg("--out")
        .arg(dir.join("run"))
        .output()
        .unwrap();
    assert!(!out.status.success(), "a bad scenario must fail the run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&scenario.display().to_string())
            && err.contains("`controller.lambda` = -1: must be in [0.000001, 1000]"),
        "{err}"
    );
}

#[test]
fn an_actuation_delay_in_lockstep_is_the_same_over_zenoh_as_in_process_and_changes_the_run() {
    let dir = scratch("latency");
    let plain = scenario_with(&dir, &[("duration_s", "1.0")]);
    let text = std::fs::read_to_string(&plain).unwrap();
    let delayed = dir.join("delayed.toml");
    let latency = "\n[plant.latency]\nactuation_delay_s = 0.0025\nactuation_jitter_s = 0.002\nseed = 3\n";
    std::fs::write(&delayed, text + latency).unwrap();
    let sim = |scenario: &std::path::Path, out: &str, extra: &[&str]| {
        let out = dir.join(out);
        run_ok(
            rig().args(["sim", "--controller", "fuzzy", "--scenario"]).arg(scenario).arg("--out").arg(&out).args(extra),
        );
        std::fs::read(out.join("trace.csv")).unwrap()
    };
    let over_zenoh = sim(&delayed, "zenoh", &[]);
    let in_process = sim(&delayed, "in-process", &["--in-process"]);
    let undelayed = sim(&plain, "undelayed", &["--in-process"]);
    assert_eq!(String::from_utf8_lossy(&over_zenoh).lines().count(), 1001, "header and 1000 rows");
    assert!(over_zenoh == in_process, "the delayed run differs between Zenoh and in process");
    assert!(over_zenoh != undelayed, "the delay changed nothing");
}
