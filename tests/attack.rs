//! A `rig sim` run under attack: while it runs, three Zenoh sessions that are not the
//! run's processes publish forged and replayed messages on every key of its robot.
//! One holds the run's own observer certificate (it may subscribe, so it sees the
//! real states and answers them with forged commands); two hold certificates of the
//! right names, `controller` and `plant`, from another CA. The run's trace must be
//! byte-identical to the same run without them, and no forged message may be in its
//! recording.

mod common;

use common::*;
use proto::keys::{Identity, Keys};
use proto::{AnyMessage, EStop, Header, RobotState, RunCommand, SimControl, SimPhase, Topic, WheelCommand};
use rig_node::security::{CertOptions, IdentitySet};
use rig_node::ZenohArgs;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

const ROBOT: &str = "attacked";
/// The sender instance of every forged message (the run's processes are instance 0).
const FORGED_INSTANCE: u32 = 0xA77A;

fn sim(out: &Path) -> Command {
    let mut c = rig();
    c.args(["sim", "--controller", "fuzzy", "--robot", ROBOT, "--out"]).arg(out);
    c
}

async fn session(config: PathBuf, connect: &[String]) -> zenoh::Session {
    let args =
        ZenohArgs { zenoh_config: Some(config), listen: vec![], connect: connect.to_vec(), ..Default::default() };
    rig_node::open_session(&args, rig_node::Insecure::Refuse).await.unwrap()
}

/// Forged versions of a real message `m`: a replay of it, and a copy from another
/// sender; for states also a jump of the sequence number and another plant instance,
/// and commands of ±500 rad/s answering them.
fn forgeries(m: &AnyMessage) -> Vec<AnyMessage> {
    let mut out = vec![m.clone()];
    let mut other = m.clone();
    other.header_mut().sender.instance = FORGED_INSTANCE;
    out.push(other);
    if let AnyMessage::State(s) = m {
        let header = Header { sender: proto::SenderId { instance: FORGED_INSTANCE, ..s.header.sender }, ..s.header };
        let wheels = proto::WheelSpeeds { right_rad_s: 500.0, left_rad_s: -500.0 };
        out.push(AnyMessage::WheelCmd(WheelCommand { header, state_seq: s.header.seq, wheels }));
        out.push(AnyMessage::State(RobotState { header: Header { seq: 1 << 62, ..header }, ..*s }));
    }
    if let AnyMessage::SimStatus(s) = m {
        out.push(AnyMessage::SimStatus(proto::SimStatus { phase: SimPhase::Finished, ..*s }));
    }
    out
}

/// Messages no real message is needed for: e-stop release and engage, stop and start.
fn standing_forgeries() -> Vec<AnyMessage> {
    let header = Header {
        seq: 0,
        stamp_ns: 0,
        clock: proto::ClockKind::Monotonic,
        sender: proto::SenderId { role: proto::Role::Rig, instance: FORGED_INSTANCE },
    };
    let mut out =
        vec![AnyMessage::EStop(EStop { header, engaged: false }), AnyMessage::EStop(EStop { header, engaged: true })];
    for command in [RunCommand::Stop, RunCommand::Start] {
        out.push(AnyMessage::SimControl(SimControl { header, command }));
    }
    out
}

#[derive(Default)]
struct Tally {
    /// Real states the observer-certificate session received.
    states_seen: AtomicU64,
    /// Forged puts made after the observer had seen a real state.
    puts_during_run: AtomicU64,
}

/// Attacks until `stop`: the observer session captures every real message and all
/// three sessions put its forgeries, the standing ones and junk on every key.
async fn attack(insider: zenoh::Session, outsiders: Vec<zenoh::Session>, stop: Arc<AtomicBool>, tally: Arc<Tally>) {
    let keys = Keys::new(ROBOT).unwrap();
    let captured: Arc<Mutex<Vec<AnyMessage>>> = Arc::default();
    let (c, t) = (captured.clone(), tally.clone());
    let k = keys.clone();
    let _sub = insider
        .declare_subscriber(keys.all())
        .callback(move |s: zenoh::sample::Sample| {
            let Some(topic) = k.topic_of(s.key_expr().as_str()) else { return };
            if let Ok(m) = AnyMessage::decode(topic, &s.payload().to_bytes()) {
                if topic == Topic::State {
                    t.states_seen.fetch_add(1, Ordering::Relaxed);
                }
                c.lock().unwrap().push(m);
            }
        })
        .await
        .unwrap();
    let sessions: Vec<&zenoh::Session> = std::iter::once(&insider).chain(&outsiders).collect();
    while !stop.load(Ordering::Relaxed) {
        let batch: Vec<AnyMessage> = std::mem::take(&mut *captured.lock().unwrap());
        let mut forged: Vec<AnyMessage> = batch.iter().flat_map(forgeries).collect();
        forged.extend(standing_forgeries());
        for s in &sessions {
            for m in &forged {
                s.put(keys.key(m.topic()), m.encode()).await.unwrap();
            }
            for t in Topic::ALL {
                s.put(keys.key(t), vec![0xFFu8, 0x13, 0x37]).await.unwrap();
            }
        }
        if tally.states_seen.load(Ordering::Relaxed) > 0 {
            tally.puts_during_run.fetch_add((forged.len() * sessions.len()) as u64, Ordering::Relaxed);
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

/// Every message of a run's recording, decoded from its exact payload bytes.
fn recorded_messages(mcap: &Path) -> Vec<AnyMessage> {
    let samples = rig::record::wire_samples(mcap).unwrap();
    samples.iter().map(|s| s.message().expect("every recorded sample decodes").clone()).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_messages_from_outside_the_run_change_nothing() {
    let dir = scratch("attack");
    let clean = dir.join("clean");
    run_ok(&mut sim(&clean));

    // Certificates with the run's names, from a CA of the attacker's own.
    let foreign = IdentitySet::create(&dir.join("foreign-ca"), &CertOptions::loopback(1), None, &[], &[]).unwrap();
    let attacked = dir.join("attacked");
    let op = dir.join("op");
    let mut child =
        sim(&attacked).arg("--operator-keys").arg(&op).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    let (_ids, endpoints, rest) = run_identities(&mut child);
    // The run's observer identity, written where --operator-keys asked.
    let observer = copy_run_identity(&op, &dir.join("observer"), Identity::Observer);

    let insider = session(observer, &endpoints).await;
    let mut outsiders = Vec::new();
    for id in [Identity::Controller, Identity::Plant] {
        outsiders.push(session(foreign.config_path(id), &endpoints).await);
    }
    let (stop, tally) = (Arc::new(AtomicBool::new(false)), Arc::new(Tally::default()));
    let attacker = tokio::spawn(attack(insider, outsiders.clone(), stop.clone(), tally.clone()));
    let status = tokio::task::spawn_blocking(move || child.wait().unwrap()).await.unwrap();
    let mut peers = Vec::new();
    for s in &outsiders {
        peers.push(s.info().peers_zid().await.count());
    }
    stop.store(true, Ordering::Relaxed);
    attacker.await.unwrap();
    let log = rest.join().unwrap();

    assert!(status.success(), "the attacked run failed: {status}\n{log}");
    let (seen, puts) = (tally.states_seen.load(Ordering::Relaxed), tally.puts_during_run.load(Ordering::Relaxed));
    assert!(seen >= 100, "the observer saw {seen} states: it was not connected during the run");
    assert!(puts >= 1000, "only {puts} forged messages were put during the run");
    assert_eq!(peers, [0, 0], "a session with another CA's certificate connected");
    let (a, b) = (std::fs::read(clean.join("trace.csv")).unwrap(), std::fs::read(attacked.join("trace.csv")).unwrap());
    assert!(a == b, "the attacked run's trace differs from the clean run's");
    // The junk put on every key never arrived either: the recorder counted none.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(attacked.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["rejected_samples"]["malformed"], 0, "{:#}", summary["rejected_samples"]);
    let recorded = recorded_messages(&attacked.join("run.mcap"));
    assert!(recorded.len() > 5000, "{} messages recorded", recorded.len());
    // The same distinct messages (a lockstep state may be sent twice: a retransmission).
    let distinct = |ms: &[AnyMessage], t: Topic| -> std::collections::BTreeSet<Vec<u8>> {
        ms.iter().filter(|m| m.topic() == t).map(AnyMessage::encode).collect()
    };
    let clean_recorded = recorded_messages(&clean.join("run.mcap"));
    for t in [Topic::State, Topic::WheelCmd] {
        assert!(distinct(&recorded, t) == distinct(&clean_recorded, t), "the {t} messages differ from the clean run's");
    }
    let forged: Vec<_> = recorded.iter().filter(|m| m.header().sender.instance == FORGED_INSTANCE).collect();
    assert!(forged.is_empty(), "{} forged messages reached the recorder, e.g. {:?}", forged.len(), forged[0]);
}
