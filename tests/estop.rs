//! `rig estop` is confirmed by the plant side's drive status, or fails: against a
//! `rig sim` run, plant-sim (which honours the e-stop, wheels to zero) confirms it to
//! the operator identity of the run; with nothing listening it exits non-zero.

mod common;

use common::*;
use std::process::Stdio;
use std::time::{Duration, Instant};

#[test]
fn an_estop_nobody_confirms_fails_within_seconds() {
    let t0 = Instant::now();
    let out = rig().args(["estop", "--robot", "nobody-here"]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "an unconfirmed e-stop exited 0: {stderr}");
    assert!(stderr.contains("no plant side confirmed the e-stop engaged within 1 s"), "{stderr}");
    assert!(t0.elapsed() < Duration::from_secs(10), "{:?}", t0.elapsed());
    // A longer confirmation window is waited for, and said.
    let out = rig().args(["estop", "--robot", "nobody-here", "--confirm-s", "2.5"]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("no plant side confirmed the e-stop engaged within 2.5 s"), "{stderr}");
}

#[test]
fn plant_sim_confirms_an_operators_estop_and_its_release() {
    let dir = scratch("estop");
    let scenario = scenario_with(&dir, &[("duration_s", "4.0")]);
    let mut child = rig()
        .args(["sim", "--controller", "kanayama", "--realtime", "--robot", "stopped", "--scenario"])
        .arg(&scenario)
        .arg("--out")
        .arg(dir.join("run"))
        .arg("--operator-keys")
        .arg(dir.join("operator"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (ids, endpoints, rest) = run_identities(&mut child);
    // The plant's endpoint (rig, plant, controller); wait until it runs.
    std::thread::sleep(Duration::from_millis(1500));
    // The run's own set holds no operator key: only the directory asked for does.
    assert!(!ids.join("operator.key").exists() && !ids.join("plant.key").exists() && !ids.join("rig.key").exists());
    let operator = dir.join("operator/operator.json5");
    for (release, said) in [(false, "e-stop engaged"), (true, "e-stop released")] {
        let mut cmd = rig();
        // To the plant, and to the rig (peers route no samples for each other: the rig
        // names only the e-stops it hears).
        cmd.args(["estop", "--robot", "stopped", "--zenoh-config"]).arg(&operator);
        cmd.args(["--connect", &endpoints[1], "--connect", &endpoints[0]]);
        if release {
            cmd.arg("--release");
        }
        let out = run_ok(&mut cmd);
        assert!(out.contains(said) && out.contains("confirmed by PlantSim 0"), "{out}");
    }
    let _ = child.wait().unwrap();
    let log = rest.join().unwrap();
    let plant = std::fs::read_to_string(dir.join("run/plant-sim.log")).unwrap();
    assert!(plant.contains("e-stop engaged=true") && plant.contains("e-stop engaged=false"), "{plant}\n{log}");
    // The verdict says who stopped the run.
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run/summary.json")).unwrap()).unwrap();
    let reason = s["verdict"]["reason"].as_str().unwrap();
    assert!(reason.contains("the e-stop was engaged by an operator (rig estop, process "), "{reason}");
    assert!(s["estop_engaged"].as_str().is_some_and(|e| e.contains("after state")), "{s:#}");
}
