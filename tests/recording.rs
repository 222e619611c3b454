//! Recordings: run.mcap read by the Python `mcap` package (a reader the rig did not
//! write), and `rig replay` as the regression check of the controller.

mod common;

use common::*;
use std::process::Command;

#[test]
fn python_mcap_reads_every_channel_and_message_of_a_run() {
    let dir = scratch("mcap-python");
    let scenario = scenario_with(&dir, &[("duration_s", "1.0")]);
    run_ok(rig().args(["sim", "--controller", "fuzzy", "--scenario"]).arg(&scenario).arg("--out").arg(dir.join("run")));
    let out = Command::new(python_with_mcap())
        .arg(repo().join("tests/mcap_check.py"))
        .arg(dir.join("run/run.mcap"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    // Every step's message, at least: on a busy machine plant-sim re-sends a state
    // whose answer is late, and the controller answers the copy from its cache, so a
    // channel may hold a few identical copies more.
    for want in [
        "rig/v3/wheelbot/state\tjson\trig.RobotState\tjsonschema\t",
        "rig/v3/wheelbot/cmd/wheels\tjson\trig.WheelCommand\tjsonschema\t",
        "rig/v3/wheelbot/telemetry/controller\tjson\trig.ControllerTelemetry\tjsonschema\t",
        "rig/v3/wheelbot/state/pose\tjson\tfoxglove.PoseInFrame\tjsonschema\t",
    ] {
        let line = text.lines().find(|l| l.starts_with(want)).unwrap_or_else(|| panic!("no {want:?} in:\n{text}"));
        let count: u64 = line[want.len()..].trim().parse().unwrap();
        assert!((1000..1100).contains(&count), "{count} messages on {line:?}:\n{text}");
    }
    for want in [
        "rig/v3/wheelbot/state/path\tjson\tfoxglove.PosesInFrame\tjsonschema\t",
        "rig/v3/wheelbot/reference/path\tjson\tfoxglove.PosesInFrame\tjsonschema\t",
        "rig/v3/wheelbot/tf\tjson\tfoxglove.FrameTransform\tjsonschema\t",
        "log/controller\tjson\tfoxglove.Log\tjsonschema\t",
        "log/plant-sim\tjson\tfoxglove.Log\tjsonschema\t",
        "metadata ['rig.run']",
    ] {
        assert!(text.contains(want), "missing {want:?} in:\n{text}");
    }
}

#[test]
fn replay_reproduces_a_recorded_run_and_a_changed_gain_fails_at_its_first_step() {
    let dir = scratch("replay");
    let out = dir.join("run");
    run_ok(rig().args(["sim", "--controller", "conventional", "--out"]).arg(&out));
    let file = out.join("run.mcap");
    let ok = run_ok(rig().arg("replay").arg(&file));
    assert!(
        ok.contains("replayed 5000 states through the conventional controller: all 5000 commands identical"),
        "{ok}"
    );
    // The recorder may receive a state after later ones (the first one, delivered late,
    // was seen here): the controller stepped on them in seq order, and so does replay.
    let samples = rig::record::wire_samples(&file).unwrap();
    let first = samples.iter().position(|s| s.key.ends_with("/state")).unwrap();
    let mut late = samples;
    let state0 = late.remove(first);
    let after = late.iter().enumerate().filter(|(_, s)| s.key.ends_with("/state")).nth(3).unwrap().0;
    late.insert(after + 1, state0);
    let meta = rig::run::run_dir::run_metadata(&paper_scenario(), "conventional", &[]).unwrap();
    let reordered = dir.join("reordered.mcap");
    let mut sink = rig::record::McapSink::create(&reordered, meta).unwrap();
    for sample in late {
        sink.write(sample).unwrap();
    }
    sink.finish().unwrap();
    let ok = run_ok(rig().arg("replay").arg(&reordered));
    assert!(ok.contains("all 5000 commands identical"), "{ok}");
    // One gain changed by 10 %: the first command with non-zero estimates differs.
    let changed = scenario_with(&dir, &[("k11", "5.5")]);
    let fail = rig().arg("replay").arg(&file).arg("--scenario").arg(&changed).output().unwrap();
    assert!(!fail.status.success(), "a changed gain must fail the replay");
    let err = String::from_utf8_lossy(&fail.stderr);
    assert!(err.contains("first mismatch at step 1 (t = 0.001 s): wheels.right_rad_s recorded"), "{err}");
}

#[test]
fn rig_record_records_a_running_rig_from_outside_and_stops_cleanly_on_ctrl_c() {
    let dir = scratch("record");
    let scenario = scenario_with(&dir, &[("duration_s", "3.0")]);
    // A deployment's identities, as `rig certs` makes them.
    let ids = dir.join("ids");
    run_ok(rig().args(["certs", "--robot", "recorded", "--out"]).arg(&ids));
    let config = |id: &str| ids.join(format!("{id}.json5")).display().to_string();
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let ep = format!("quic/127.0.0.1:{port}");
    let spawn = |name: &str, id: &str, args: &[&str]| {
        Command::new(sibling_binary(name))
            .args(args)
            .arg("--scenario")
            .arg(&scenario)
            .args(["--robot", "recorded", "--zenoh-config", &config(id)])
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap()
    };
    // A rig running on its own: plant-sim in real time, and a controller connected to
    // it; the recorder is an observer.
    let mut plant = spawn("plant-sim", "plant", &["--realtime", "--listen", &ep]);
    let mut ctrl = spawn("controller", "controller", &["--kind", "conventional", "--connect", &ep]);
    let file = dir.join("outside.mcap");
    let rec = rig()
        .args(["record", "--robot", "recorded", "--zenoh-config", &config("observer"), "--connect", &ep, "--out"])
        .arg(&file)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(2000));
    // SAFETY: kill(2) on our own child; SIGINT is what Ctrl-C sends.
    unsafe { libc::kill(rec.id() as i32, libc::SIGINT) };
    let out = rec.wait_with_output().unwrap();
    let _ = (plant.kill(), ctrl.kill(), plant.wait(), ctrl.wait());
    assert!(out.status.success(), "rig record did not stop cleanly: {}", out.status);
    let said = String::from_utf8_lossy(&out.stdout);
    let n: u64 = said.split_whitespace().nth(1).and_then(|v| v.parse().ok()).unwrap_or_else(|| panic!("{said}"));
    assert!(n > 100, "only {n} messages recorded");
    let check = Command::new(python_with_mcap()).arg(repo().join("tests/mcap_check.py")).arg(&file).output().unwrap();
    let text = String::from_utf8_lossy(&check.stdout);
    assert!(
        check.status.success(),
        "the file is not a valid, finished MCAP: {text}{}",
        String::from_utf8_lossy(&check.stderr)
    );
    assert!(text.contains("rig/v3/recorded/state\tjson\trig.RobotState"), "{text}");
}

/// With a tap (as in `rig sim`), the launcher's session is no subscriber of the
/// topics its peers copy: not of the state and wheel-command keys (plant-sim's), so no
/// state or command is sent to it on the control path, and, when the controller is the
/// rig's own, not of the reference and telemetry keys either; every other topic it
/// still subscribes to.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_a_tap_the_recorder_subscribes_to_no_topic_its_peers_copy() {
    use proto::keys::{Identity, Keys, Topic};
    use rig::run::observer::{CONTROLLER_TAP, PLANT_TAP};
    use rig_node::security::{CertOptions, IdentitySet};
    let dir = scratch("tap-subscriptions");
    let options = CertOptions::loopback(1).for_robots(&["tapped"]);
    let ids = IdentitySet::create(&dir.join("ids"), &options, None, &[], &[]).unwrap();
    let keys = Keys::new("tapped").unwrap();
    for peers in [None, Some(&[PLANT_TAP][..]), Some(&[PLANT_TAP, CONTROLLER_TAP][..])] {
        let [port] = rig::run::procs::free_ports::<1>().unwrap();
        let tap = peers.map(|p| (rig::run::observer::TapSocket::new(None, &dir).unwrap(), p));
        let observer =
            rig::run::observer::Observer::open(&keys, &ids.config_path(Identity::Rig), None, port, tap).await.unwrap();
        let tapped = |t: Topic| peers.is_some_and(|p| p.iter().any(|p| p.topics.contains(&t)));
        let args = rig_node::ZenohArgs {
            zenoh_config: Some(ids.config_path(Identity::Plant)),
            connect: vec![rig::run::procs::endpoint(port)],
            ..Default::default()
        };
        let plant = rig_node::open_session(&args, rig_node::Insecure::Refuse).await.unwrap();
        // Declarations travel: a publisher's match is awaited up to `wait_s`.
        let matching = |topic: Topic, wait_s: u64| {
            let (plant, key) = (plant.clone(), keys.key(topic));
            async move {
                let publisher = plant.declare_publisher(key).await.unwrap();
                let until = std::time::Instant::now() + std::time::Duration::from_secs(wait_s);
                loop {
                    let m = publisher.matching_status().await.unwrap().matching();
                    if m || std::time::Instant::now() > until {
                        return m;
                    }
                    tokio::time::sleep(std::time::Duration::from_millis(20)).await;
                }
            }
        };
        // The other subscriptions arrived (long waits: a loaded machine) before the
        // tapped ones are asked; they were declared together, so 2 s more is ample.
        assert!(matching(Topic::SimStatus, 30).await, "peers {peers:?}: sim status not subscribed");
        for topic in [Topic::State, Topic::WheelCmd, Topic::Reference, Topic::ControllerTelemetry] {
            let wait_s = if tapped(topic) { 2 } else { 30 };
            assert_eq!(matching(topic, wait_s).await, !tapped(topic), "peers {peers:?}: {topic:?}");
        }
        rig_node::close_session(plant).await.unwrap();
        observer.close().await.unwrap();
    }
}
