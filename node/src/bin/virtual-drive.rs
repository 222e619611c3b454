//! `virtual-drive --can IFACE`: emulated ODrive axes on a CAN interface, for the bench
//! and for CI. Same CANSimple protocol as real drives; faults can be scheduled. With
//! `--lockstep-period-s` the axes step in virtual time, one period per set of
//! set-points (`can_bridge::lockstep_drive`), for deterministic runs.

use anyhow::{bail, Context};
use can_bridge::fault_schedule::{FaultEvent, FaultSchedule, ScheduledFault};
use can_bridge::lockstep_drive::{LatencyParams, LockstepDrives, LockstepParams, Stepped, SteppedCia402};
use can_bridge::virtual_drive::{VirtualAxis, VirtualAxisParams};
use can_bridge::Frame;
use clap::Parser;
use rig_node::can::{from_socketcan, to_socketcan};
use rig_node::{monotonic_ns, shutdown_signal};
use socketcan::tokio::CanSocket;
use std::time::Duration;

/// The free-running axes' time step.
const TICK: Duration = Duration::from_millis(1);

/// Emulated wheel drives on a CAN interface: ODrive axes (CANSimple), or CANopen
/// CiA 402 drives (one node per wheel, or the ZLAC8015D's two motors on one node).
#[derive(Debug, Parser)]
#[command(name = "virtual-drive", version)]
struct Args {
    /// CAN interface, e.g. vcan0.
    #[arg(long)]
    can: String,
    /// Which drive to emulate.
    #[arg(long, value_enum, default_value = "odrive")]
    drive: DriveKind,
    /// Node ids: one per ODrive axis or `cia402` drive, one for `zlac8015d` (default
    /// 0,1 for ODrive, 1,2 for cia402, 1 for zlac8015d).
    /// A later `--nodes` replaces an earlier one.
    #[arg(long, value_delimiter = ',', action = clap::ArgAction::Set, overrides_with = "nodes")]
    nodes: Vec<u8>,
    /// CiA 402 drives: encoder counts per motor turn (0x6064 is in counts).
    #[arg(long, default_value_t = 4096.0, value_parser = rig_node::number_in(1.0, 1e9))]
    counts_per_turn: f64,
    /// CiA 402 drives: the unit of the target velocity 0x60FF (and of 0x606C unless
    /// --actual-velocity-unit says otherwise).
    #[arg(long, value_enum, default_value = "counts-s")]
    velocity_unit: Unit,
    /// CiA 402 drives: the unit of the actual velocity 0x606C, where it differs from
    /// 0x60FF's (a ZLAC8015D reports 0.1 rpm for targets in rpm).
    #[arg(long, value_enum)]
    actual_velocity_unit: Option<Unit>,
    #[arg(long, default_value_t = 0.1, value_parser = rig_node::number_in(1e-4, 10.0))]
    heartbeat_period_s: f64,
    #[arg(long, default_value_t = 0.01, value_parser = rig_node::number_in(1e-4, 10.0))]
    encoder_period_s: f64,
    /// Time constant of the velocity loop.
    #[arg(long, default_value_t = 0.0, value_parser = rig_node::number_in(0.0, 100.0))]
    velocity_time_constant_s: f64,
    /// Acceleration limit of the velocity loop, motor turns/s².
    #[arg(long, default_value_t = 1.0e6, value_parser = positive_or_inf)]
    accel_limit_turns_s2: f64,
    /// The drives' own watchdog (0 disables it).
    #[arg(long, default_value_t = 0.5, value_parser = rig_node::number_in(0.0, 3600.0))]
    watchdog_s: f64,
    /// A fault to inject, `KIND:NODE@T[+D]`: KIND is axis-error (ODrive: raises 0x40;
    /// CANopen: FAULT on every axis of the node and EMCY 0xFF00), heartbeat-stop or
    /// drop-frames; T seconds after the axis was first driven (a non-zero velocity
    /// target in closed loop, OPERATION ENABLED); for D seconds (heartbeat-stop,
    /// drop-frames), or for good.
    #[arg(long, value_name = "KIND:NODE@T[+D]")]
    fault: Vec<String>,
    /// Step in lockstep: advance the axes by this period (virtual time) each time
    /// every axis has its set-point, then send the new encoder estimates.
    #[arg(long, conflicts_with = "fault", value_parser = rig_node::number_in(1e-5, 1.0))]
    lockstep_period_s: Option<f64>,
    /// Lockstep: send unanswered encoder estimates again after this long (wall time).
    /// (A later `--retransmit-ms` replaces an earlier one.)
    #[arg(long, default_value_t = 2000, requires = "lockstep_period_s", overrides_with = "retransmit_ms")]
    retransmit_ms: u64,
    /// Lockstep: a step's set-points take effect this long after its sample instant
    /// (virtual time; the model of plant-sim's `[plant.latency]`).
    #[arg(long, default_value_t = 0.0, requires = "lockstep_period_s", value_parser = rig_node::number_in(0.0, 10.0))]
    actuation_delay_s: f64,
    /// Lockstep: plus a seeded uniform part in [0, this].
    #[arg(long, default_value_t = 0.0, requires = "lockstep_period_s", value_parser = rig_node::number_in(0.0, 10.0))]
    actuation_jitter_s: f64,
    /// Lockstep: the seed of the jitter.
    #[arg(long, default_value_t = 0, requires = "lockstep_period_s")]
    latency_seed: u64,
    /// CANopen drives, a bad drive for tests: refuse every SDO write to this object
    /// with this abort code, `INDEX:SUB=CODE` (e.g. `0x6060:00=0x06090030`).
    #[arg(long, value_name = "INDEX:SUB=CODE", value_parser = refusal)]
    refuse: Vec<(u16, u8, u32)>,
    /// CANopen drives, a bad drive for tests: take the controlword and ignore it (the
    /// statusword stays in its state).
    #[arg(long)]
    ignore_controlword: bool,
}

/// `INDEX:SUB=CODE`, each a hexadecimal number (0x optional).
fn refusal(text: &str) -> Result<(u16, u8, u32), String> {
    let hex = |t: &str| u32::from_str_radix(t.trim().trim_start_matches("0x"), 16).map_err(|e| format!("{t:?}: {e}"));
    let (object, code) = text.split_once('=').ok_or("INDEX:SUB=CODE, e.g. 0x6060:00=0x06090030")?;
    let (index, sub) = object.split_once(':').ok_or("INDEX:SUB=CODE, e.g. 0x6060:00=0x06090030")?;
    let (index, sub, code) = (hex(index)?, hex(sub)?, hex(code)?);
    if index > 0xFFFF || sub > 0xFF {
        return Err(format!("{text}: an index is 16 bits, a sub-index 8"));
    }
    Ok((index as u16, sub as u8, code))
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Unit {
    Rpm,
    #[value(name = "0.1rpm")]
    DeciRpm,
    CountsS,
}

impl Unit {
    fn counts_s_per_unit(self, counts_per_turn: f64) -> f64 {
        match self {
            Unit::Rpm => counts_per_turn / 60.0,
            Unit::DeciRpm => counts_per_turn / 600.0,
            Unit::CountsS => 1.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum DriveKind {
    Odrive,
    Cia402,
    Zlac8015d,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    rig_node::init_tracing();
    let mut args: Args = rig_node::cli::parse();
    if args.nodes.is_empty() {
        args.nodes = match args.drive {
            DriveKind::Odrive => vec![0, 1],
            DriveKind::Cia402 => vec![1, 2],
            DriveKind::Zlac8015d => vec![1],
        };
    }
    let faults = args
        .fault
        .iter()
        .map(|f| f.parse::<ScheduledFault>().map_err(|e| anyhow::anyhow!("--fault {e}")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let ns = |s: f64| (s * 1e9).round() as u64;
    let p = VirtualAxisParams {
        heartbeat_period_ns: ns(args.heartbeat_period_s),
        encoder_period_ns: ns(args.encoder_period_s),
        velocity_time_constant_s: args.velocity_time_constant_s,
        accel_limit_turns_s2: args.accel_limit_turns_s2,
        watchdog_ns: ns(args.watchdog_s),
    };
    let socket = CanSocket::open(&args.can)
        .with_context(|| format!("opening CAN interface {} ({})", args.can, rig_node::can::bring_up_hint(&args.can)))?;
    let lockstep_params = lockstep_params(&args)?;
    if args.drive != DriveKind::Odrive {
        return canopen_drives(socket, &args, lockstep_params).await;
    }
    if let Some(lp) = lockstep_params {
        return lockstep(socket, LockstepDrives::new(&args.nodes, p, lp), &args).await;
    }
    let axes: Vec<VirtualAxis> = args.nodes.iter().map(|&n| VirtualAxis::new(n, p)).collect();
    let schedule = FaultSchedule::new(&faults, axes.len());
    tracing::info!(can = %args.can, nodes = ?args.nodes, faults = schedule.len(), "virtual drives up");
    free_running(socket, axes, schedule).await
}

/// The lockstep timing the flags ask for, if any.
fn lockstep_params(args: &Args) -> anyhow::Result<Option<LockstepParams>> {
    let ns = |s: f64| (s * 1e9).round() as u64;
    if let Some(period_s) = args.lockstep_period_s {
        if !(1e-5..=1.0).contains(&period_s) {
            bail!("--lockstep-period-s {period_s}: must be in [0.00001, 1]");
        }
        for (flag, v) in
            [("--actuation-delay-s", args.actuation_delay_s), ("--actuation-jitter-s", args.actuation_jitter_s)]
        {
            if !(0.0..=10.0).contains(&v) {
                bail!("{flag} {v}: must be in [0, 10]");
            }
        }
        let latency = (args.actuation_delay_s > 0.0 || args.actuation_jitter_s > 0.0).then(|| {
            LatencyParams::uniform(ns(args.actuation_delay_s), ns(args.actuation_jitter_s), args.latency_seed)
        });
        let lp = LockstepParams { period_ns: ns(period_s), retransmit_ns: args.retransmit_ms * 1_000_000, latency };
        return Ok(Some(lp));
    }
    Ok(None)
}

/// The free-running loop: frames in, and every millisecond the axes' own frames
/// (heartbeats, encoder estimates) and the scheduled faults.
async fn free_running(
    socket: CanSocket,
    mut axes: Vec<VirtualAxis>,
    mut schedule: FaultSchedule,
) -> anyhow::Result<()> {
    let mut ticker = tokio::time::interval(TICK);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    loop {
        let out = tokio::select! {
            _ = &mut shutdown => break,
            f = socket.read_frame() => match read_ok(f).await {
                Some(f) => received(&mut axes, &f),
                None => Vec::new(),
            },
            _ = ticker.tick() => tick(&mut axes, &mut schedule),
        };
        write_all(&socket, &out).await;
    }
    Ok(())
}

/// Every axis' answer to a received frame.
fn received(axes: &mut [VirtualAxis], f: &socketcan::CanFrame) -> Vec<Frame> {
    let Some(f) = from_socketcan(f) else { return Vec::new() };
    let now = monotonic_ns();
    axes.iter_mut().flat_map(|a| a.handle_frame(&f, now)).collect()
}

/// Time passing: scheduled faults, then the axes' own frames.
fn tick(axes: &mut [VirtualAxis], schedule: &mut FaultSchedule) -> Vec<Frame> {
    let now = monotonic_ns();
    for event in schedule.apply(axes, now) {
        match event {
            FaultEvent::Injected { node, fault } => tracing::warn!(node, ?fault, "injecting fault"),
            FaultEvent::Over { node } => tracing::warn!(node, "fault over"),
        }
    }
    axes.iter_mut().flat_map(|a| a.poll(now)).collect()
}

/// A read frame, or `None` after a failed read (an interface taken down or gone, a
/// socket error). A drive on a bus sees only silence then, and so does its emulation:
/// it logs, waits a moment and reads on (its watch of the master acts on the silence).
async fn read_ok(f: std::io::Result<socketcan::CanFrame>) -> Option<socketcan::CanFrame> {
    match f {
        Ok(f) => Some(f),
        Err(e) => {
            tracing::warn!(error = %e, "reading CAN failed; reading on");
            tokio::time::sleep(Duration::from_millis(10)).await;
            None
        }
    }
}

async fn write_all(socket: &CanSocket, frames: &[Frame]) {
    for f in frames {
        if let Err(e) = socket.write_frame(to_socketcan(f)).await {
            tracing::warn!(error = %e, "CAN write failed");
        }
    }
}

/// The lockstep loop: frames in, frames out, and a sleep until the next heartbeat or
/// retransmission.
async fn lockstep<A: Stepped>(socket: CanSocket, mut drives: LockstepDrives<A>, args: &Args) -> anyhow::Result<()> {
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
            f = socket.read_frame() => match read_ok(f).await.as_ref().and_then(from_socketcan) {
                Some(f) => drives.handle_frame(&f, monotonic_ns()),
                None => Vec::new(),
            },
            _ = tokio::time::sleep(wait) => drives.poll(monotonic_ns()),
        };
        if drives.stats().retransmits != retransmits {
            retransmits = drives.stats().retransmits;
            tracing::info!(step = drives.stats().steps, retransmits, "estimates sent again: no answer in time");
        }
        write_all(&socket, &out).await;
    }
    let s = drives.stats();
    tracing::info!(steps = s.steps, idle_sets = s.idle_sets, retransmits = s.retransmits, "virtual drives stopped");
    Ok(())
}

/// Emulated CiA 402 nodes, free-running: boot-up, heartbeats at 0x1017, SDO, NMT,
/// PDOs as the master maps them, the state machine.
async fn canopen_drives(socket: CanSocket, args: &Args, lockstep_params: Option<LockstepParams>) -> anyhow::Result<()> {
    use can_bridge::canopen::device::{DeviceParams, VirtualCia402};
    use can_bridge::canopen::NodeId;
    let faults = args
        .fault
        .iter()
        .map(|f| f.parse::<ScheduledFault>().map_err(|e| anyhow::anyhow!("--fault {e}")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    if lockstep_params.is_some() && !faults.is_empty() {
        bail!("--fault: the lockstep drives take no faults");
    }
    let channels = match args.drive {
        DriveKind::Zlac8015d if args.nodes.len() != 1 => {
            bail!("--drive zlac8015d takes one node id (both motors on it)")
        }
        DriveKind::Zlac8015d => 2,
        _ => 1,
    };
    let p = DeviceParams {
        channels,
        heartbeat_ms: (args.heartbeat_period_s * 1e3).round().clamp(0.0, 65535.0) as u16,
        velocity_time_constant_s: args.velocity_time_constant_s,
        accel_limit_counts_s2: args.accel_limit_turns_s2 * args.counts_per_turn,
        counts_s_per_unit: args.velocity_unit.counts_s_per_unit(args.counts_per_turn),
        actual_counts_s_per_unit: args
            .actual_velocity_unit
            .unwrap_or(args.velocity_unit)
            .counts_s_per_unit(args.counts_per_turn),
    };
    let mut nodes = Vec::new();
    for &n in &args.nodes {
        let id = NodeId::new(n).ok_or_else(|| anyhow::anyhow!("--nodes {n}: a CANopen node id is 1 to 127"))?;
        let mut node = VirtualCia402::new(id, p);
        for &(index, sub, code) in &args.refuse {
            node.refuse_writes(can_bridge::canopen::Object::new(index, sub), code);
        }
        if args.ignore_controlword {
            node.ignore_controlword();
        }
        nodes.push(node);
    }
    if let Some(lp) = lockstep_params {
        let drives = LockstepDrives::of(nodes.into_iter().map(SteppedCia402::new).collect(), lp);
        return lockstep(socket, drives, args).await;
    }
    let mut schedule = FaultSchedule::new(&faults, nodes.len());
    tracing::info!(can = %args.can, drive = ?args.drive, nodes = ?args.nodes, faults = schedule.len(), "virtual CANopen drives up");
    let mut ticker = tokio::time::interval(TICK);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    loop {
        let out: Vec<Frame> = tokio::select! {
            _ = &mut shutdown => break,
            f = socket.read_frame() => {
                let now = monotonic_ns();
                match read_ok(f).await.as_ref().and_then(from_socketcan) {
                    Some(f) => nodes.iter_mut().flat_map(|d| d.handle_frame(&f, now)).collect(),
                    None => Vec::new(),
                }
            }
            _ = ticker.tick() => {
                let now = monotonic_ns();
                let (events, mut frames) = schedule.apply_to(&mut nodes, now);
                for event in events {
                    match event {
                        FaultEvent::Injected { node, fault } => tracing::warn!(node, ?fault, "injecting fault"),
                        FaultEvent::Over { node } => tracing::warn!(node, "fault over"),
                    }
                }
                for d in &mut nodes {
                    let polled = d.poll(now);
                    log_communication_errors(d.node().get(), &polled);
                    frames.extend(polled);
                }
                frames
            }
        };
        write_all(&socket, &out).await;
    }
    let aborts: u64 = nodes.iter().map(|d| d.count("sdo_aborts")).sum();
    tracing::info!(sdo_aborts = aborts, "virtual CANopen drives stopped");
    Ok(())
}

/// A drive's watch of its master raised a communication error (its EMCY is among
/// `frames`): named in the log with what 0x6007 made of it.
fn log_communication_errors(node: u8, frames: &[Frame]) {
    use can_bridge::canopen::device::{EMCY_HEARTBEAT_ERROR, EMCY_RPDO_TIMEOUT};
    for f in frames.iter().filter(|f| f.id == 0x80 + u16::from(node) && f.len == 8) {
        let code = u16::from_le_bytes([f.data[0], f.data[1]]);
        let what = match code {
            EMCY_HEARTBEAT_ERROR => "the master's heartbeat was lost (0x1016)",
            EMCY_RPDO_TIMEOUT => "an RPDO is past its deadline (0x1400+n:05)",
            _ => continue,
        };
        tracing::warn!(
            node,
            code = format!("0x{code:04X}"),
            "communication error: {what}; the abort connection option (0x6007) acts"
        );
    }
}

/// A positive number or `inf` (no limit).
fn positive_or_inf(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v > 0.0 => Ok(v),
        Ok(v) => Err(format!("{v} is not positive")),
        Err(e) => Err(format!("{text:?} is not a number: {e}")),
    }
}
