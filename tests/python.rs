//! The Python client of the wire format (python/rig_wire.py, proto/WIRE.md): its own
//! tests against the golden payloads and WIRE.md's tables, and a live `rig sim` run
//! watched through eclipse-zenoh with the run's observer certificate, every sample
//! decoded by its Zenoh encoding and compared with what the run recorded.

mod common;

use common::*;
use proto::keys::Identity;
use std::collections::HashMap;
use std::process::{Command, Stdio};

#[test]
fn python_rig_wire_passes_its_tests() {
    let out = Command::new(python_with_mcap())
        .args(["-m", "unittest", "discover", "-v", "-s"])
        .arg(repo().join("python"))
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    let ran: u32 = log.split("Ran ").nth(1).and_then(|s| s.split(' ').next()).and_then(|n| n.parse().ok()).unwrap();
    assert!(ran >= 10, "only {ran} Python tests ran:\n{log}");
    let ran_ok = |name: &str| log.lines().any(|l| l.starts_with(&format!("{name} (")) && l.ends_with("... ok"));
    assert!(ran_ok("test_golden_payloads_decode_to_their_values"), "{log}");
}

#[test]
fn a_python_client_decodes_a_live_run_by_its_zenoh_encodings() {
    // The venv first: making it can take longer than the run.
    let python = python_with_mcap();
    let dir = scratch("python-live");
    let out = dir.join("run");
    let mut child = rig()
        .args(["sim", "--realtime", "--controller", "fuzzy", "--out"])
        .arg(&out)
        .arg("--operator-keys")
        .arg(dir.join("op"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (_ids, endpoints, rest) = run_identities(&mut child);
    // The run's observer identity, written where --operator-keys asked.
    let config = copy_run_identity(&dir.join("op"), &dir.join("observer"), Identity::Observer);
    let mut watch = Command::new(python);
    watch.arg(repo().join("python/watch.py")).arg("--config").arg(&config);
    for e in &endpoints {
        watch.args(["--connect", e]);
    }
    let watched =
        watch.args(["--until-finished", "--timeout-s", "120", "--messages", "RobotState,SimStatus"]).output().unwrap();
    let status = child.wait().unwrap();
    let log = rest.join().unwrap();
    assert!(status.success(), "the run failed: {status}\n{log}");
    let said = String::from_utf8_lossy(&watched.stderr);
    assert!(watched.status.success(), "watch.py failed:\n{said}");

    let lines: Vec<serde_json::Value> =
        String::from_utf8(watched.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let of = |m: &'static str| lines.iter().filter(move |l| l["message"] == m);
    let states: Vec<_> = of("RobotState").collect();
    assert!(states.len() >= 500, "Python saw {} states:\n{said}", states.len());
    assert!(of("SimStatus").any(|l| l["value"]["phase"] == "Finished"), "no final status seen:\n{said}");
    for m in ["WheelCommand", "Reference", "ControllerTelemetry", "LoopDelay"] {
        assert!(said.contains(&format!("\"{m}\": ")), "Python decoded no {m}:\n{said}");
    }
    assert!(said.contains("; 0 problems"), "{said}");
    for l in &states {
        assert_eq!(l["encoding"], "application/octet-stream;rig.v3.RobotState");
    }

    // Every state Python decoded is, value for value, a state the run recorded.
    let recorded: HashMap<u64, serde_json::Value> = rig::record::wire_samples(&out.join("run.mcap"))
        .unwrap()
        .into_iter()
        .filter_map(|s| match s.message() {
            Some(proto::AnyMessage::State(m)) => Some((m.header.seq, serde_json::to_value(m).unwrap())),
            _ => None,
        })
        .collect();
    assert!(recorded.len() >= 4000, "{} states recorded", recorded.len());
    for l in &states {
        let seq = l["value"]["header"]["seq"].as_u64().unwrap();
        assert_eq!(Some(&l["value"]), recorded.get(&seq), "state {seq} differs from the recording");
    }
}
