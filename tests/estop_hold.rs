//! `rig estop --hold`: one operator session through the robot's router that puts the
//! heartbeat every period until its input ends, engages the e-stop on a line (a key
//! press on a terminal) and releases it on `r`, each confirmed by the plant side as
//! `rig estop` is; an observer hears the heartbeat while it holds and none after.
//! (The bridge's side, engaging the e-stop when the heartbeat lapses, is in
//! can-bridge/tests/bench_loop.rs.)

mod common;

use common::*;
use proto::keys::Keys;
use std::io::{BufRead, Write};
use std::process::Stdio;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_held_estop_beats_stops_on_a_key_releases_on_r_and_ends_with_its_input() {
    let r = RoutedRobot::start("estop-hold");
    let keys = Keys::new(proto::keys::DEFAULT_ROBOT).unwrap();
    let args = rig_node::ZenohArgs { zenoh_config: Some(r.certs.join("observer.json5")), ..Default::default() };
    let observer = rig_node::open_session(&args, rig_node::Insecure::Refuse).await.unwrap();
    let beats = Arc::new(AtomicU64::new(0));
    let b = beats.clone();
    let _sub = observer
        .declare_subscriber(keys.operator_heartbeat())
        .callback(move |s: zenoh::sample::Sample| {
            if let Ok(proto::AnyMessage::OperatorHeartbeat(e)) =
                proto::AnyMessage::decode(proto::Topic::OperatorHeartbeat, &s.payload().to_bytes())
            {
                if !e.engaged && e.header.sender.role == proto::Role::Tool {
                    b.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
        .await
        .unwrap();

    let mut hold = rig()
        .args(["estop", "--hold", "--heartbeat-period-s", "0.05", "--zenoh-config"])
        .arg(r.certs.join("operator.json5"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = hold.stdin.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let stdout = hold.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let stderr = hold.stderr.take().unwrap();
    let said = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    let next_line = |what: &str| -> String {
        let line = rx.recv_timeout(Duration::from_secs(20)).unwrap_or_else(|e| panic!("no line for {what}: {e}"));
        assert!(line.contains(what), "{line}");
        line
    };

    // The heartbeat flows before any key.
    let deadline = Instant::now() + Duration::from_secs(20);
    while beats.load(Ordering::Relaxed) < 10 {
        assert!(Instant::now() < deadline, "heard {} heartbeats", beats.load(Ordering::Relaxed));
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    writeln!(stdin).unwrap();
    next_line("e-stop engaged on rig/v3/wheelbot/estop: confirmed by PlantSim");
    writeln!(stdin, "r").unwrap();
    next_line("e-stop released on rig/v3/wheelbot/estop/release: confirmed by PlantSim");
    let before = beats.load(Ordering::Relaxed);
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(beats.load(Ordering::Relaxed) > before, "the heartbeat stopped after the requests");
    drop(stdin);
    let status = tokio::task::spawn_blocking(move || hold.wait()).await.unwrap().unwrap();
    let said = said.join().unwrap();
    assert!(status.success(), "{status}: {said}");
    assert!(said.contains("the heartbeat stopped"), "{said}");
    let after = beats.load(Ordering::Relaxed);
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(beats.load(Ordering::Relaxed), after, "a heartbeat after the input ended");
    let plant = r.procs.log("plant-sim");
    assert!(plant.contains("e-stop engaged=true") && plant.contains("e-stop engaged=false"), "{plant}");
    observer.close().await.unwrap();
}
