//! Bad input over Zenoh: malformed payloads, payloads of another protocol version and
//! non-finite commands reach a real plant-sim process; they are counted and dropped,
//! never applied, and the process keeps running.

mod common;

use proto::{keys::Keys, ClockKind, Header, Role, SenderId, SimPhase, SimStatus, WheelCommand, WheelSpeeds};
use rig_node::{Pub, Sub, ZenohArgs};
use std::process::{Command, Stdio};
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plant_sim_counts_and_drops_bad_commands() {
    let dir = common::scratch("robustness");
    let scenario = common::scenario_with(&dir, &[("duration_s", "2.0")]);
    let port = common::free_port();
    let robot = "robust";
    let log = std::fs::File::create(dir.join("plant-sim.log")).unwrap();
    let mut plant = Command::new(common::sibling_binary("plant-sim"))
        .args([
            "--realtime",
            "--wait-for-start",
            "--robot",
            robot,
            "--listen",
            &format!("tcp/127.0.0.1:{port}"),
            "--scenario",
        ])
        .arg(&scenario)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();

    let session = rig_node::open_session(
        &ZenohArgs {
            zenoh_config: None,
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            insecure: true,
            ..Default::default()
        },
        rig_node::Insecure::Refuse,
    )
    .await
    .unwrap();
    let keys = Keys::new(robot).unwrap();
    let status: Sub<SimStatus> = Sub::declare(&session, keys.sim_status()).await.unwrap();
    let cmd: Pub<WheelCommand> = Pub::declare(&session, keys.wheel_cmd()).await.unwrap();
    let raw = session.declare_publisher(keys.wheel_cmd()).await.unwrap();
    let foreign = session.declare_publisher("rig/v9/robust/state").await.unwrap();
    let control: Pub<proto::SimControl> = Pub::declare(&session, keys.sim_control()).await.unwrap();
    let states: Sub<proto::RobotState> = Sub::declare(&session, keys.state()).await.unwrap();
    let header = |seq| Header {
        seq,
        stamp_ns: 0,
        clock: ClockKind::Monotonic,
        sender: SenderId { role: Role::Tool, instance: 1 },
    };
    // Start, repeated until the plant runs (declarations take a moment to propagate).
    let mut first_state = None;
    for _ in 0..100 {
        control.put(&proto::SimControl { header: header(0), command: proto::RunCommand::Start }).await.unwrap();
        if let Ok(s) = tokio::time::timeout(Duration::from_millis(200), states.recv()).await {
            first_state = s;
            break;
        }
    }
    assert!(first_state.is_some(), "plant-sim never started");
    // Let it publish a few dozen states, so the commands below answer published ones.
    tokio::time::sleep(Duration::from_millis(100)).await;

    // Two malformed payloads: garbage, and a well-formed command of protocol v9.
    raw.put(vec![0xFFu8, 0x00, 0x13]).await.unwrap();
    let mut v9 = proto::encode(&WheelCommand {
        header: header(1),
        state_seq: 1,
        wheels: WheelSpeeds { right_rad_s: 1.0, left_rad_s: 1.0 },
    });
    v9[0] = 9;
    raw.put(v9).await.unwrap();
    // A peer on the v9 key space.
    foreign.put(vec![9u8, 0, 0]).await.unwrap();
    // Non-finite commands, answering states that were published.
    for (i, bad) in [f64::NAN, f64::INFINITY].into_iter().enumerate() {
        cmd.put(&WheelCommand {
            header: header(2 + i as u64),
            state_seq: 10 + i as u64,
            wheels: WheelSpeeds { right_rad_s: bad, left_rad_s: 0.0 },
        })
        .await
        .unwrap();
    }

    let final_status = tokio::time::timeout(Duration::from_secs(30), async {
        loop {
            let s = status.recv().await.expect("status stream");
            if s.phase != SimPhase::Running {
                return s;
            }
        }
    })
    .await
    .expect("plant-sim finishes");
    let exit = plant.wait().unwrap();
    assert!(exit.success(), "plant-sim exited with {exit}");
    assert_eq!(final_status.phase, SimPhase::Finished);
    assert_eq!(final_status.malformed_messages, 2, "{final_status:?}");
    assert_eq!(final_status.rejected_commands, 2, "{final_status:?}");
    assert_eq!(final_status.latency.samples, 0, "no command was applied");
    let log = std::fs::read_to_string(dir.join("plant-sim.log")).unwrap();
    assert!(log.contains("a peer speaks another protocol version") && log.contains("peer_version=9"), "{log}");
    assert!(log.contains("dropping malformed WheelCommand"), "{log}");
    session.close().await.unwrap();
}
