//! The live view (`--live`): a Foxglove WebSocket client (tests/foxglove_live_check.py,
//! the `websockets` package speaking foxglove.sdk.v1) connects to a run as it happens,
//! subscribes to everything advertised, and must receive every channel the recording
//! gets, each message valid against its channel's schema (Foxglove's own for
//! `foxglove.*`). A client of Foxglove's own library, `@foxglove/ws-protocol`
//! (tests/foxglove_ws_protocol_check.js), which offers only `foxglove.websocket.v1`,
//! must be accepted too and receive every channel.

mod common;

use common::*;
use std::process::{Command, Stdio};

/// The channels every live client must receive a message of.
const REQUIRED: [&str; 10] = [
    "rig/v3/wheelbot/state",
    "rig/v3/wheelbot/cmd/wheels",
    "rig/v3/wheelbot/reference",
    "rig/v3/wheelbot/telemetry/controller",
    "rig/v3/wheelbot/sim/status",
    "rig/v3/wheelbot/state/pose",
    "rig/v3/wheelbot/state/path",
    "rig/v3/wheelbot/tf",
    "log/controller",
    "log/plant-sim",
];

/// A lockstep `rig sim --live` that waits up to 60 s for a client, and `client` (given
/// the run's URL and `--require` for each of [`REQUIRED`]) run against it; the run's
/// output, the client's, the port and the run's directory.
fn live_run_with(
    name: &str,
    mut client: Command,
) -> (std::process::Output, std::process::Output, String, std::path::PathBuf) {
    let dir = scratch(name);
    let out = dir.join("run");
    let port = free_port().to_string();
    let run = rig()
        .args(["sim", "--controller", "fuzzy", "--live", "--live-port", &port, "--live-wait-s", "60", "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    client.arg(format!("ws://127.0.0.1:{port}"));
    for t in REQUIRED {
        client.args(["--require", t]);
    }
    let checked = client.output().unwrap();
    (run.wait_with_output().unwrap(), checked, port, out)
}

#[test]
fn a_client_of_foxgloves_ws_protocol_library_is_accepted_and_receives_every_channel() {
    let modules = node_modules_for_tests();
    let mut check = Command::new("node");
    check.env("NODE_PATH", &modules).arg(repo().join("tests/foxglove_ws_protocol_check.js"));
    let (ran, checked, _, _) = live_run_with("live-ws-protocol", check);
    let said = String::from_utf8_lossy(&ran.stderr);
    assert!(ran.status.success(), "the run failed:\n{said}");
    assert!(!said.contains("handshake failed"), "{said}");
    let text = String::from_utf8_lossy(&checked.stdout);
    assert!(checked.status.success(), "{text}{}\nthe run said:\n{said}", String::from_utf8_lossy(&checked.stderr));
    assert!(text.contains("subprotocol foxglove.websocket.v1"), "{text}");
    assert!(text.contains("server rig: "), "{text}");
    for t in REQUIRED {
        let n: u64 = text
            .lines()
            .find_map(|l| l.strip_prefix(&format!("{t}\t")).and_then(|r| r.rsplit('\t').next()))
            .unwrap_or_else(|| panic!("no line for {t}:\n{text}"))
            .parse()
            .unwrap();
        assert!(n > 0, "{t}: {n} messages\n{text}");
    }
}

#[test]
fn a_foxglove_client_receives_every_channel_of_a_live_run() {
    // The venv first: making it must not eat into the time the run waits for a client.
    let python = python_with_mcap();
    let mut check = Command::new(python);
    check.arg(repo().join("tests/foxglove_live_check.py"));
    let (ran, checked, port, out) = live_run_with("live", check);
    let said = String::from_utf8_lossy(&ran.stderr);
    assert!(ran.status.success(), "the run failed:\n{said}");
    assert!(said.contains(&format!("live view on ws://127.0.0.1:{port}")), "{said}");
    assert!(said.contains("1 live client(s) connected"), "the run did not wait for the client:\n{said}");
    let text = String::from_utf8_lossy(&checked.stdout);
    assert!(checked.status.success(), "{text}{}", String::from_utf8_lossy(&checked.stderr));
    // The client connected before the run started; a client slower than the run may
    // lose the oldest of its backlog, never all, and gets none twice: at most the
    // states the run recorded (one for each of the 5000 steps, 0 to 4999, and any
    // state plant-sim sent again for want of an answer on a loaded machine).
    let states: u64 = text
        .lines()
        .find_map(|l| l.strip_prefix("rig/v3/wheelbot/state\trig.RobotState\t"))
        .unwrap_or_else(|| panic!("{text}"))
        .parse()
        .unwrap();
    let seqs: Vec<u64> = rig::record::wire_samples(&out.join("run.mcap"))
        .unwrap()
        .iter()
        .filter_map(|s| match &s.decoded {
            rig::record::sample::Decoded::Message(proto::AnyMessage::State(m)) => Some(m.header.seq),
            _ => None,
        })
        .collect();
    let recorded = seqs.len() as u64;
    let distinct: std::collections::BTreeSet<u64> = seqs.iter().copied().collect();
    assert_eq!(distinct, (0..5000).collect(), "the recording lacks a step's state ({recorded} states recorded)");
    assert!((100..=recorded).contains(&states), "{states} states of the {recorded} recorded:\n{text}");
    assert!(text.contains("server rig: "), "{text}");
}
