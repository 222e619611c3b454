//! `can-bridge --config FILE`: the rig's wheels on SocketCAN. Subscribes to wheel
//! commands and e-stops, drives two motor axes over CAN, and publishes the odometry as
//! the same robot-state message on the same key as plant-sim, plus the drive status.

use anyhow::Context;
use can_bridge::bridge::{Bridge, Outputs};
use can_bridge::bus::BusEvent;
use can_bridge::config::{BridgeConfig, DriveKind};
use clap::Parser;
use proto::{keys::Keys, BusState, BusStatus, DriveStatus, EStop, LoopDelay, RobotState, Role, SenderId, WheelCommand};
use rig_node::can::{from_socketcan, to_socketcan};
use rig_node::{monotonic_ns, shutdown_signal, Pub, Sub, ZenohArgs};
use socketcan::tokio::CanSocket;
use socketcan::{CanFrame, EmbeddedFrame, SocketOptions};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// Frames buffered between the interfaces' reader tasks and the bridge loop.
const FRAME_QUEUE: usize = 4096;
/// After a failed CAN read, the next is tried this much later.
const READ_ERROR_BACKOFF: Duration = Duration::from_millis(10);

/// Bridge between the rig's Zenoh protocol and wheel drives on SocketCAN: ODrive axes,
/// CANopen CiA 402 drives or a ZLAC8015D, as the bridge config names them.
#[derive(Debug, Parser)]
#[command(name = "can-bridge", version)]
struct Args {
    /// Bridge configuration (deploy/can/bench.toml, deploy/can/robot-odrive.toml);
    /// `--config` is the old spelling.
    #[arg(long = "bridge-config", alias = "config")]
    config: PathBuf,
    /// Use this CAN interface for both wheels, whatever the file says (`--interface`
    /// is the old spelling).
    #[arg(long = "can", alias = "interface")]
    interface: Option<String>,
    /// Robot name in the key expressions (rig/v3/<robot>/...).
    #[arg(long, default_value = proto::keys::DEFAULT_ROBOT)]
    robot: String,
    /// Instance number in message headers (default: the process id).
    #[arg(long)]
    instance: Option<u32>,
    /// Before bringing the axes up, wait for the liveliness token of this node of the
    /// robot (repeat for several; `rig hil` names `rig` and `controller`), so that its
    /// subscriptions are known when the first state goes out.
    #[arg(long = "wait-for", value_name = "NODE")]
    wait_for: Vec<String>,
    /// How long `--wait-for` waits before giving up (exit 1).
    #[arg(long, default_value_t = 30.0, value_parser = rig_node::number_in(0.1, 3600.0), value_name = "S")]
    wait_for_s: f64,
    /// Exit (status 1, the drives' errors logged) when the start-up failed for good:
    /// never ready, and no retry left or a drive unheard for the start-up timeout.
    /// Without it the bridge waits for its drives (`rig hil` passes it).
    #[arg(long)]
    exit_on_start_failure: bool,
    /// CANopen drives: how often they send their TPDOs (a state each), ms, whatever
    /// `[canopen] tpdo_event_timer_ms` says (`rig hil` passes the control period).
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..), value_name = "MS")]
    tpdo_event_timer_ms: Option<u16>,
    #[command(flatten)]
    zenoh: ZenohArgs,
    #[command(flatten)]
    rt: rig_node::rt::RtArgs,
    #[command(flatten)]
    mem: rig_node::rt::MemArgs,
}

/// The open CAN sockets, with the name of their interface.
type Sockets = Vec<(String, Arc<CanSocket>)>;

struct Io {
    sockets: Sockets,
    /// Socket index per node id.
    route: [usize; 128],
    drive: DriveKind,
    states: Pub<RobotState>,
    status: Pub<DriveStatus>,
    loop_delay: Pub<LoopDelay>,
    bus: Pub<BusStatus>,
}

impl Io {
    async fn emit(&self, bridge: &mut Bridge, out: Outputs) -> anyhow::Result<()> {
        let heartbeat = bridge.heartbeat_cob_id();
        for f in &out.frames {
            // The bridge's own heartbeat goes to every interface: each drive watches it.
            let to = if Some(f.id) == heartbeat {
                0..self.sockets.len()
            } else {
                let i = self.route[usize::from(self.drive.frame_node(f)) & 127];
                i..i + 1
            };
            for (iface, sock) in &self.sockets[to] {
                if let Err(e) = sock.write_frame(to_socketcan(f)).await {
                    bridge.count_bus_error();
                    tracing::warn!(interface = %iface, error = %e, "CAN write failed");
                }
            }
        }
        if let Some(s) = &out.state {
            tracing::trace!(
                seq = s.header.seq,
                x = s.pose.x_m,
                y = s.pose.y_m,
                right = s.wheels.right_rad_s,
                left = s.wheels.left_rad_s,
                "state"
            );
            self.states.put(s).await?;
        }
        if let Some(s) = &out.status {
            self.status.put(s).await?;
            self.loop_delay.put(&bridge.loop_delay(s.header.stamp_ns)).await?;
            self.bus.put(&bridge.bus_status(s.header.stamp_ns)).await?;
        }
        Ok(())
    }
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    rig_node::init_tracing();
    let args: Args = rig_node::cli::parse();
    // Before the session: the threads Zenoh starts inherit the scheduling.
    rig_node::rt::apply_to_process(&args.rt, &args.mem);
    let mut cfg = rig_node::config::bridge(&args.config)?;
    let drive = cfg.drive();
    if let Some(i) = &args.interface {
        cfg.right.interface = i.clone();
        cfg.left.interface = i.clone();
    }
    if let Some(ms) = args.tpdo_event_timer_ms {
        cfg.canopen.tpdo_event_timer_ms = ms;
    }
    if drive.is_canopen() {
        let co = &cfg.canopen;
        tracing::info!(
            heartbeat = format!("0x{:03X}", 0x700 + u16::from(co.master_node_id)),
            period_ms = co.master_heartbeat_period_ns / 1_000_000,
            consumer_time_ms = co.consumer_time_ms,
            abort_connection_option = co.abort_connection_option,
            "the drives watch the bridge's heartbeat (0x1016) and act on its loss (0x6007)"
        );
        for node in cfg.unwatched_nodes() {
            tracing::warn!(
                node,
                "heartbeat_consumer = false: this drive does not watch the bridge; if can-bridge dies, it keeps its last target velocity"
            );
        }
    }
    let keys = Keys::new(&args.robot).context("--robot")?;
    let id = SenderId { role: Role::CanBridge, instance: args.instance.unwrap_or_else(std::process::id) };
    let (sockets, route) = open_sockets(&cfg)?;
    let (drivers, seats) = can_bridge::drives::drivers(&cfg);
    let accept_teleop = cfg.accept_teleop;
    let dead_man_s = cfg.operator_heartbeat_ns.map(|t| t as f64 / 1e9);
    let mut bridge = Bridge::with_drivers(cfg, drivers, seats, id).with_interfaces(sockets.len());

    let session = rig_node::open_robot_session(&args.zenoh, rig_node::Insecure::Refuse, &keys).await?;
    let _watch = rig_node::watch_foreign_versions(&session, &keys).await?;
    let mut inputs = Inputs {
        frames: spawn_readers(&sockets),
        commands: Sub::declare(&session, keys.wheel_cmd()).await?,
        teleop: match accept_teleop {
            true => Some(Sub::declare(&session, keys.key(proto::Topic::TeleopCmd)).await?),
            false => None,
        },
        estops: rig_node::estop::EStops::declare(&session, &keys).await?,
        operator: match dead_man_s {
            Some(_) => Some(Sub::declare(&session, keys.operator_heartbeat()).await?),
            None => None,
        },
        dead_man_s,
    };
    let io = Io {
        states: Pub::declare(&session, keys.state()).await?,
        status: Pub::declare(&session, keys.drive_status()).await?,
        loop_delay: Pub::declare(&session, keys.loop_delay()).await?,
        bus: Pub::declare(&session, keys.bus_status()).await?,
        sockets,
        route,
        drive,
    };
    let _alive = rig_node::declare_alive(&session, &keys, "can-bridge").await?;
    if !args.wait_for.is_empty() {
        tracing::info!(nodes = ?args.wait_for, "waiting for their liveliness before the first state");
        let within = std::time::Duration::from_secs_f64(args.wait_for_s);
        rig_node::wait_for_alive(&session, &keys, &args.wait_for, within).await?;
    }

    let out = bridge.start(monotonic_ns());
    io.emit(&mut bridge, out).await?;
    let (config, state) = (args.config.display(), keys.state());
    tracing::info!(%config, %state, ?drive, "can-bridge started; waiting for both axes in closed loop");
    let ran = run(&mut bridge, &io, &mut inputs, args.exit_on_start_failure).await;
    // Leave the wheels stopped and idle.
    let out = bridge.stop_now();
    io.emit(&mut bridge, out).await?;
    log_counters(&mut bridge, inputs.commands.malformed());
    rig_node::close_session(session).await?;
    if let Err(e) = ran {
        // The drives' error is the last line of the log, as `rig hil` shows its tail
        // (no backtrace after it: it is the drives' fault, not the bridge's).
        eprintln!("Error: {e:#}");
        std::process::exit(1);
    }
    Ok(())
}

/// What the bridge loop waits on.
struct Inputs {
    /// Each with the index of its interface.
    frames: tokio::sync::mpsc::Receiver<(usize, Result<CanFrame, String>)>,
    commands: Sub<WheelCommand>,
    /// The teleop key, with `accept_teleop` in the bridge config.
    teleop: Option<Sub<WheelCommand>>,
    estops: rig_node::estop::EStops,
    /// The operator's heartbeat, with `operator_heartbeat_s` in the bridge config.
    operator: Option<Sub<EStop>>,
    dead_man_s: Option<f64>,
}

/// The next operator heartbeat, or never without the dead-man.
async fn next_heartbeat(operator: &mut Option<Sub<EStop>>) -> Option<EStop> {
    match operator {
        Some(s) => s.recv().await,
        None => std::future::pending().await,
    }
}

/// The next teleop command, or never without the teleop subscription.
async fn next_teleop(teleop: &mut Option<Sub<WheelCommand>>) -> Option<WheelCommand> {
    match teleop {
        Some(s) => s.recv().await,
        None => std::future::pending().await,
    }
}

/// One socket per interface the wheels are on, and the socket index of each node id.
fn open_sockets(cfg: &BridgeConfig) -> anyhow::Result<(Sockets, [usize; 128])> {
    let mut sockets: Sockets = Vec::new();
    let mut route = [0usize; 128];
    for w in [&cfg.right, &cfg.left] {
        let idx = match sockets.iter().position(|(n, _)| *n == w.interface) {
            Some(i) => i,
            None => {
                let s = CanSocket::open(&w.interface).with_context(|| {
                    format!("opening CAN interface {} ({})", w.interface, rig_node::can::bring_up_hint(&w.interface))
                })?;
                s.set_error_filter_accept_all().context("enabling CAN error frames")?;
                sockets.push((w.interface.clone(), Arc::new(s)));
                sockets.len() - 1
            }
        };
        route[w.node_id as usize] = idx;
    }
    Ok((sockets, route))
}

/// One reader task per interface feeds a channel, so the loop sees frames from all.
fn spawn_readers(
    sockets: &[(String, Arc<CanSocket>)],
) -> tokio::sync::mpsc::Receiver<(usize, Result<CanFrame, String>)> {
    let (tx, rx) = tokio::sync::mpsc::channel(FRAME_QUEUE);
    for (i, (iface, sock)) in sockets.iter().enumerate() {
        let (tx, sock, iface) = (tx.clone(), sock.clone(), iface.clone());
        tokio::spawn(async move {
            loop {
                let r = sock.read_frame().await.map_err(|e| format!("{iface}: {e}"));
                if tx.send((i, r)).await.is_err() {
                    break;
                }
            }
        });
    }
    rx
}

/// The bridge loop, until shutdown: inputs to the core as they come, and a poll after
/// each and whenever the core's next deadline is reached.
async fn run(bridge: &mut Bridge, io: &Io, inputs: &mut Inputs, exit_on_start_failure: bool) -> anyhow::Result<()> {
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    let mut last_mode = bridge.mode();
    loop {
        // Sleep until the core has something to do, or an input comes.
        let due = bridge.poll_timeout(monotonic_ns());
        let wait = Duration::from_nanos(due.saturating_sub(monotonic_ns()));
        let out = tokio::select! {
            _ = &mut shutdown => return Ok(()),
            f = inputs.frames.recv() => match f {
                Some((i, f)) => on_frame(bridge, &io.sockets[i].0, i, f).await,
                None => return Ok(()),
            },
            c = inputs.commands.recv() => match c {
                Some(c) => bridge.handle_command(&c, monotonic_ns()),
                None => return Ok(()),
            },
            Some(c) = next_teleop(&mut inputs.teleop) => bridge.handle_command(&c, monotonic_ns()),
            e = inputs.estops.recv() => match e {
                Some(e) => {
                    tracing::warn!(engaged = e.engaged, "e-stop");
                    bridge.handle_estop(e.engaged, monotonic_ns())
                }
                None => return Ok(()),
            },
            Some(h) = next_heartbeat(&mut inputs.operator) => {
                if h.engaged {
                    tracing::warn!("e-stop engaged by the operator's heartbeat");
                }
                bridge.handle_operator_heartbeat(h.engaged, monotonic_ns())
            }
            _ = tokio::time::sleep(wait) => Outputs::default(),
        };
        if let Some(age) = out.command_age_ns {
            tracing::debug!(age_us = age / 1000, "command applied");
        }
        io.emit(bridge, out).await?;
        let lapses = bridge.counters().operator_lapses;
        let out = bridge.poll(monotonic_ns());
        io.emit(bridge, out).await?;
        if bridge.counters().operator_lapses != lapses {
            tracing::error!(
                operator_heartbeat_s = inputs.dead_man_s.unwrap_or_default(),
                "the operator's heartbeat lapsed while driving: e-stop engaged (the operator releases it: rig estop --release)"
            );
        }
        if bridge.mode() != last_mode {
            let [right, left] = bridge.axis_faults(monotonic_ns());
            let (from, to, state) = (last_mode, bridge.mode(), bridge.state());
            tracing::info!(?from, ?to, ?state, ?right, ?left, "bridge mode");
            for detail in bridge.fault_details() {
                tracing::error!(%detail, "drive fault");
            }
            last_mode = to;
        }
        if exit_on_start_failure && bridge.start_failed(monotonic_ns()) {
            let [right, left] = bridge.axis_faults(monotonic_ns());
            let details = bridge.fault_details().join("; ");
            anyhow::bail!("the drives did not come up (right: {right:?}, left: {left:?}): {details}");
        }
    }
}

fn log_counters(bridge: &mut Bridge, malformed_messages: u64) {
    let c = bridge.counters();
    let b = bridge.bus_status(monotonic_ns());
    tracing::info!(
        applied = c.applied,
        stale = c.stale,
        non_finite = c.non_finite,
        foreign = c.foreign,
        timeouts = c.timeouts,
        no_operator = c.no_operator,
        operator_lapses = c.operator_lapses,
        bus_errors = c.bus_errors,
        malformed_frames = c.malformed,
        malformed_messages,
        bus_state = ?b.state,
        error_passive = b.error_passive,
        bus_off = b.bus_off,
        restarts = b.restarts,
        tx_failures = b.tx_failures,
        "can-bridge stopped"
    );
}

/// A frame (or a read error) from one of the interfaces.
async fn on_frame(bridge: &mut Bridge, iface: &str, i: usize, f: Result<CanFrame, String>) -> Outputs {
    match f {
        Ok(CanFrame::Error(e)) => {
            let (class, data) = (e.error_bits(), e.data());
            tracing::debug!(interface = %iface, class = format!("0x{class:03X}"), ?data, "CAN error frame");
            let (out, events) = bridge.handle_bus_error(i, class, data, monotonic_ns());
            for ev in events {
                match ev {
                    BusEvent::State { from, to: BusState::BusOff } => {
                        tracing::error!(interface = %iface, ?from, "CAN bus-off: every wheel stopped until the controller restarts")
                    }
                    BusEvent::State { from, to: to @ (BusState::ErrorWarning | BusState::ErrorPassive) } => {
                        tracing::warn!(interface = %iface, ?from, ?to, "CAN controller error state (check the wiring and the terminators)")
                    }
                    BusEvent::State { from, to } => {
                        tracing::info!(interface = %iface, ?from, ?to, "CAN controller error state")
                    }
                    BusEvent::Restarted => tracing::warn!(
                        interface = %iface,
                        "CAN controller restarted: driving resumes on fresh commands once every drive is heard"
                    ),
                }
            }
            out
        }
        Ok(f) => match from_socketcan(&f) {
            Some(f) => {
                tracing::trace!(id = f.id, data = ?f.payload(), "rx");
                bridge.handle_frame(&f, monotonic_ns())
            }
            None => Outputs::default(),
        },
        Err(e) => {
            bridge.count_bus_error();
            tracing::warn!(error = %e, "CAN read failed");
            tokio::time::sleep(READ_ERROR_BACKOFF).await;
            Outputs::default()
        }
    }
}
