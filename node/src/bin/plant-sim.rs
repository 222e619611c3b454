//! `plant-sim`: the plant simulator as a Zenoh node, in lockstep (default) or real time.

use anyhow::{bail, Context};
use clap::Parser;
use plant_sim::{CommandOutcome, Lockstep, PlantConfig, RealTime};
use proto::{
    keys::Keys, AxisFault, AxisPhase, AxisStatus, DriveStatus, EStop, LoopDelay, RobotState, Role, RunCommand,
    SenderId, SimControl, SimStatus, WheelCommand,
};
use rig_node::{monotonic_ns, open_session, shutdown_signal, Pub, Sub, ZenohArgs};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// plant-sim publishes its status this often while a run goes on.
const STATUS_PERIOD: Duration = Duration::from_millis(500);
/// After a real-time run, the answer to the last state is awaited this long.
const LAST_ANSWER_WAIT: Duration = Duration::from_millis(50);

/// Differential-drive plant simulator node.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// Scenario file; plant-sim reads its [timing] and [plant].
    #[arg(long, default_value = "deploy/scenarios/paper.toml")]
    scenario: PathBuf,
    /// Run against the wall clock, holding the latest command, instead of lockstep.
    #[arg(long)]
    realtime: bool,
    /// Robot name in the key expressions (rig/v2/<robot>/...).
    #[arg(long, default_value = "wheelbot")]
    robot: String,
    /// Wait for a Start on the sim/control key before the first step.
    #[arg(long)]
    wait_for_start: bool,
    /// Lockstep: re-publish the current state after this long without its command.
    #[arg(long, default_value_t = 20)]
    retransmit_ms: u64,
    /// Lockstep: give up when no command for the current state came for this long.
    #[arg(long, default_value_t = 10.0, value_parser = rig_node::number_in(0.01, 3600.0))]
    command_timeout_s: f64,
    /// Instance number in message headers (default: the process id).
    #[arg(long)]
    instance: Option<u32>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

struct Io {
    states: Pub<RobotState>,
    status: Pub<SimStatus>,
    loop_delay: Pub<LoopDelay>,
    commands: Sub<WheelCommand>,
    control: Sub<SimControl>,
    estops: Sub<EStop>,
    /// plant-sim's answer to an e-stop, as a bridge's: a drive status saying whether
    /// it is engaged (so `rig estop` is confirmed in simulation too).
    drive: Pub<DriveStatus>,
    drive_seq: std::cell::Cell<u64>,
}

impl Io {
    async fn confirm_estop(&self, id: SenderId, engaged: bool) -> anyhow::Result<()> {
        let seq = self.drive_seq.replace(self.drive_seq.get() + 1);
        let header = rig_node::monotonic_header(seq, id);
        let phase = if engaged { AxisPhase::Idle } else { AxisPhase::Ready };
        let axis = |node_id| AxisStatus {
            node_id,
            phase,
            fault: AxisFault::None,
            axis_error: 0,
            drive_state: if engaged { 1 } else { 8 },
            heartbeat_age_ns: 0,
            wheel_speed_rad_s: 0.0,
        };
        let status = DriveStatus {
            header,
            right: axis(0),
            left: axis(1),
            driving: !engaged,
            estop_engaged: engaged,
            commands_applied: 0,
            commands_stale: 0,
            commands_non_finite: 0,
            commands_foreign: 0,
            command_timeouts: 0,
            bus_errors: 0,
            malformed_frames: 0,
        };
        tracing::warn!(engaged, "e-stop");
        self.drive.put(&status).await
    }
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    rig_node::init_tracing();
    let args = Args::parse();
    let config = rig_node::config::plant(&args.scenario)?;
    let keys = Keys::new(&args.robot).context("--robot")?;
    let id = SenderId { role: Role::PlantSim, instance: args.instance.unwrap_or_else(std::process::id) };

    let session = open_session(&args.zenoh, rig_node::Insecure::Warn).await?;
    let _watch = rig_node::watch_foreign_versions(&session, &keys).await?;
    let io = Io {
        states: Pub::declare(&session, keys.state()).await?,
        status: Pub::declare(&session, keys.sim_status()).await?,
        loop_delay: Pub::declare(&session, keys.loop_delay()).await?,
        commands: Sub::declare(&session, keys.wheel_cmd()).await?,
        control: Sub::declare(&session, keys.sim_control()).await?,
        estops: Sub::declare(&session, keys.estop()).await?,
        drive: Pub::declare(&session, keys.drive_status()).await?,
        drive_seq: std::cell::Cell::new(0),
    };
    let _alive = session
        .liveliness()
        .declare_token(keys.alive("plant-sim"))
        .await
        .map_err(|e| anyhow::anyhow!("liveliness token: {e}"))?;
    tracing::info!(realtime = args.realtime, steps = config.timing.steps, state = %keys.state(), "plant-sim ready");

    if args.wait_for_start {
        loop {
            match io.control.recv().await {
                Some(SimControl { command: RunCommand::Start, .. }) => break,
                Some(_) => continue,
                None => bail!("session closed before the run started"),
            }
        }
    }
    let result = if args.realtime {
        run_realtime(&args, &config, id, &io).await
    } else {
        run_lockstep(&args, &config, id, &io).await
    };
    // Let the last samples leave before the session goes.
    rig_node::close_session(session).await?;
    result
}

async fn run_lockstep(args: &Args, config: &PlantConfig, id: SenderId, io: &Io) -> anyhow::Result<()> {
    let mut sim = Lockstep::new(config, id);
    let retransmit = Duration::from_millis(args.retransmit_ms.max(1));
    let give_up = Duration::from_secs_f64(args.command_timeout_s);
    let mut last_status = Instant::now();
    let mut retransmits = 0u64;
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    'run: while !sim.finished() {
        let state = sim.state();
        io.states.put(&state).await?;
        let sent = Instant::now();
        loop {
            tokio::select! {
                _ = &mut shutdown => break 'run,
                c = io.control.recv() => if stop_requested(&c) { break 'run },
                Some(e) = io.estops.recv() => {
                    sim.set_estop(e.engaged);
                    io.confirm_estop(id, e.engaged).await?;
                }
                cmd = io.commands.recv() => {
                    let Some(cmd) = cmd else { break 'run };
                    let rtt = sent.elapsed().as_nanos() as u64;
                    if ends_step(sim.handle_command(&cmd, Some(rtt)), cmd.state_seq) {
                        break;
                    }
                }
                _ = tokio::time::sleep(retransmit) => {
                    if sent.elapsed() > give_up {
                        sim.set_malformed(io.commands.malformed());
                        io.status.put(&sim.status(true)).await?;
                        bail!(
                            "no command for step {} within {:.1} s (is a controller running on this robot's keys?)",
                            sim.step_index(),
                            give_up.as_secs_f64()
                        );
                    }
                    retransmits += 1;
                    io.states.put(&state).await?;
                }
            }
        }
        if last_status.elapsed() > STATUS_PERIOD {
            sim.set_malformed(io.commands.malformed());
            io.loop_delay.put(&sim.loop_delay()).await?;
            io.status.put(&sim.status(false)).await?;
            last_status = Instant::now();
        }
    }
    sim.set_malformed(io.commands.malformed());
    // The loop delay before the final status: a supervisor ends its recording on that.
    io.loop_delay.put(&sim.loop_delay()).await?;
    let status = sim.status(false);
    io.status.put(&status).await?;
    let c = sim.counters();
    tracing::info!(
        steps = status.steps_done,
        retransmits,
        ignored = c.ignored_commands,
        rejected = c.rejected_commands,
        malformed = c.malformed_messages,
        rtt_p50_us = status.latency.p50_ns / 1000,
        rtt_p99_us = status.latency.p99_ns / 1000,
        "lockstep run ended"
    );
    Ok(())
}

async fn run_realtime(_args: &Args, config: &PlantConfig, id: SenderId, io: &Io) -> anyhow::Result<()> {
    let mut sim = RealTime::new(config, id);
    let mut ticker = tokio::time::interval(Duration::from_nanos(sim.period_ns()));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut last_status = Instant::now();
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    while !sim.finished() {
        tokio::select! {
            _ = &mut shutdown => break,
            c = io.control.recv() => if stop_requested(&c) { break },
            Some(e) = io.estops.recv() => {
                sim.set_estop(e.engaged);
                io.confirm_estop(id, e.engaged).await?;
            }
            _ = ticker.tick() => {
                let state = sim.tick(monotonic_ns());
                io.states.put(&state).await?;
                if last_status.elapsed() > STATUS_PERIOD {
                    sim.set_malformed(io.commands.malformed());
                    io.loop_delay.put(&sim.loop_delay(monotonic_ns())).await?;
                    io.status.put(&sim.status(monotonic_ns(), false)).await?;
                    last_status = Instant::now();
                }
            }
            cmd = io.commands.recv() => {
                let Some(cmd) = cmd else { break };
                if sim.handle_command(&cmd, monotonic_ns()) == CommandOutcome::Rejected {
                    tracing::warn!(step = cmd.state_seq, "non-finite command rejected; previous command held");
                }
            }
        }
    }
    // Give the answer to the last state a moment to arrive, so it is counted.
    let deadline = Instant::now() + LAST_ANSWER_WAIT;
    while let Ok(Some(cmd)) = tokio::time::timeout_at(deadline.into(), io.commands.recv()).await {
        sim.handle_command(&cmd, monotonic_ns());
    }
    sim.set_malformed(io.commands.malformed());
    io.loop_delay.put(&sim.loop_delay(monotonic_ns())).await?;
    let status = sim.status(monotonic_ns(), false);
    io.status.put(&status).await?;
    tracing::info!(
        steps = status.steps_done,
        late = status.late_commands,
        missing = status.missing_commands,
        rtt_p50_us = status.latency.p50_ns / 1000,
        rtt_p99_us = status.latency.p99_ns / 1000,
        "real-time run ended"
    );
    Ok(())
}

/// A Stop request, or the control subscription closed.
fn stop_requested(c: &Option<SimControl>) -> bool {
    matches!(c, Some(SimControl { command: RunCommand::Stop, .. }) | None)
}

/// Whether a command's outcome ends the lockstep step (a rejected one does, with the
/// previous command held).
fn ends_step(outcome: CommandOutcome, step: u64) -> bool {
    match outcome {
        CommandOutcome::Applied | CommandOutcome::Late => true,
        CommandOutcome::Rejected => {
            tracing::warn!(step, "non-finite command rejected; previous command held");
            true
        }
        CommandOutcome::Ignored => false,
    }
}
