//! `plant-sim`: the plant simulator as a Zenoh node, in lockstep (default) or real time.

use anyhow::{bail, Context};
use clap::Parser;
use plant_sim::{CommandOutcome, Lockstep, PlantConfig, RealTime};
use proto::{
    keys::Keys, AxisFault, AxisPhase, AxisStatus, DriveStatus, LoopDelay, RobotState, Role, RunCommand, SenderId,
    SimControl, SimPhase, SimStatus, WheelCommand,
};
use rig_node::rt::{RtArgs, Ticker};
use rig_node::tap::Tap;
use rig_node::{monotonic_ns, shutdown_signal, CallbackSub, Pub, Sub, ZenohArgs};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Session;

/// plant-sim publishes its status this often while a run goes on.
const STATUS_PERIOD: Duration = Duration::from_millis(500);
/// After a real-time run, the answer to the last state is awaited this long.
const LAST_ANSWER_WAIT: Duration = Duration::from_millis(50);

/// Differential-drive plant simulator node.
#[derive(Debug, Parser)]
#[command(name = "plant-sim", version)]
struct Args {
    /// Scenario file; plant-sim reads its [timing] and [plant].
    #[arg(long, default_value_os_t = rig_node::config::default_path("scenarios/paper.toml"))]
    scenario: PathBuf,
    /// Run against the wall clock, holding the latest command, instead of lockstep.
    #[arg(long)]
    realtime: bool,
    /// Robot name in the key expressions (rig/v3/<robot>/...).
    #[arg(long, default_value = proto::keys::DEFAULT_ROBOT)]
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
    /// Real time: zero the wheels when no command came for this long, until the next
    /// one (what can-bridge's command timeout and the drives' watchdog do on a robot).
    /// 0: hold the last command however long the gap.
    #[arg(long, default_value_t = 0.0, value_parser = rig_node::number_in(0.0, 3600.0))]
    realtime_command_timeout_s: f64,
    /// Instance number in message headers (default: the process id).
    #[arg(long)]
    instance: Option<u32>,
    /// Also heed commands on the teleop key (rig/v3/<robot>/cmd/teleop: a person
    /// driving through the ROS 2 adapter), as commands of the controller's key.
    #[arg(long)]
    accept_teleop: bool,
    /// Hand the launcher a copy of every state put and every command got, over the
    /// Unix socket at this path, instead of making it a third peer on that path (`rig
    /// sim` passes it; ARCHITECTURE.md, "Recording").
    #[arg(long, value_name = "SOCKET")]
    tap: Option<PathBuf>,
    #[command(flatten)]
    rt: RtArgs,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

struct Io {
    states: Arc<Pub<RobotState>>,
    status: Pub<SimStatus>,
    loop_delay: Pub<LoopDelay>,
    /// The keys commands come on (the controller's, and the teleop key with
    /// `--accept-teleop`), handled where Zenoh receives them.
    command_keys: Vec<String>,
    /// With `--tap`: the launcher's copy of the states and of the controller's key's
    /// commands.
    tap: Option<Tap>,
    control: Sub<SimControl>,
    estops: rig_node::estop::EStops,
    /// plant-sim's answer to an e-stop, as a bridge's: a drive status saying whether
    /// it is engaged (so `rig estop` is confirmed in simulation too).
    drive: Pub<DriveStatus>,
    drive_seq: AtomicU64,
}

impl Io {
    /// The command key whose commands go to the tap, and the tap, with `--tap`.
    fn tapped_commands(&self) -> Option<(String, Tap)> {
        self.tap.clone().map(|t| (self.command_keys[0].clone(), t))
    }

    /// Everything copied to the tap written out, before the final status.
    fn flush_tap(&self) {
        if let Some(tap) = &self.tap {
            tap.final_flush();
        }
    }

    async fn confirm_estop(&self, id: SenderId, engaged: bool) -> anyhow::Result<()> {
        self.drive.put(&self.estop_status(id, engaged)).await
    }

    fn estop_status(&self, id: SenderId, engaged: bool) -> DriveStatus {
        let seq = self.drive_seq.fetch_add(1, Ordering::Relaxed);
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
        status
    }
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    rig_node::init_tracing();
    let args: Args = rig_node::cli::parse();
    let config = rig_node::config::plant(&args.scenario)?;
    let keys = Keys::new(&args.robot).context("--robot")?;
    let id = SenderId { role: Role::PlantSim, instance: args.instance.unwrap_or_else(std::process::id) };

    let session = rig_node::open_robot_session(&args.zenoh, rig_node::Insecure::Warn, &keys).await?;
    let _watch = rig_node::watch_foreign_versions(&session, &keys).await?;
    let tap = args.tap.as_deref().map(Tap::connect).transpose()?;
    // The launcher does not see the state key itself: another process's states, which
    // the controller would see, reach its recording through this one's tap.
    let _foreign_states = match &tap {
        Some(tap) => Some(rig_node::tap_others(&session, keys.state(), tap).await?),
        None => None,
    };
    let io = Io {
        states: Arc::new(Pub::declare(&session, keys.state()).await?.tapped(tap.clone())),
        status: Pub::declare(&session, keys.sim_status()).await?,
        loop_delay: Pub::declare(&session, keys.loop_delay()).await?,
        command_keys: if args.accept_teleop {
            vec![keys.wheel_cmd(), keys.key(proto::Topic::TeleopCmd)]
        } else {
            vec![keys.wheel_cmd()]
        },
        tap,
        control: Sub::declare(&session, keys.sim_control()).await?,
        estops: rig_node::estop::EStops::declare(&session, &keys).await?,
        drive: Pub::declare(&session, keys.drive_status()).await?,
        drive_seq: AtomicU64::new(0),
    };
    let _alive = rig_node::declare_alive(&session, &keys, "plant-sim").await?;
    tracing::info!(realtime = args.realtime, steps = config.timing.steps, state = %keys.state(), "plant-sim ready");

    let result = if args.realtime {
        run_realtime(&args, &config, id, &io, &session).await
    } else {
        run_lockstep(&args, &config, id, &io, &session).await
    };
    io.flush_tap();
    // Let the last samples (the final status) leave before the session goes: closing a
    // QUIC link can drop what is still queued on it.
    tokio::time::sleep(FINAL_STATUS_LINGER).await;
    rig_node::close_session(session).await?;
    result
}

async fn run_lockstep(
    args: &Args,
    config: &PlantConfig,
    id: SenderId,
    io: &Io,
    session: &Session,
) -> anyhow::Result<()> {
    // Each command is handled where Zenoh receives it, and the next state goes out from
    // there: no channel and no task switch per step (docs/src/timing.md, "Real time").
    let step = Arc::new(Mutex::new(Step { sim: Lockstep::new(config, id), current: None, sent: Instant::now() }));
    let progressed = Arc::new(tokio::sync::Notify::new());
    let (receiver, notify, states) = (step.clone(), progressed.clone(), io.states.clone());
    let commands =
        CallbackSub::declare_tapped(session, &io.command_keys, io.tapped_commands(), move |cmd: WheelCommand| {
            let mut g = lock_step(&receiver);
            if g.current.is_none() {
                return; // before the first state
            }
            let rtt = g.sent.elapsed().as_nanos() as u64;
            if ends_step(g.sim.handle_command(&cmd, Some(rtt)), cmd.state_seq) {
                let next = (!g.sim.finished()).then(|| g.publish());
                drop(g);
                if let Some(state) = next {
                    if let Err(e) = states.put_now(&state) {
                        tracing::debug!("{e:#}"); // the session is closing
                    }
                }
                notify.notify_one();
            }
        })
        .await?;
    if !wait_for_start(args, io).await? {
        return Ok(());
    }
    let retransmit = Duration::from_millis(args.retransmit_ms.max(1));
    let give_up = Duration::from_secs_f64(args.command_timeout_s);
    let mut last_status = Instant::now();
    let mut retransmits = 0u64;
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    let first = lock_step(&step).publish();
    io.states.put(&first).await?;
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            c = io.control.recv() => if stop_requested(&c) { break },
            Some(e) = io.estops.recv() => {
                lock_step(&step).sim.set_estop(e.engaged);
                io.confirm_estop(id, e.engaged).await?;
            }
            _ = progressed.notified() => {
                let report = {
                    let mut g = lock_step(&step);
                    if g.sim.finished() {
                        break;
                    }
                    (last_status.elapsed() > STATUS_PERIOD).then(|| {
                        g.sim.set_malformed(commands.malformed());
                        (g.sim.loop_delay(), g.sim.status(false))
                    })
                };
                if let Some((delay, status)) = report {
                    io.loop_delay.put(&delay).await?;
                    io.status.put(&status).await?;
                    last_status = Instant::now();
                }
            }
            _ = tokio::time::sleep(retransmit) => {
                let (waited, current, gave_up) = {
                    let mut g = lock_step(&step);
                    if g.sim.finished() {
                        break;
                    }
                    let waited = g.sent.elapsed();
                    let gave_up = (waited > give_up).then(|| {
                        g.sim.set_malformed(commands.malformed());
                        (g.sim.status(true), g.sim.step_index(), g.sim.last_wrong_seq())
                    });
                    (waited, g.current, gave_up)
                };
                if let Some((status, index, wrong)) = gave_up {
                    let why = match wrong {
                        // Answers came, for a state this plant never sent.
                        Some((seq, at)) if at == index => format!(
                            "the controller's commands answered state seq {seq}, not {index} (a command names the \
                             seq of the state it answers)"
                        ),
                        _ => "is a controller running on this robot's keys?".to_owned(),
                    };
                    tracing::error!("no command for step {index} within {:.1} s: {why}", give_up.as_secs_f64());
                    io.status.put(&status).await?;
                    bail!("no command for step {index} within {:.1} s: {why}", give_up.as_secs_f64());
                }
                if let (true, Some(state)) = (waited >= retransmit, current) {
                    retransmits += 1;
                    io.states.put(&state).await?;
                }
            }
        }
    }
    let mut sim = std::mem::replace(&mut lock_step(&step).sim, Lockstep::new(config, id));
    sim.set_malformed(commands.malformed());
    drop(commands);
    io.flush_tap();
    // The loop delay before the final status: a supervisor ends its recording on that.
    io.loop_delay.put(&sim.loop_delay()).await?;
    let status = final_status(sim.status(false));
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

/// Real time: the tick loop runs on its own thread, sleeping to absolute deadlines on
/// the monotonic clock (docs/src/timing.md, "Real time"); commands are applied where Zenoh
/// receives them. The async runtime is not on the state → command path.
async fn run_realtime(
    args: &Args,
    config: &PlantConfig,
    id: SenderId,
    io: &Io,
    session: &Session,
) -> anyhow::Result<()> {
    let mut sim = RealTime::new(config, id);
    if args.realtime_command_timeout_s > 0.0 {
        sim = sim.with_command_timeout((args.realtime_command_timeout_s * 1e9).round() as u64);
    }
    let sim = Arc::new(Mutex::new(sim));
    let receiver = sim.clone();
    let commands =
        CallbackSub::declare_tapped(session, &io.command_keys, io.tapped_commands(), move |cmd: WheelCommand| {
            if lock(&receiver).handle_command(&cmd, monotonic_ns()) == CommandOutcome::Rejected {
                tracing::warn!(step = cmd.state_seq, "non-finite command rejected; previous command held");
            }
        })
        .await?;
    if !wait_for_start(args, io).await? {
        return Ok(());
    }
    let stop = Arc::new(AtomicBool::new(false));
    let on_signal = stop.clone();
    let signals = tokio::spawn(async move {
        shutdown_signal().await;
        on_signal.store(true, Ordering::Relaxed);
    });
    let rt = args.rt;
    let result = tokio::task::block_in_place(|| {
        std::thread::scope(|scope| {
            let ticks = std::thread::Builder::new()
                .name("tick".into())
                .spawn_scoped(scope, || tick_loop(&sim, id, io, &commands, &stop, rt))
                .context("starting the tick thread")?;
            ticks.join().unwrap_or_else(|_| Err(anyhow::anyhow!("the tick thread panicked")))
        })
    });
    signals.abort();
    // Give the answer to the last state a moment to arrive, so it is counted.
    tokio::time::sleep(LAST_ANSWER_WAIT).await;
    let (delay, status, gaps) = {
        let mut sim = lock(&sim);
        sim.set_malformed(commands.malformed());
        (sim.loop_delay(monotonic_ns()), final_status(sim.status(monotonic_ns(), false)), sim.command_gaps())
    };
    drop(commands);
    io.flush_tap();
    io.loop_delay.put(&delay).await?;
    io.status.put(&status).await?;
    tracing::info!(
        steps = status.steps_done,
        late = status.late_commands,
        missing = status.missing_commands,
        rtt_p50_us = status.latency.p50_ns / 1000,
        rtt_p99_us = status.latency.p99_ns / 1000,
        command_timeouts = gaps.timeouts,
        zero_ticks = gaps.zero_ticks,
        longest_gap_ms = gaps.longest_ns / 1_000_000,
        "real-time run ended"
    );
    result
}

/// The lockstep step being waited for: the state published for it and when.
struct Step {
    sim: Lockstep,
    current: Option<RobotState>,
    sent: Instant,
}

impl Step {
    /// The current step's state, to publish now.
    fn publish(&mut self) -> RobotState {
        let state = self.sim.state();
        self.current = Some(state);
        self.sent = Instant::now();
        state
    }
}

fn lock_step(step: &Mutex<Step>) -> std::sync::MutexGuard<'_, Step> {
    step.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// How long plant-sim keeps its session after its final status.
const FINAL_STATUS_LINGER: Duration = Duration::from_millis(100);

/// The last status of a run: one that ended before its last step was stopped.
fn final_status(mut status: SimStatus) -> SimStatus {
    if status.phase == SimPhase::Running {
        status.phase = SimPhase::Stopped;
    }
    status
}

/// With `--wait-for-start`, waits for a Start on the sim/control key (the command
/// subscription is declared before, so the first state's answer is not missed).
/// With `--wait-for-start`, until the start request: true then, false if a signal
/// (SIGINT, SIGTERM, SIGHUP) came first (the node closes its session and exits 0).
async fn wait_for_start(args: &Args, io: &Io) -> anyhow::Result<bool> {
    if !args.wait_for_start {
        return Ok(true);
    }
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => {
                tracing::info!("signalled before the run started");
                return Ok(false);
            }
            c = io.control.recv() => match c {
                Some(SimControl { command: RunCommand::Start, .. }) => return Ok(true),
                Some(_) => continue,
                None => bail!("session closed before the run started"),
            },
        }
    }
}

fn lock(sim: &Mutex<RealTime>) -> std::sync::MutexGuard<'_, RealTime> {
    sim.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The real-time loop: a tick every period, the state published at once; stop
/// requests, e-stops and the periodic status handled between ticks.
fn tick_loop(
    sim: &Mutex<RealTime>,
    id: SenderId,
    io: &Io,
    commands: &CallbackSub,
    stop: &AtomicBool,
    rt: RtArgs,
) -> anyhow::Result<()> {
    for refused in rt.apply_to_this_thread() {
        tracing::warn!("{refused}");
    }
    let period_ns = lock(sim).period_ns();
    let mut ticker = Ticker::new(period_ns, monotonic_ns());
    let mut last_status = Instant::now();
    loop {
        let now = ticker.wait();
        if stop.load(Ordering::Relaxed) || io.control.try_recv().is_some_and(|c| stop_requested(&Some(c))) {
            break;
        }
        let state = {
            let mut s = lock(sim);
            if s.finished() {
                break;
            }
            s.tick(now)
        };
        io.states.put_now(&state)?;
        while let Some(e) = io.estops.try_recv() {
            lock(sim).set_estop(e.engaged);
            io.drive.put_now(&io.estop_status(id, e.engaged))?;
        }
        if last_status.elapsed() > STATUS_PERIOD {
            let mut s = lock(sim);
            s.set_malformed(commands.malformed());
            let (delay, status) = (s.loop_delay(monotonic_ns()), s.status(monotonic_ns(), false));
            drop(s);
            io.loop_delay.put_now(&delay)?;
            io.status.put_now(&status)?;
            last_status = Instant::now();
        }
    }
    if ticker.skipped() > 0 {
        tracing::warn!(skipped = ticker.skipped(), "ticks skipped: the tick thread fell more than a period behind");
    }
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
