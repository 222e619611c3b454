//! `controller`: the tracking controller as a Zenoh node.
//!
//! Subscribes to the robot state, publishes wheel commands, telemetry and the
//! reference. It does not know, and has no way to ask, whether plant-sim or the CAN
//! bridge publishes the state.

use anyhow::Context;
use clap::Parser;
use controller::{ControlLoop, Handled, TimeBase};
use proto::{
    keys::Keys, ControllerKind, ControllerTelemetry, LoopDelay, Reference, RobotState, Role, SenderId, SimPhase,
    SimStatus, WheelCommand,
};
use rig_node::tap::Tap;
use rig_node::{monotonic_ns, shutdown_signal, CallbackSub, Pub, Sub, ZenohArgs};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// Trajectory-tracking controller node (adaptive fuzzy sliding mode, Ma et al. 2017).
#[derive(Debug, Parser)]
#[command(name = "controller", version)]
struct Args {
    /// Scenario file; the controller reads its [timing], [reference] and [controller].
    #[arg(long, default_value_os_t = rig_node::config::default_path("scenarios/paper.toml"))]
    scenario: PathBuf,
    /// Which control law to run (`--kind` is the old spelling).
    #[arg(long = "controller", alias = "kind", value_parser = rig_node::controller_kind_parser())]
    kind: ControllerKind,
    /// Robot name in the key expressions (rig/v3/<robot>/...).
    #[arg(long, default_value = proto::keys::DEFAULT_ROBOT)]
    robot: String,
    /// Instance number in message headers (default: the process id).
    #[arg(long)]
    instance: Option<u32>,
    /// Take a state's time from its sequence number (one control period per state
    /// after the first) instead of its stamp: for a plant that advances one period per
    /// command and stamps states with a wall clock (`rig hil --lockstep`). Never for
    /// a real-time plant.
    #[arg(long)]
    time_from_seq: bool,
    /// Keep running when the plant reports its run finished (or failed), for the next
    /// run; without it the controller exits then. A CAN bridge never finishes.
    #[arg(long)]
    keep_running: bool,
    /// Hand the launcher a copy of every reference and telemetry message put, over
    /// the Unix socket at this path, so it need not take them by Zenoh beside the
    /// control path (`rig sim` passes it; ARCHITECTURE.md, "Recording"). They are put
    /// on Zenoh as well, for any other subscriber.
    #[arg(long, value_name = "SOCKET")]
    tap: Option<PathBuf>,
    #[command(flatten)]
    zenoh: ZenohArgs,
    #[command(flatten)]
    rt: rig_node::rt::RtArgs,
    #[command(flatten)]
    mem: rig_node::rt::MemArgs,
}

/// Runs a throw-away copy of the loop for a few hundred steps, so the first real
/// steps do not pay for cold code and caches (large under emulation). The copy is
/// dropped: the real loop starts from its initial state.
fn warm_up(control: &ControlLoop) {
    let mut copy = control.clone();
    for seq in 0..300u64 {
        let state = RobotState {
            header: proto::Header {
                seq,
                stamp_ns: seq * 1_000_000,
                clock: proto::ClockKind::Sim,
                sender: SenderId { role: Role::Tool, instance: u32::MAX },
            },
            pose: proto::Pose { x_m: 0.1 * (seq as f64).sin(), y_m: 0.0, theta_rad: 0.0 },
            wheels: proto::WheelSpeeds::default(),
        };
        let _ = proto::encode(&state);
        if let Handled::Fresh(out) = copy.handle_state(&state, 0) {
            let _ = (proto::encode(&out.command), proto::encode(&out.telemetry), proto::encode(&out.reference));
        }
    }
}

/// The loop's lock. A panic while it was held leaves the loop as it was; its state is
/// still the last consistent one (a step either finished or did not start).
fn lock(control: &Mutex<ControlLoop>) -> std::sync::MutexGuard<'_, ControlLoop> {
    control.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    rig_node::init_tracing();
    let args: Args = rig_node::cli::parse();
    // Before the session: the threads Zenoh starts inherit the scheduling.
    rig_node::rt::apply_to_process(&args.rt, &args.mem);
    let config = rig_node::config::controller(&args.scenario, args.kind)?;
    let keys = Keys::new(&args.robot).context("--robot")?;
    let id = SenderId { role: Role::Controller, instance: args.instance.unwrap_or_else(std::process::id) };
    let mut control = ControlLoop::new(&config, id);
    if args.time_from_seq {
        control = control.with_time_base(TimeBase::Seq { period_ns: config.timing.control_period_ns });
    }
    warm_up(&control);

    let session = rig_node::open_robot_session(&args.zenoh, rig_node::Insecure::Warn, &keys).await?;
    let _watch = rig_node::watch_foreign_versions(&session, &keys).await?;
    let delays: Sub<LoopDelay> = Sub::declare(&session, keys.loop_delay()).await?;
    let plant_status: Sub<SimStatus> = Sub::declare(&session, keys.sim_status()).await?;
    let commands: Pub<WheelCommand> = Pub::declare(&session, keys.wheel_cmd()).await?;
    let tap = args.tap.as_deref().map(Tap::connect).transpose()?;
    let telemetry: Pub<ControllerTelemetry> =
        Pub::declare(&session, keys.controller_telemetry()).await?.tapped(tap.clone());
    let reference: Pub<Reference> = Pub::declare(&session, keys.reference()).await?.tapped(tap.clone());
    // The launcher does not see these keys itself: another process's references and
    // telemetry reach its recording through this one's tap.
    let mut _others = Vec::new();
    if let Some(tap) = &tap {
        for key in [keys.reference(), keys.controller_telemetry()] {
            _others.push(rig_node::tap_others(&session, key, tap).await?);
        }
    }
    let cmd_key = commands.key().to_owned();
    let control = Arc::new(Mutex::new(control));
    // Each state is answered where Zenoh receives it: no channel, no task switch
    // between the state and its command (docs/src/timing.md, "Real time").
    let answer = control.clone();
    let plant_changes = std::sync::atomic::AtomicU64::new(0);
    let states = CallbackSub::declare(&session, keys.state(), move |state: RobotState| {
        let mut control = lock(&answer);
        let handled = control.handle_state(&state, monotonic_ns());
        let changes = control.stats().sender_changes;
        drop(control);
        if plant_changes.swap(changes, std::sync::atomic::Ordering::Relaxed) != changes {
            if let Handled::Fresh(out) = &handled {
                let sender = state.header.sender;
                tracing::warn!(
                    plant = ?sender.role,
                    instance = sender.instance,
                    t_s = out.telemetry.t_s,
                    "a new plant took over; the reference is at t = {:.3} s",
                    out.telemetry.t_s
                );
            }
        }
        if let Handled::Fresh(out) | Handled::Repeat(out) = handled {
            // The command first: it is what the plant waits for.
            for result in
                [commands.put_now(&out.command), telemetry.put_now(&out.telemetry), reference.put_now(&out.reference)]
            {
                if let Err(e) = result {
                    tracing::debug!("{e:#}"); // the session is closing
                }
            }
        }
    })
    .await?;
    let _alive = rig_node::declare_alive(&session, &keys, "controller").await?;
    tracing::info!(kind = ?args.kind, state = %keys.state(), cmd = %cmd_key, "controller ready");

    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            d = delays.recv() => {
                let Some(d) = d else { break };
                if let Some(h) = lock(&control).handle_loop_delay(&d) {
                    tracing::debug!(horizon_us = h / 1000, "prediction horizon from the measured loop delay");
                }
            }
            s = plant_status.recv() => {
                let Some(s) = s else { break };
                if s.header.sender.role == Role::PlantSim && s.phase != SimPhase::Running {
                    tracing::info!(phase = ?s.phase, steps = s.steps_done, "the plant's run ended");
                    if !args.keep_running {
                        break;
                    }
                }
            }
        }
    }
    let s = lock(&control).stats();
    tracing::info!(
        fresh = s.fresh,
        repeats = s.repeats,
        stale = s.stale,
        seq_jumps = s.seq_jumps,
        sender_changes = s.sender_changes,
        non_finite_states = s.non_finite_states,
        horizon_updates = s.horizon_updates,
        malformed = states.malformed(),
        "controller stopped"
    );
    drop(states);
    if let Some(tap) = &tap {
        // Everything copied written out before this process goes: the launcher reads
        // the tap to its end once the controller has exited.
        tap.final_flush();
    }
    rig_node::close_session(session).await?;
    Ok(())
}
