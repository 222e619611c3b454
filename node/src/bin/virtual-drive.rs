//! `virtual-drive --can IFACE`: emulated ODrive axes on a CAN interface, for the bench
//! and for CI. Same CANSimple protocol as real drives; faults can be scheduled. With
//! `--lockstep-period-s` the axes step in virtual time, one period per set of
//! set-points (`can_bridge::lockstep_drive`), for deterministic runs.

use anyhow::{bail, Context};
use can_bridge::lockstep_drive::{LockstepDrives, LockstepParams};
use can_bridge::virtual_drive::{Fault, VirtualAxis, VirtualAxisParams};
use clap::Parser;
use rig_node::can::{from_socketcan, to_socketcan};
use rig_node::{monotonic_ns, shutdown_signal};
use socketcan::tokio::CanSocket;
use std::time::Duration;

/// Emulated ODrive axes (CANSimple) on a CAN interface.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// CAN interface, e.g. vcan0.
    #[arg(long)]
    can: String,
    /// Node ids of the emulated axes.
    #[arg(long, value_delimiter = ',', default_value = "0,1")]
    nodes: Vec<u8>,
    #[arg(long, default_value_t = 0.1)]
    heartbeat_period_s: f64,
    #[arg(long, default_value_t = 0.01)]
    encoder_period_s: f64,
    /// Time constant of the velocity loop.
    #[arg(long, default_value_t = 0.0)]
    velocity_time_constant_s: f64,
    /// Acceleration limit of the velocity loop, motor turns/s².
    #[arg(long, default_value_t = 1.0e6)]
    accel_limit_turns_s2: f64,
    /// The drives' own watchdog (0 disables it).
    #[arg(long, default_value_t = 0.5)]
    watchdog_s: f64,
    /// A fault to inject, `KIND:NODE@T[+D]`: KIND is axis-error (raises 0x40),
    /// heartbeat-stop or drop-frames; T seconds after the axis first entered closed
    /// loop; for D seconds (heartbeat-stop, drop-frames), or for good.
    #[arg(long, value_name = "KIND:NODE@T[+D]")]
    fault: Vec<String>,
    /// Step in lockstep: advance the axes by this period (virtual time) each time
    /// every axis has its set-point, then send the new encoder estimates.
    #[arg(long, conflicts_with = "fault")]
    lockstep_period_s: Option<f64>,
    /// Lockstep: send unanswered encoder estimates again after this long (wall time).
    #[arg(long, default_value_t = 2000, requires = "lockstep_period_s")]
    retransmit_ms: u64,
}

#[derive(Debug, Clone, Copy)]
struct Scheduled {
    node: u8,
    fault: Fault,
    at_s: f64,
    for_s: Option<f64>,
    done: bool,
    cleared: bool,
}

fn parse_fault(s: &str) -> anyhow::Result<Scheduled> {
    let err = || format!("--fault {s:?}: expected KIND:NODE@T[+D], e.g. heartbeat-stop:1@1.5+0.5");
    let (kind, rest) = s.split_once(':').with_context(err)?;
    let (node, when) = rest.split_once('@').with_context(err)?;
    let (at, dur) = match when.split_once('+') {
        Some((a, d)) => (a, Some(d.parse::<f64>().with_context(err)?)),
        None => (when, None),
    };
    let fault = match kind {
        "axis-error" => Fault::AxisError(0x40),
        "heartbeat-stop" => Fault::HeartbeatStop,
        "drop-frames" => Fault::DropFrames,
        _ => bail!("{}: unknown kind {kind:?} (axis-error, heartbeat-stop, drop-frames)", err()),
    };
    Ok(Scheduled {
        node: node.parse().with_context(err)?,
        fault,
        at_s: at.parse().with_context(err)?,
        for_s: dur,
        done: false,
        cleared: false,
    })
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    rig_node::init_tracing();
    let args = Args::parse();
    let mut faults = args.fault.iter().map(|f| parse_fault(f)).collect::<anyhow::Result<Vec<_>>>()?;
    let ns = |s: f64| (s * 1e9) as u64;
    let p = VirtualAxisParams {
        heartbeat_period_ns: ns(args.heartbeat_period_s),
        encoder_period_ns: ns(args.encoder_period_s),
        velocity_time_constant_s: args.velocity_time_constant_s,
        accel_limit_turns_s2: args.accel_limit_turns_s2,
        watchdog_ns: ns(args.watchdog_s),
    };
    let socket = CanSocket::open(&args.can).with_context(|| format!("opening CAN interface {}", args.can))?;
    if let Some(period_s) = args.lockstep_period_s {
        if !(1e-5..=1.0).contains(&period_s) {
            bail!("--lockstep-period-s {period_s}: must be in [0.00001, 1]");
        }
        let lp = LockstepParams { period_ns: ns(period_s), retransmit_ns: args.retransmit_ms * 1_000_000 };
        return lockstep(socket, LockstepDrives::new(&args.nodes, p, lp), &args).await;
    }
    let mut axes: Vec<VirtualAxis> = args.nodes.iter().map(|&n| VirtualAxis::new(n, p)).collect();
    let mut closed_since: Vec<Option<u64>> = vec![None; axes.len()];
    tracing::info!(can = %args.can, nodes = ?args.nodes, faults = faults.len(), "virtual drives up");
    let mut ticker = tokio::time::interval(Duration::from_millis(1));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    loop {
        let mut out = Vec::new();
        tokio::select! {
            _ = &mut shutdown => break,
            f = socket.read_frame() => {
                let f = f.context("reading CAN")?;
                if let Some(f) = from_socketcan(&f) {
                    let now = monotonic_ns();
                    for a in &mut axes {
                        out.extend(a.handle_frame(&f, now));
                    }
                }
            }
            _ = ticker.tick() => {
                let now = monotonic_ns();
                for (i, a) in axes.iter_mut().enumerate() {
                    if a.is_closed_loop() && closed_since[i].is_none() {
                        closed_since[i] = Some(now);
                    }
                    for s in faults.iter_mut().filter(|s| s.node == args.nodes[i]) {
                        let Some(t0) = closed_since[i] else { continue };
                        let t = now.saturating_sub(t0) as f64 / 1e9;
                        if !s.done && t >= s.at_s {
                            tracing::warn!(node = s.node, fault = ?s.fault, "injecting fault");
                            a.inject(s.fault);
                            s.done = true;
                        }
                        if let (false, Some(d)) = (s.cleared, s.for_s) {
                            if s.done && t >= s.at_s + d {
                                tracing::warn!(node = s.node, "fault over");
                                a.clear_fault();
                                s.cleared = true;
                            }
                        }
                    }
                    out.extend(a.poll(now));
                }
            }
        }
        for f in &out {
            if let Err(e) = socket.write_frame(to_socketcan(f)).await {
                tracing::warn!(error = %e, "CAN write failed");
            }
        }
    }
    Ok(())
}

/// The lockstep loop: frames in, frames out, and a sleep until the next heartbeat or
/// retransmission.
async fn lockstep(socket: CanSocket, mut drives: LockstepDrives, args: &Args) -> anyhow::Result<()> {
    tracing::info!(
        can = %args.can,
        nodes = ?args.nodes,
        period_s = args.lockstep_period_s,
        retransmit_ms = args.retransmit_ms,
        "virtual drives up, in lockstep"
    );
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    let mut retransmits = 0;
    loop {
        let wait = Duration::from_nanos(drives.next_due_ns().saturating_sub(monotonic_ns()));
        let out = tokio::select! {
            _ = &mut shutdown => break,
            f = socket.read_frame() => {
                let f = f.context("reading CAN")?;
                match from_socketcan(&f) {
                    Some(f) => drives.handle_frame(&f, monotonic_ns()),
                    None => Vec::new(),
                }
            }
            _ = tokio::time::sleep(wait) => drives.poll(monotonic_ns()),
        };
        if drives.stats().retransmits != retransmits {
            retransmits = drives.stats().retransmits;
            tracing::info!(step = drives.stats().steps, retransmits, "estimates sent again: no answer in time");
        }
        for f in &out {
            if let Err(e) = socket.write_frame(to_socketcan(f)).await {
                tracing::warn!(error = %e, "CAN write failed");
            }
        }
    }
    let s = drives.stats();
    tracing::info!(steps = s.steps, idle_sets = s.idle_sets, retransmits = s.retransmits, "virtual drives stopped");
    Ok(())
}
