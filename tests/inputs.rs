//! Inputs the rig once accepted and then crashed or hung on are refused up front with
//! an error naming what is wrong: a NaN timeout, a misspelt scenario section, a run
//! too long to allocate, a trace with no step.

mod common;

use common::*;
use std::time::{Duration, Instant};

fn fails_with(args: &[&str], want: &str) {
    let t0 = Instant::now();
    let out = rig().args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{args:?} succeeded");
    assert!(out.status.code().is_some(), "{args:?} died by a signal: {stderr}");
    assert!(stderr.contains(want), "{args:?}: no {want:?} in:\n{stderr}");
    assert!(t0.elapsed() < Duration::from_secs(30), "{args:?} took {:?}", t0.elapsed());
}

#[test]
fn a_non_finite_or_negative_timeout_is_a_usage_error() {
    for bad in ["--timeout-s=nan", "--timeout-s=inf", "--timeout-s=-1", "--timeout-s=0"] {
        fails_with(&["sim", "--controller", "fuzzy", bad], "--timeout-s");
    }
    fails_with(&["sweep-delay", "--delays-ms", "10,nan"], "--delays-ms");
}

#[test]
fn a_misspelt_section_and_an_oversized_run_name_the_file_and_key() {
    let dir = scratch("inputs");
    let text = std::fs::read_to_string(paper_scenario()).unwrap();
    let fuzzy = repo().join("deploy/fuzzy/table1.toml").display().to_string();
    let text = text.replace("\"../fuzzy/table1.toml\"", &format!("{fuzzy:?}"));
    let misspelt = dir.join("misspelt.toml");
    std::fs::write(&misspelt, format!("{text}\n[saftey]\nmax_position_error_m = 1.0\n")).unwrap();
    let m = misspelt.display().to_string();
    fails_with(
        &["sim", "--controller", "fuzzy", "--scenario", &m, "--out", &dir.join("a").display().to_string()],
        "unknown key `saftey`",
    );
    let huge = scenario_with(&dir, &[("duration_s", "86400.0"), ("control_period_s", "1e-5")]);
    let h = huge.display().to_string();
    for extra in [&[][..], &["--in-process"][..]] {
        let mut args = vec!["sim", "--controller", "fuzzy", "--scenario", &h];
        args.extend_from_slice(extra);
        fails_with(&args, "at most 10000000 steps");
    }
}

#[test]
fn a_report_of_a_trace_without_steps_fails_at_once() {
    let dir = scratch("report-empty");
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("trace.csv"), format!("{}\n", rig::run::trace::TRACE_HEADER)).unwrap();
    std::fs::write(run.join("summary.json"), "{}").unwrap();
    fails_with(
        &["report", &run.display().to_string(), "--out", &dir.join("out").display().to_string()],
        "holds no step",
    );
}
