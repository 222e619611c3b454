//! One certificate set for a fleet (`rig certs --robot alpha --robot beta`): robot
//! alpha's controller cannot drive robot beta. Beta's plant session hears beta's own
//! controller on beta's keys and alpha's controller on alpha's keys (so alpha's link
//! is up and its puts flow), and never alpha's controller on beta's keys: not its
//! wheel commands, not its liveliness token. A node started for one robot with
//! another robot's config is refused at start, naming the robots the config is for.

mod common;

use common::*;
use proto::keys::Keys;
use proto::{ClockKind, Header, Role, SenderId, WheelCommand, WheelSpeeds};
use rig_node::ZenohArgs;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

async fn session(config: PathBuf, listen: Vec<String>, connect: Vec<String>) -> zenoh::Session {
    let args = ZenohArgs { zenoh_config: Some(config), listen, connect, ..Default::default() };
    rig_node::open_session(&args, rig_node::Insecure::Refuse).await.unwrap()
}

fn command(instance: u32, seq: u64, right_rad_s: f64) -> Vec<u8> {
    let header =
        Header { seq, stamp_ns: 0, clock: ClockKind::Monotonic, sender: SenderId { role: Role::Controller, instance } };
    let wheels = WheelSpeeds { right_rad_s, left_rad_s: right_rad_s };
    proto::AnyMessage::WheelCmd(WheelCommand { header, state_seq: seq, wheels }).encode()
}

/// (key, sender instance) of every wheel command `rx` heard.
type Heard = Arc<Mutex<Vec<(String, u32)>>>;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_alphas_controller_cannot_drive_robot_beta() {
    let dir = scratch("fleet");
    let certs = dir.join("certs");
    let out = run_ok(rig().args(["certs", "--robot", "alpha", "--robot", "beta", "--out"]).arg(&certs));
    assert!(out.contains("robot alpha:") && out.contains("robot beta:"), "{out}");
    let config = |robot: &str, id: &str| certs.join(robot).join(format!("{id}.json5"));
    let (alpha, beta) = (Keys::new("alpha").unwrap(), Keys::new("beta").unwrap());

    let port = free_port();
    let listen = format!("quic/127.0.0.1:{port}");
    let plant = session(config("beta", "plant"), vec![listen.clone()], vec![]).await;
    let heard: Heard = Arc::default();
    let mut subs = Vec::new();
    for key in [beta.wheel_cmd(), alpha.wheel_cmd()] {
        let h = heard.clone();
        let sub = plant
            .declare_subscriber(&key)
            .callback(move |s: zenoh::sample::Sample| {
                if let Ok(proto::AnyMessage::WheelCmd(c)) =
                    proto::AnyMessage::decode(proto::Topic::WheelCmd, &s.payload().to_bytes())
                {
                    h.lock().unwrap().push((s.key_expr().as_str().to_owned(), c.header.sender.instance));
                }
            })
            .await
            .unwrap();
        subs.push(sub);
    }
    let tokens: Arc<Mutex<Vec<String>>> = Arc::default();
    let t = tokens.clone();
    let _alive = plant
        .liveliness()
        .declare_subscriber(format!("{}/**", beta.all().trim_end_matches("/**")))
        .callback(move |s: zenoh::sample::Sample| t.lock().unwrap().push(s.key_expr().as_str().to_owned()))
        .await
        .unwrap();

    let alpha_controller = session(config("alpha", "controller"), vec![], vec![listen.clone()]).await;
    let beta_controller = session(config("beta", "controller"), vec![], vec![listen.clone()]).await;
    // Alpha's controller claims to be beta's controller node, too.
    let _forged_token = alpha_controller.liveliness().declare_token(beta.alive("controller")).await.unwrap();

    let (alpha_id, beta_id) = (0xA1, 0xB2);
    let has = |key: &str, instance: u32| heard.lock().unwrap().iter().any(|(k, i)| k == key && *i == instance);
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut seq = 0;
    // Until beta's plant has heard both controls, alpha's controller puts on beta's keys
    // all along; then 200 more rounds of it.
    let mut after = 0;
    while after < 200 {
        assert!(Instant::now() < deadline, "the controls were not heard within 20 s: {:?}", heard.lock().unwrap());
        seq += 1;
        alpha_controller.put(beta.wheel_cmd(), command(alpha_id, seq, 500.0)).await.unwrap();
        alpha_controller.put(alpha.wheel_cmd(), command(alpha_id, seq, 1.0)).await.unwrap();
        beta_controller.put(beta.wheel_cmd(), command(beta_id, seq, 2.0)).await.unwrap();
        if has(&beta.wheel_cmd(), beta_id) && has(&alpha.wheel_cmd(), alpha_id) {
            after += 1;
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    assert!(!has(&beta.wheel_cmd(), alpha_id), "beta's plant took a command of alpha's controller");
    let tokens = tokens.lock().unwrap().clone();
    assert!(!tokens.contains(&beta.alive("controller")), "alpha's controller declared beta's token: {tokens:?}");

    // A controller node of robot beta given alpha's config is refused before it links.
    let e = run_fails_within(
        std::process::Command::new(sibling_binary("controller"))
            .args(["--robot", "beta", "--kind", "fuzzy", "--scenario"])
            .arg(paper_scenario())
            .arg("--zenoh-config")
            .arg(config("alpha", "controller")),
        Duration::from_secs(60),
    );
    assert!(e.contains("holds an identity of robot alpha, not beta"), "controller with another robot's config: {e}");
    let _ = std::fs::remove_dir_all(Path::new(&dir));
}
