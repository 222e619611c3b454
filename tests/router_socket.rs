//! The router's Unix socket (`rig certs --router … --unix-socket PATH`): the processes
//! on the router's host link through it, each proving its identity's password, and
//! each may do there only what its identity may do over QUIC.
//!
//! Through one `rig router` process: the controller and the plant over the socket, an
//! observer over QUIC. The plant hears the controller's wheel commands and the observer
//! hears them too (a QUIC client of a router with a dictionary proves its password as
//! well); the rig's session hears the plant's states and never the controller's forged
//! ones. A client with a wrong password, another identity's user name with its own
//! password, or no password at all, never links (its session gives up), while the same
//! config with the right password links.

mod common;

use common::*;
use proto::keys::Keys;
use proto::{ClockKind, Header, RobotState, Role, SenderId, WheelCommand, WheelSpeeds};
use rig_node::ZenohArgs;
use serde_json::Value;
use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

fn command(seq: u64) -> Vec<u8> {
    let header = Header {
        seq,
        stamp_ns: 0,
        clock: ClockKind::Monotonic,
        sender: SenderId { role: Role::Controller, instance: 0 },
    };
    let wheels = WheelSpeeds { right_rad_s: 1.0, left_rad_s: 1.0 };
    proto::AnyMessage::WheelCmd(WheelCommand { header, state_seq: seq, wheels }).encode()
}

fn state(seq: u64, role: Role) -> Vec<u8> {
    let header = Header { seq, stamp_ns: 0, clock: ClockKind::Monotonic, sender: SenderId { role, instance: 0 } };
    proto::AnyMessage::State(RobotState { header, pose: Default::default(), wheels: Default::default() }).encode()
}

/// The rig's configs are JSON once their `//` comment lines are left out.
fn read_config(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap();
    let body: String = text.lines().filter(|l| !l.trim_start().starts_with("//")).collect::<Vec<_>>().join("\n");
    serde_json::from_str(&body).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// `config` written into `dir` as NAME.json5.
fn written(config: Value, dir: &Path, name: &str) -> PathBuf {
    let path = dir.join(format!("{name}.json5"));
    std::fs::write(&path, config.to_string()).unwrap();
    path
}

/// A session of `config`; a client gives up after `connect_timeout_s` without a link.
async fn open_within(
    config: PathBuf,
    insecure: rig_node::Insecure,
    connect_timeout_s: Option<f64>,
) -> Result<zenoh::Session, String> {
    let args = ZenohArgs { zenoh_config: Some(config), connect_timeout_s, ..Default::default() };
    rig_node::open_session(&args, insecure).await.map_err(|e| format!("{e:#}"))
}

async fn open(config: PathBuf, insecure: rig_node::Insecure) -> Result<zenoh::Session, String> {
    open_within(config, insecure, None).await
}

/// (sender role, seq) of every message `session` hears on `key`.
type Heard = Arc<Mutex<Vec<(Role, u64)>>>;

async fn listen(session: &zenoh::Session, key: String, topic: proto::Topic) -> (zenoh::pubsub::Subscriber<()>, Heard) {
    let heard: Heard = Arc::default();
    let h = heard.clone();
    let sub = session
        .declare_subscriber(key)
        .callback(move |s: zenoh::sample::Sample| {
            if let Ok(m) = proto::AnyMessage::decode(topic, &s.payload().to_bytes()) {
                let header = m.header();
                h.lock().unwrap().push((header.sender.role, header.seq));
            }
        })
        .await
        .unwrap();
    (sub, heard)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn through_the_routers_socket_each_identity_proves_its_password_and_keeps_its_rights() {
    let dir = scratch("router-socket");
    let run = dir.join("run");
    std::fs::DirBuilder::new().mode(0o700).create(&run).unwrap();
    let socket = run.join("router.sock");
    let certs = dir.join("certs");
    let router = format!("quic/127.0.0.1:{}", free_port());
    let out = run_ok(rig().args(["certs", "--router", &router, "--unix-socket"]).arg(&socket).arg("--out").arg(&certs));
    assert!(out.contains("through its Unix socket") && out.contains("NAME.unix.json5"), "{out}");
    for f in ["router.passwords", "controller.json5", "controller.unix.json5", "observer.json5"] {
        let mode = std::fs::metadata(certs.join(f)).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{f} holds a password: mode {mode:o}");
    }
    let config = |name: &str| certs.join(format!("{name}.json5"));

    let mut procs = Procs::new(&dir);
    procs.spawn("router", rig().args(["router", "--config"]).arg(config("router")));
    procs.wait_for_log("router", "listening on", Duration::from_secs(30));

    let keys = Keys::new(proto::keys::DEFAULT_ROBOT).unwrap();
    let refuse = rig_node::Insecure::Refuse;
    let plant = open(config("plant.unix"), refuse).await.unwrap();
    let rig_side = open(config("rig.unix"), refuse).await.unwrap();
    let observer = open(config("observer"), refuse).await.unwrap();
    let controller = open(config("controller.unix"), refuse).await.unwrap();
    let (_s1, plant_heard) = listen(&plant, keys.wheel_cmd(), proto::Topic::WheelCmd).await;
    let (_s2, observer_heard) = listen(&observer, keys.wheel_cmd(), proto::Topic::WheelCmd).await;
    let (_s3, rig_heard) = listen(&rig_side, keys.state(), proto::Topic::State).await;

    let heard = |h: &Heard, role: Role| h.lock().unwrap().iter().filter(|(r, _)| *r == role).count();
    let deadline = Instant::now() + Duration::from_secs(30);
    // Until every listener has heard what it may, the controller also forges the
    // plant's states all along; then 200 rounds more.
    let (mut seq, mut after) = (0, 0);
    while after < 200 {
        assert!(
            Instant::now() < deadline,
            "not heard within 30 s: plant {:?}, observer {:?}, rig {:?}\nrouter:\n{}",
            plant_heard.lock().unwrap().len(),
            observer_heard.lock().unwrap().len(),
            rig_heard.lock().unwrap(),
            procs.log("router")
        );
        seq += 1;
        controller.put(keys.wheel_cmd(), command(seq)).await.unwrap();
        controller.put(keys.state(), state(seq, Role::Controller)).await.unwrap();
        plant.put(keys.state(), state(seq, Role::PlantSim)).await.unwrap();
        let all = heard(&plant_heard, Role::Controller) > 0
            && heard(&observer_heard, Role::Controller) > 0
            && heard(&rig_heard, Role::PlantSim) > 0;
        if all {
            after += 1;
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    assert_eq!(heard(&rig_heard, Role::Controller), 0, "the controller's forged states reached the rig");
    assert!(heard(&rig_heard, Role::PlantSim) >= 200, "the plant's states: {}", heard(&rig_heard, Role::PlantSim));

    // Who may not link: each is the controller's socket config with one thing changed,
    // beside that config unchanged (which links, so the change is what refuses it).
    let base = read_config(&config("controller.unix"));
    let within = Some(3.0);
    let right = open_within(written(base.clone(), &dir, "right"), refuse, within).await;
    assert!(right.is_ok(), "the controller's socket config did not link: {:?}", right.err());
    let mut wrong_password = base.clone();
    wrong_password["transport"]["auth"]["usrpwd"]["password"] = "0123456789abcdef".into();
    let mut other_user = base.clone();
    let plant_password = read_config(&config("plant.unix"))["transport"]["auth"]["usrpwd"]["password"].clone();
    assert_ne!(plant_password, base["transport"]["auth"]["usrpwd"]["password"], "each identity has its own password");
    other_user["transport"]["auth"]["usrpwd"]["user"] = "plant.wheelbot".into();
    let mut no_password = base.clone();
    no_password["transport"].as_object_mut().unwrap().remove("auth");
    for (name, c, insecure) in [
        ("wrong-password", wrong_password, refuse),
        ("other-user", other_user, refuse),
        ("no-password", no_password.clone(), rig_node::Insecure::Warn),
    ] {
        let e = open_within(written(c, &dir, name), insecure, within).await.err();
        let e = e.unwrap_or_else(|| panic!("{name}: linked to the router"));
        assert!(e.contains("no link to the router at unixsock-stream/"), "{name}: {e}");
    }
    // Without a password, the rig's own check refuses the config before it links.
    let e = open(written(no_password, &dir, "no-password-refused"), refuse).await.err().unwrap_or_default();
    assert!(e.contains("Unix socket without user/password authentication"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
