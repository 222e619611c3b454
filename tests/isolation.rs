//! What a stolen key gives through the robot's router (`rig router`, from `rig certs
//! --router quic/…`), with a real-time plant-sim behind it:
//!
//! - the router's own key, as a client over QUIC: its wheel commands and its e-stop
//!   releases (on either key) reach nobody (the router's access control gives the
//!   `router` subject nothing to put);
//! - the rig's key: its release on the engage key is forwarded (the rig may engage),
//!   and plant-sim refuses it and logs so; on the release key it reaches nobody.
//!
//! Positive controls: the controller's commands and the operator's release (then
//! heeded by plant-sim) are heard by an observer through the same router.

mod common;

use common::*;
use proto::keys::Keys;
use proto::{AnyMessage, ClockKind, EStop, Header, Role, SenderId, Topic, WheelCommand, WheelSpeeds};
use rig_node::ZenohArgs;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Sequence numbers of the forgeries: what an observer hears at or above them was
/// forged.
const THIEF_SEQ: u64 = 1 << 40;
const RIG_SEQ: u64 = 1 << 41;

fn header(seq: u64, role: Role) -> Header {
    Header { seq, stamp_ns: 0, clock: ClockKind::Monotonic, sender: SenderId { role, instance: 7 } }
}

fn command(seq: u64, role: Role) -> Vec<u8> {
    let wheels = WheelSpeeds { right_rad_s: 20.0, left_rad_s: -20.0 };
    AnyMessage::WheelCmd(WheelCommand { header: header(seq, role), state_seq: seq, wheels }).encode()
}

fn estop(seq: u64, role: Role, engaged: bool) -> Vec<u8> {
    AnyMessage::EStop(EStop { header: header(seq, role), engaged }).encode()
}

async fn open(config: PathBuf) -> zenoh::Session {
    let args = ZenohArgs { zenoh_config: Some(config.clone()), ..Default::default() };
    rig_node::open_session(&args, rig_node::Insecure::Refuse)
        .await
        .unwrap_or_else(|e| panic!("{}: {e:#}", config.display()))
}

/// The sequence numbers `session` hears on `key`.
type Heard = Arc<Mutex<Vec<u64>>>;

async fn listen(session: &zenoh::Session, key: String, topic: Topic) -> (zenoh::pubsub::Subscriber<()>, Heard) {
    let heard: Heard = Arc::default();
    let h = heard.clone();
    let sub = session
        .declare_subscriber(key)
        .callback(move |s: zenoh::sample::Sample| {
            if let Ok(m) = AnyMessage::decode(topic, &s.payload().to_bytes()) {
                h.lock().unwrap().push(m.header().seq);
            }
        })
        .await
        .unwrap();
    (sub, heard)
}

/// A client config of the router's identity: the observer's, with the router's
/// certificate and key (what someone who read `router.key` would make).
fn with_router_key(certs: &Path) -> PathBuf {
    let text = std::fs::read_to_string(certs.join("observer.json5")).unwrap();
    assert!(text.contains("observer.key"), "{text}");
    let stolen = text.replace("observer.pem", "router.pem").replace("observer.key", "router.key");
    let path = certs.join("thief.json5");
    std::fs::write(&path, stolen).unwrap();
    path
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn through_the_router_a_stolen_key_moves_no_wheel_and_only_the_operator_releases_the_estop() {
    let RoutedRobot { procs, certs, .. } = RoutedRobot::start("isolation");

    let config = |name: &str| certs.join(format!("{name}.json5"));
    let keys = Keys::new(proto::keys::DEFAULT_ROBOT).unwrap();
    let observer = open(config("observer")).await;
    let controller = open(config("controller")).await;
    let rig_side = open(config("rig")).await;
    let operator = open(config("operator")).await;
    let thief = open(with_router_key(&certs)).await;
    let (_s1, cmds) = listen(&observer, keys.wheel_cmd(), Topic::WheelCmd).await;
    let (_s2, engages) = listen(&observer, keys.estop(), Topic::EStop).await;
    let (_s3, releases) = listen(&observer, keys.estop_release(), Topic::EStopRelease).await;

    let count = |h: &Heard, from: u64, to: u64| h.lock().unwrap().iter().filter(|s| (from..to).contains(*s)).count();
    let deadline = Instant::now() + Duration::from_secs(30);
    let (mut seq, mut after) = (0, 0);
    // Until the observer has heard the controller's commands and the rig's releases on
    // the engage key (so the thief's would have been heard too); then 200 rounds more.
    while after < 200 {
        assert!(Instant::now() < deadline, "not heard within 30 s:\nrouter:\n{}", procs.log("router"));
        seq += 1;
        controller.put(keys.wheel_cmd(), command(seq, Role::Controller)).await.unwrap();
        thief.put(keys.wheel_cmd(), command(THIEF_SEQ + seq, Role::Controller)).await.unwrap();
        thief.put(keys.estop(), estop(THIEF_SEQ + seq, Role::Tool, false)).await.unwrap();
        thief.put(keys.estop_release(), estop(THIEF_SEQ + seq, Role::Tool, false)).await.unwrap();
        rig_side.put(keys.estop(), estop(RIG_SEQ + seq, Role::Rig, false)).await.unwrap();
        rig_side.put(keys.estop_release(), estop(RIG_SEQ + seq, Role::Rig, false)).await.unwrap();
        if count(&cmds, 0, THIEF_SEQ) > 0 && count(&engages, RIG_SEQ, u64::MAX) > 0 {
            after += 1;
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(count(&cmds, THIEF_SEQ, RIG_SEQ), 0, "the router's key commanded the wheels");
    assert_eq!(count(&engages, THIEF_SEQ, RIG_SEQ), 0, "the router's key put an e-stop");
    assert_eq!(releases.lock().unwrap().len(), 0, "a release on estop/release from someone but the operator");
    let plant_log = procs.log("plant-sim");
    assert!(plant_log.contains("e-stop release refused"), "{plant_log}");
    assert!(!plant_log.contains("e-stop engaged=false"), "plant-sim heeded a forged release:\n{plant_log}");

    // The operator engages, then releases on the release key: heard, and heeded.
    operator.put(keys.estop(), estop(1, Role::Tool, true)).await.unwrap();
    procs.wait_for_log("plant-sim", "e-stop engaged=true", Duration::from_secs(10));
    let deadline = Instant::now() + Duration::from_secs(10);
    while !procs.log("plant-sim").contains("e-stop engaged=false") {
        assert!(Instant::now() < deadline, "the operator's release was not heeded:\n{}", procs.log("plant-sim"));
        operator.put(keys.estop_release(), estop(2, Role::Tool, false)).await.unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(!releases.lock().unwrap().is_empty(), "the observer did not hear the operator's release");
    for s in [observer, controller, rig_side, operator, thief] {
        s.close().await.unwrap();
    }
}
