//! `--node-wrapper 'CMD ARGS…'` (and `RIG_NODE_WRAPPER`) puts a command before every
//! node the rig starts, as `chrt -f 50`, `taskset -c 3` or an emulator would be on a
//! robot: each node runs through it, its key still reaches it, and the run is the run
//! without it, byte for byte. A program of the user's own is not wrapped.

mod common;

use common::*;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

/// A wrapper that writes the name of what it starts to `log`, then execs it.
fn wrapper(dir: &Path) -> (PathBuf, PathBuf) {
    let (script, log) = (dir.join("wrap"), dir.join("wrapped.log"));
    std::fs::write(&script, "#!/bin/sh\nlog=$1\nshift\nbasename \"$1\" >> \"$log\"\nexec \"$@\"\n").unwrap();
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    (script, log)
}

fn started(log: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_to_string(log).unwrap_or_default().lines().map(str::to_owned).collect();
    names.sort();
    names
}

#[test]
fn every_node_runs_through_the_wrapper_and_the_run_is_the_same() {
    let dir = scratch("node-wrapper");
    let (script, log) = wrapper(&dir);
    let line = format!("{} {}", script.display(), log.display());
    let scenario = scenario_with(&dir, &[("duration_s", "0.5")]);
    let sim = || {
        let mut c = rig();
        c.arg("sim").arg("--scenario").arg(&scenario);
        c
    };
    let (plain, wrapped, by_env) = (dir.join("plain"), dir.join("wrapped"), dir.join("env"));
    run_ok(sim().args(["--controller", "fuzzy", "--robot", "wrap-plain", "--out"]).arg(&plain));
    assert!(started(&log).is_empty());
    run_ok(
        sim().args(["--controller", "fuzzy", "--robot", "wrap-flag", "--node-wrapper", &line, "--out"]).arg(&wrapped),
    );
    assert_eq!(started(&log), ["controller", "plant-sim"]);
    run_ok(
        sim()
            .args(["--controller", "fuzzy", "--robot", "wrap-env", "--out"])
            .arg(&by_env)
            .env("RIG_NODE_WRAPPER", &line),
    );
    assert_eq!(started(&log), ["controller", "controller", "plant-sim", "plant-sim"]);
    let trace = |d: &Path| std::fs::read(d.join("trace.csv")).unwrap();
    assert!(trace(&plain) == trace(&wrapped) && trace(&plain) == trace(&by_env), "a wrapped run's trace differs");

    // A program of the user's own is not wrapped: its line is the user's.
    let program = format!("{} {}", python_with_mcap().display(), repo().join("tests/controllers/minimal.py").display());
    run_ok(
        sim()
            .args(["--controller-cmd", &program, "--robot", "wrap-program", "--node-wrapper", &line, "--out"])
            .arg(dir.join("program")),
    );
    assert_eq!(started(&log), ["controller", "controller", "plant-sim", "plant-sim", "plant-sim"]);
}

#[test]
fn an_empty_wrapper_is_a_usage_error() {
    let o = rig().args(["sim", "--controller", "fuzzy", "--node-wrapper", " "]).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{o:?}");
    assert!(String::from_utf8_lossy(&o.stderr).contains("an empty wrapper"), "{o:?}");
}

#[test]
fn chrt_as_the_wrapper_runs_every_node_under_sched_fifo() {
    // `chrt -f 1` needs CAP_SYS_NICE or `ulimit -r 1`: root in CI, as the package tests.
    let ok = std::process::Command::new("chrt").args(["-f", "1", "true"]).status().map(|s| s.success());
    assert!(matches!(ok, Ok(true)), "chrt -f 1 is refused here ({ok:?}): this test needs root or `ulimit -r 1`");
    let dir = scratch("node-wrapper-chrt");
    let scenario = scenario_with(&dir, &[("duration_s", "0.5")]);
    let (plain, fifo) = (dir.join("plain"), dir.join("fifo"));
    let sim = |robot: &str, out: &Path, wrapper: Option<&str>| {
        let mut c = rig();
        c.arg("sim").arg("--scenario").arg(&scenario).args(["--controller", "conventional", "--robot", robot]);
        if let Some(w) = wrapper {
            c.args(["--node-wrapper", w]);
        }
        run_ok(c.arg("--out").arg(out));
    };
    sim("chrt-plain", &plain, None);
    sim("chrt-fifo", &fifo, Some("chrt -f 1"));
    // Each node says the scheduling it runs with when it is not the default.
    let log = std::fs::read_to_string(fifo.join("controller.log")).unwrap();
    assert!(log.contains("scheduling=SCHED_FIFO 1"), "controller.log:\n{log}");
    let plain_log = std::fs::read_to_string(plain.join("controller.log")).unwrap();
    assert!(!plain_log.contains("real-time settings"), "controller.log:\n{plain_log}");
    let trace = |d: &Path| std::fs::read(d.join("trace.csv")).unwrap();
    assert!(trace(&plain) == trace(&fifo), "a run under SCHED_FIFO differs in lockstep");
}
