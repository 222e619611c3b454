//! No stranger delays the operator's e-stop: while a process without a certificate
//! stalls the router's QUIC listener, a new authenticated link still comes up, and
//! `rig estop` (engage, then `--release`) is confirmed within its 1 s link and 1 s
//! confirmation windows.
//!
//! The robot's router (`rig router`, from `rig certs --router quic/…`) and a real-time
//! plant-sim behind it, which confirms e-stops with its drive status; the attacks are
//! tests/attack/quic_stall.py's, made with aioquic (a QUIC stack the rig did not
//! write): one half-open QUIC Initial (the server answers it and then hears nothing
//! more), and rounds of 200 certificate-less handshakes at once. Zenoh 1.10.2's QUIC
//! listener handshakes one connection at a time, so either attack blocked every new
//! link for tens of seconds (zenoh issue 2719); third_party/README.md says how the rig's
//! copy of the listener handshakes each connection on a task of its own.

mod common;

use common::*;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

/// `rig estop` as the operator, each on a new link: it must link within 1 s and be
/// confirmed within 1 s more, or it exits non-zero (and `run_ok` panics with its output).
fn estop(certs: &Path, release: bool) -> String {
    let mut cmd = rig();
    cmd.arg("estop").arg("--zenoh-config").arg(certs.join("operator.json5"));
    cmd.args(["--timeout-s", "1", "--confirm-s", "1"]);
    if release {
        cmd.arg("--release");
    }
    run_ok(&mut cmd)
}

fn engage_and_release(certs: &Path, during: &str) {
    let engaged = estop(certs, false);
    assert!(engaged.contains("e-stop engaged") && engaged.contains("confirmed by PlantSim"), "{during}: {engaged}");
    let released = estop(certs, true);
    assert!(released.contains("e-stop released") && released.contains("confirmed by PlantSim"), "{during}: {released}");
}

fn attack(r: &mut RoutedRobot, name: &str, mode: &str, n: u32) {
    let mut cmd = Command::new(python_with_aioquic());
    cmd.arg(repo().join("tests/attack/quic_stall.py"));
    cmd.args([mode, "127.0.0.1", &r.port.to_string(), &n.to_string()]);
    r.procs.spawn(name, &mut cmd);
}

#[test]
fn one_half_open_quic_initial_does_not_delay_the_operators_estop() {
    let mut r = RoutedRobot::start("stall-half-open");
    // The positive control: the e-stop is confirmed before any attack (the plant-sim
    // has linked and runs).
    engage_and_release(&r.certs, "before the attack");
    attack(&mut r, "half-open", "half-open", 1);
    // The router answered the Initial: its handshake for the stranger is under way, and
    // stays so (nothing more is sent).
    r.procs.wait_for_log("half-open", "half-open: 1 sent, 1 answered", Duration::from_secs(30));
    for round in 0..3 {
        engage_and_release(&r.certs, &format!("round {round} after one half-open Initial"));
    }
    assert!(r.procs.log("plant-sim").contains("e-stop engaged=true"), "{}", r.procs.log("plant-sim"));
}

#[test]
fn two_hundred_certificate_less_handshakes_at_once_do_not_delay_the_operators_estop() {
    let mut r = RoutedRobot::start("stall-no-cert");
    engage_and_release(&r.certs, "before the attack");
    attack(&mut r, "no-cert", "no-cert", 200);
    r.procs.wait_for_log("no-cert", "round 1: 200 started", Duration::from_secs(60));
    // During the next rounds' handshakes too, each e-stop on a new link.
    for round in 0..3 {
        std::thread::sleep(Duration::from_millis(300));
        engage_and_release(&r.certs, &format!("round {round} of 200 handshakes without a certificate"));
    }
    r.procs.wait_for_log("no-cert", "round 2: ", Duration::from_secs(60));
    // What the attacker got: handshakes the router began and refused, never a link.
    let said = r.procs.log("no-cert");
    let ends: Vec<&str> = said.lines().filter(|l| l.contains(" linked, ")).collect();
    assert!(!ends.is_empty(), "{said}");
    for line in &ends {
        assert!(line.contains(": 0 linked, "), "a client without a certificate linked: {line}");
    }
    assert!(!ends[0].contains(" 0 handshaken"), "the router never took a handshake: {said}");
}
