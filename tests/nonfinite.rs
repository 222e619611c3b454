//! NaN and infinities put into a run with the run's own identities (the controller's
//! and the plant's certificates, which may put on those keys) are recorded exactly and
//! the recording stays valid against its own schemas: tests/mcap_check.py (the Python
//! `mcap` reader and jsonschema) validates every message; the ones holding a
//! non-finite float are on `<key>/nonfinite`, floats as text, and their exact bytes
//! are in the wire attachments.

mod common;

use common::*;
use proto::keys::{Identity, Keys};
use proto::{AnyMessage, Header, Pose, Reference, RobotState, WheelCommand, WheelSpeeds};
use rig_node::ZenohArgs;
use std::path::PathBuf;
use std::process::Stdio;

const ROBOT: &str = "nonfinite";
const INSTANCE: u32 = 0x0F1A;

async fn session(config: PathBuf, connect: &[String]) -> zenoh::Session {
    let args =
        ZenohArgs { zenoh_config: Some(config), listen: vec![], connect: connect.to_vec(), ..Default::default() };
    rig_node::open_session(&args, rig_node::Insecure::Refuse).await.unwrap()
}

fn header(role: proto::Role, seq: u64) -> Header {
    Header {
        seq,
        stamp_ns: rig_node::monotonic_ns(),
        clock: proto::ClockKind::Monotonic,
        sender: proto::SenderId { role, instance: INSTANCE },
    }
}

/// Messages with NaN, +inf and -inf in their floats, by the identity that may put them.
fn nonfinite_messages(seq: u64) -> Vec<(Identity, AnyMessage)> {
    let mut out = Vec::new();
    for (i, x) in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY].into_iter().enumerate() {
        let seq = seq * 3 + i as u64;
        let wheels = WheelSpeeds { right_rad_s: x, left_rad_s: 1.5 };
        let cmd = WheelCommand { header: header(proto::Role::Controller, seq), state_seq: seq, wheels };
        out.push((Identity::Controller, AnyMessage::WheelCmd(cmd)));
        let pose = Pose { x_m: x, y_m: 0.25, theta_rad: -x };
        let state = RobotState { header: header(proto::Role::PlantSim, seq), pose, wheels };
        out.push((Identity::Plant, AnyMessage::State(state)));
        let reference = Reference {
            header: header(proto::Role::Controller, seq),
            state_seq: seq,
            t_s: 0.5,
            pose,
            v_m_s: x,
            omega_rad_s: 0.0,
            v_dot_m_s2: 0.0,
        };
        out.push((Identity::Controller, AnyMessage::Reference(reference)));
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn non_finite_floats_from_the_runs_own_identities_keep_the_recording_valid_and_exact() {
    let python = python_with_mcap();
    let dir = scratch("nonfinite");
    let out = dir.join("run");
    let scenario = scenario_with(&dir, &[("duration_s", "3.0")]);
    let mut child = rig()
        .args(["sim", "--controller", "fuzzy", "--realtime", "--robot", ROBOT, "--scenario"])
        .arg(&scenario)
        .arg("--out")
        .arg(&out)
        .arg("--operator-keys")
        .arg(dir.join("op"))
        .args(["--export-identities", "controller,plant"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (_ids, endpoints, rest) = run_identities(&mut child);
    // The run's own identities, written where the run was asked to export them.
    let mut sessions = Vec::new();
    for id in [Identity::Controller, Identity::Plant] {
        let config = copy_run_identity(&dir.join("op"), &dir.join("own"), id);
        sessions.push((id, session(config, &endpoints).await));
    }
    let keys = Keys::new(ROBOT).unwrap();
    let mut seq = 0;
    let mut puts = 0;
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        for (id, m) in nonfinite_messages(seq) {
            let (_, s) = sessions.iter().find(|(i, _)| *i == id).unwrap();
            s.put(keys.key(m.topic()), m.encode()).await.unwrap();
            puts += 1;
        }
        seq += 1;
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    };
    let log = rest.join().unwrap();
    assert!(out.join("summary.json").is_file(), "the run wrote no summary ({status}):\n{log}");
    assert!(puts >= 90, "{puts} puts");

    let mut check = std::process::Command::new(python);
    let check = check.arg(repo().join("tests/mcap_check.py")).arg(out.join("run.mcap")).output().unwrap();
    let text = String::from_utf8_lossy(&check.stdout);
    assert!(check.status.success(), "{text}{}", String::from_utf8_lossy(&check.stderr));
    for topic in ["cmd/wheels", "state", "reference"] {
        let prefix = format!("rig/v3/{ROBOT}/{topic}/nonfinite\tjson\t");
        let line = text.lines().find(|l| l.starts_with(&prefix)).unwrap_or_else(|| panic!("no {prefix}:\n{text}"));
        let n: u64 = line.rsplit('\t').next().unwrap().parse().unwrap();
        assert!(n > 0, "{line}");
    }
    // The exact bytes: every kind of non-finite value came back as it was put.
    let samples = rig::record::wire_samples(&out.join("run.mcap")).unwrap();
    let ours: Vec<WheelSpeeds> = samples
        .iter()
        .filter_map(|s| match s.message() {
            Some(AnyMessage::WheelCmd(c)) if c.header.sender.instance == INSTANCE => Some(c.wheels),
            _ => None,
        })
        .collect();
    assert!(ours.iter().any(|w| w.right_rad_s.is_nan()), "no NaN command recorded");
    assert!(ours.iter().any(|w| w.right_rad_s == f64::INFINITY), "no +inf command recorded");
    assert!(ours.iter().any(|w| w.right_rad_s == f64::NEG_INFINITY), "no -inf command recorded");
}
