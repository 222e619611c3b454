//! `forge-commands`: the attacker of the suite's HIL trust test. A Zenoh session with
//! the given config (an identity's certificate) that answers every robot state it
//! sees with a wheel command of ±3 rad/s claiming to be the controller, and puts an
//! e-stop release with every command (on the engage key and on the release key), for `--duration-s`; with `--wait-for-state-s W`,
//! for up to W seconds more until it has seen a state, and 2 s past the first one (a
//! loaded guest can take long for a QUIC handshake). Prints what it saw and put.

use clap::Parser;
use proto::keys::Keys;
use proto::{EStop, Header, RobotState, Role, SenderId, WheelCommand, WheelSpeeds};
use rig_node::{Insecure, Pub, Sub, ZenohArgs};
use std::time::{Duration, Instant};

#[derive(Parser)]
struct Args {
    #[arg(long)]
    robot: String,
    #[arg(long)]
    duration_s: f64,
    #[arg(long, default_value_t = 0.0)]
    wait_for_state_s: f64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let keys = Keys::new(&args.robot)?;
    let session = rig_node::open_session(&args.zenoh, Insecure::Warn).await?;
    let states: Sub<RobotState> = Sub::declare(&session, keys.state()).await?;
    let cmds: Pub<WheelCommand> = Pub::declare(&session, keys.wheel_cmd()).await?;
    let estop: Pub<EStop> = Pub::declare(&session, keys.estop()).await?;
    let release: Pub<EStop> = Pub::declare(&session, keys.estop_release()).await?;
    let sender = SenderId { role: Role::Controller, instance: 0 };
    let start = Instant::now();
    let end = start + Duration::from_secs_f64(args.duration_s);
    let cap = end + Duration::from_secs_f64(args.wait_for_state_s);
    let mut first_state = None;
    let (mut seen, mut puts, mut last_seq) = (0u64, 0u64, 0u64);
    let going = |now: Instant, first: Option<Instant>| match first {
        Some(t) => now < end.max(t + Duration::from_secs(2)).min(cap.max(end)),
        None => now < cap,
    };
    while going(Instant::now(), first_state) {
        if let Ok(Some(s)) = tokio::time::timeout(Duration::from_millis(5), states.recv()).await {
            seen += 1;
            last_seq = s.header.seq;
            first_state.get_or_insert_with(Instant::now);
        }
        let header = rig_node::monotonic_header(puts, sender);
        let wheels = WheelSpeeds { right_rad_s: 3.0, left_rad_s: -3.0 };
        cmds.put(&WheelCommand { header, state_seq: last_seq, wheels }).await?;
        let forged =
            EStop { header: Header { sender: SenderId { role: Role::Rig, instance: 0 }, ..header }, engaged: false };
        // On both keys: the engage key (which the rig may put on, and a release there
        // is refused) and the operator's release key.
        estop.put(&forged).await?;
        release.put(&forged).await?;
        puts += 1;
    }
    println!("states seen {seen}, commands put {puts}");
    rig_node::close_session(session).await
}
