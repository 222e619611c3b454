//! Running a scenario: in one process (the sans-IO cores stepped directly) or as
//! separate plant-sim and controller processes over Zenoh, recorded by the launcher.

use crate::record::McapSink;
use crate::trace::Recorder;
use anyhow::{anyhow, bail, Context};
use controller::{ControlLoop, Handled};
use plant_sim::Lockstep;
use proto::{
    keys::Keys, ClockKind, ControllerKind, ControllerTelemetry, Header, Reference, RobotState, Role, RunCommand,
    SenderId, SimControl, SimPhase, SimStatus,
};
use rig_node::{monotonic_ns, Pub, ZenohArgs};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};
use tokio::process::{Child, Command};

/// The ids the in-process run stamps its messages with: the same as the processes
/// get from `rig` (instance 0), so both runs produce the same messages.
pub const PLANT_ID: SenderId = SenderId { role: Role::PlantSim, instance: 0 };
pub const CONTROLLER_ID: SenderId = SenderId { role: Role::Controller, instance: 0 };

pub fn kind_name(kind: ControllerKind) -> &'static str {
    match kind {
        ControllerKind::Conventional => "conventional",
        ControllerKind::Fuzzy => "fuzzy",
        ControllerKind::Kanayama => "kanayama",
    }
}

/// Lockstep in one process: the same cores the two binaries run, no transport.
pub fn in_process(scenario: &Path, kind: ControllerKind, mut sink: Option<&mut McapSink>) -> anyhow::Result<Recorder> {
    let plant_cfg = rig_node::config::plant(scenario)?;
    let ctrl_cfg = rig_node::config::controller(scenario, kind)?;
    let mut plant = Lockstep::new(&plant_cfg, PLANT_ID);
    let mut control = ControlLoop::new(&ctrl_cfg, CONTROLLER_ID);
    let mut rec = Recorder::default();
    let keys = Keys::new("wheelbot")?;
    while !plant.finished() {
        let state = plant.state();
        rec.state(state);
        match control.handle_state(&state, 0) {
            Handled::Fresh(out) => {
                plant.handle_command(&out.command, None);
                rec.telemetry(out.telemetry);
                rec.reference(out.reference);
                if let Some(sink) = sink.as_deref_mut() {
                    sink.write_message(&keys.state(), &state)?;
                    sink.write_message(&keys.wheel_cmd(), &out.command)?;
                    sink.write_message(&keys.controller_telemetry(), &out.telemetry)?;
                    sink.write_message(&keys.reference(), &out.reference)?;
                }
            }
            other => bail!("controller did not answer step {}: {other:?}", state.header.seq),
        }
    }
    let status = plant.status(false);
    if let Some(sink) = sink {
        sink.write_message(&keys.sim_status(), &status)?;
    }
    rec.status = Some(status);
    Ok(rec)
}

/// Where the other binaries are.
pub fn bin_dir(explicit: Option<&Path>) -> anyhow::Result<PathBuf> {
    if let Some(d) = explicit {
        return Ok(d.to_owned());
    }
    if let Some(d) = std::env::var_os("RIG_BIN_DIR") {
        return Ok(PathBuf::from(d));
    }
    let exe = std::env::current_exe().context("locating the rig executable")?;
    Ok(exe.parent().ok_or_else(|| anyhow!("rig executable has no directory"))?.to_owned())
}

fn binary(dir: &Path, name: &str) -> anyhow::Result<PathBuf> {
    let p = dir.join(name);
    if !p.is_file() {
        bail!(
            "{name} not found at {} (build all binaries with `cargo build --release --workspace`, or pass --bin-dir)",
            p.display()
        );
    }
    Ok(p)
}

/// The arguments every node gets from the launcher: robot, instance 0, and its Zenoh
/// endpoints on loopback.
fn node_args(robot: &str, listen: u16, connect: &[u16]) -> Vec<String> {
    let mut a = ["--robot", robot, "--instance", "0", "--listen"].map(str::to_owned).to_vec();
    a.push(endpoint(listen));
    for &p in connect {
        a.extend(["--connect".to_owned(), endpoint(p)]);
    }
    a
}

/// A free TCP port on loopback (bound, then released for the child to take).
fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0").context("finding a free loopback port")?.local_addr()?.port())
}

fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// Options of a multi-process run.
pub struct Launch<'a> {
    pub scenario: &'a Path,
    pub kind: ControllerKind,
    pub realtime: bool,
    pub robot: &'a str,
    pub bin_dir: PathBuf,
    pub log_dir: &'a Path,
    pub timeout: Duration,
    pub progress: &'a dyn Fn(u64, u64),
    /// Records every sample of the key space here.
    pub sink: Option<&'a mut McapSink>,
}

struct Proc {
    name: &'static str,
    child: Child,
    log: PathBuf,
}

impl Proc {
    fn spawn(name: &'static str, bin: &Path, args: &[String], log_dir: &Path) -> anyhow::Result<Self> {
        let log = log_dir.join(format!("{name}.log"));
        let file = std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
        let child = Command::new(bin)
            .args(args)
            .stdin(Stdio::null())
            .stdout(file.try_clone()?)
            .stderr(file)
            .kill_on_drop(true)
            .spawn()
            .with_context(|| format!("starting {}", bin.display()))?;
        Ok(Self { name, child, log })
    }

    fn tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(15)..].join("\n")
    }

    fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    fn terminate(&self) {
        if let Some(pid) = self.child.id() {
            // SAFETY: kill(2) with a pid we own and a valid signal number.
            unsafe {
                libc::kill(pid as libc::pid_t, libc::SIGTERM);
            }
        }
    }

    async fn wait(&mut self, within: Duration) -> anyhow::Result<std::process::ExitStatus> {
        match tokio::time::timeout(within, self.child.wait()).await {
            Ok(status) => Ok(status?),
            Err(_) => {
                self.child.start_kill()?;
                bail!(
                    "{} did not exit within {:.0} s and was killed; its log:\n{}",
                    self.name,
                    within.as_secs_f64(),
                    self.tail()
                )
            }
        }
    }
}

/// Runs plant-sim and the controller as separate processes over Zenoh (peer mode on
/// loopback), recording every message of the robot's key space.
pub async fn multi_process(mut opts: Launch<'_>) -> anyhow::Result<Recorder> {
    let plant_bin = binary(&opts.bin_dir, "plant-sim")?;
    let ctrl_bin = binary(&opts.bin_dir, "controller")?;
    let keys = Keys::new(opts.robot)?;
    let (rig_port, plant_port, ctrl_port) = (free_port()?, free_port()?, free_port()?);

    let (session, all, alive) = open_recorder(&keys, rig_port).await?;
    let control: Pub<SimControl> = Pub::declare(&session, keys.sim_control()).await?;

    let with_scenario = |mut a: Vec<String>| {
        a.extend(["--scenario".to_owned(), opts.scenario.display().to_string()]);
        a
    };
    let mut plant_args = with_scenario(node_args(opts.robot, plant_port, &[rig_port]));
    plant_args.push("--wait-for-start".to_owned());
    if opts.realtime {
        plant_args.push("--realtime".to_owned());
    }
    let mut ctrl_args = with_scenario(node_args(opts.robot, ctrl_port, &[plant_port, rig_port]));
    ctrl_args.extend(["--kind".to_owned(), kind_name(opts.kind).to_owned()]);

    let mut plant = Proc::spawn("plant-sim", &plant_bin, &plant_args, opts.log_dir)?;
    let mut ctrl = Proc::spawn("controller", &ctrl_bin, &ctrl_args, opts.log_dir)?;

    // Both nodes up (their liveliness tokens seen) before the run starts.
    let deadline = Instant::now() + Duration::from_secs(30);
    wait_alive(
        &alive,
        &mut [&mut plant, &mut ctrl],
        &["plant-sim", "controller"],
        deadline,
        &mut std::collections::HashSet::new(),
    )
    .await?;

    let mut rec = Recorder::default();
    let mut start_seq = 0u64;
    let mut last_start: Option<Instant> = None;
    let mut finished_at: Option<Instant> = None;
    let mut plant_done: Option<Instant> = None;
    let run_deadline = Instant::now() + opts.timeout;
    let state_key = keys.state();
    let (tel_key, ref_key, status_key) = (keys.controller_telemetry(), keys.reference(), keys.sim_status());
    let mut malformed = 0u64;
    loop {
        // Start, repeated until the plant is seen running.
        if rec.states() == 0 && last_start.is_none_or(|t| t.elapsed() > Duration::from_millis(200)) {
            control
                .put(&SimControl {
                    header: Header {
                        seq: start_seq,
                        stamp_ns: monotonic_ns(),
                        clock: ClockKind::Monotonic,
                        sender: SenderId { role: Role::Rig, instance: std::process::id() },
                    },
                    command: RunCommand::Start,
                })
                .await?;
            start_seq += 1;
            last_start = Some(Instant::now());
        }
        if let Some(t) = finished_at {
            let total = rec.status.map_or(0, |s| s.steps_done) as usize;
            if rec.complete_rows() >= total || t.elapsed() > Duration::from_secs(3) {
                break;
            }
        }
        if Instant::now() > run_deadline {
            bail!(
                "run did not finish within {:.0} s ({} states recorded); logs in {}",
                opts.timeout.as_secs_f64(),
                rec.states(),
                opts.log_dir.display()
            );
        }
        if finished_at.is_none() {
            match plant.exited() {
                // A plant that finished may exit before the recorder has caught up
                // with its last samples: keep draining for a while.
                Some(status)
                    if status.success()
                        && plant_done.get_or_insert_with(Instant::now).elapsed() > Duration::from_secs(10) =>
                {
                    bail!("plant-sim exited but its final status never arrived; its log:\n{}", plant.tail());
                }
                Some(status) if status.success() => {}
                Some(status) => bail!("plant-sim failed during the run ({status}); its log:\n{}", plant.tail()),
                None => {}
            }
        }
        if let Some(status) = ctrl.exited() {
            bail!("controller exited during the run ({status}); its log:\n{}", ctrl.tail());
        }
        let Ok(sample) = tokio::time::timeout(Duration::from_millis(100), all.recv_async()).await else { continue };
        let sample = sample.map_err(|e| anyhow!("recorder subscription closed: {e}"))?;
        let key = sample.key_expr().as_str();
        let bytes = sample.payload().to_bytes();
        if let Some(sink) = opts.sink.as_deref_mut() {
            sink.write_sample(key, &bytes)?;
        }
        let ok = if key == state_key {
            proto::decode::<RobotState>(&bytes).map(|m| rec.state(m)).is_ok()
        } else if key == tel_key {
            proto::decode::<ControllerTelemetry>(&bytes).map(|m| rec.telemetry(m)).is_ok()
        } else if key == ref_key {
            proto::decode::<Reference>(&bytes).map(|m| rec.reference(m)).is_ok()
        } else if key == status_key {
            match proto::decode::<SimStatus>(&bytes) {
                Ok(s) => {
                    (opts.progress)(s.steps_done, s.steps_total);
                    if s.phase == SimPhase::Failed {
                        bail!("plant-sim gave up at step {}; logs:\n{}\n{}", s.steps_done, plant.tail(), ctrl.tail());
                    }
                    if s.phase == SimPhase::Finished {
                        finished_at = Some(Instant::now());
                    }
                    rec.status = Some(s);
                    true
                }
                Err(_) => false,
            }
        } else {
            true
        };
        malformed += u64::from(!ok);
    }
    if malformed > 0 {
        tracing::warn!(malformed, "recorder dropped malformed messages");
    }
    ctrl.terminate();
    let (p, c) = (plant.wait(Duration::from_secs(10)).await?, ctrl.wait(Duration::from_secs(10)).await?);
    if !p.success() {
        bail!("plant-sim failed ({p}); its log:\n{}", plant.tail());
    }
    if !c.success() {
        bail!("controller failed ({c}); its log:\n{}", ctrl.tail());
    }
    drop(all);
    session.close().await.map_err(|e| anyhow!("closing session: {e}"))?;
    Ok(rec)
}

/// How long `rig hil` waits for the bridge's first robot state.
const FIRST_STATE_TIMEOUT: Duration = Duration::from_secs(60);

/// Options of a HIL run: controller, can-bridge and (optionally) emulated drives, in
/// real time over a CAN interface, or in lockstep with emulated drives.
pub struct HilLaunch<'a> {
    pub scenario: &'a Path,
    pub bridge_config: &'a Path,
    /// The checked bridge configuration, from `bridge_config`.
    pub bridge: &'a can_bridge::config::BridgeConfig,
    pub can: &'a str,
    pub virtual_drives: bool,
    /// The emulated drives step in lockstep and the controller takes time from the
    /// state's sequence number (needs `virtual_drives`).
    pub lockstep: bool,
    pub kind: ControllerKind,
    pub robot: &'a str,
    pub bin_dir: PathBuf,
    pub log_dir: &'a Path,
    pub timeout: Duration,
    pub progress: &'a dyn Fn(u64, u64),
    pub sink: Option<&'a mut McapSink>,
}

/// Runs the controller against can-bridge (and emulated drives with
/// `virtual_drives`) in real time, recording until the scenario's duration is
/// covered; or, with `lockstep`, until the scenario's every step is answered. The
/// controller binary is the same file `multi_process` runs.
pub async fn hil(mut opts: HilLaunch<'_>) -> anyhow::Result<Recorder> {
    let ctrl_bin = binary(&opts.bin_dir, "controller")?;
    let bridge_bin = binary(&opts.bin_dir, "can-bridge")?;
    let keys = Keys::new(opts.robot)?;
    let ctrl_cfg = rig_node::config::controller(opts.scenario, opts.kind)?;
    let steps = ctrl_cfg.timing.steps;
    let (rig_port, bridge_port, ctrl_port) = (free_port()?, free_port()?, free_port()?);
    let (session, all, alive) = open_recorder(&keys, rig_port).await?;

    let mut procs = Vec::new();
    if opts.virtual_drives {
        let vd = binary(&opts.bin_dir, "virtual-drive")?;
        // Encoder estimates at the control rate: the bridge publishes a state per estimate.
        let period = format!("{}", ctrl_cfg.timing.control_period_s());
        // The emulated drives' watchdog backs up the bridge's command timeout, five of
        // them (0.5 s with bench.toml), so a bridge config sized for a slow guest sizes
        // the drives too.
        let watchdog_s = (5.0 * opts.bridge.cmd_timeout_ns as f64 / 1e9).max(0.5);
        let mut args = vec!["--can".to_owned(), opts.can.to_owned(), "--watchdog-s".to_owned(), watchdog_s.to_string()];
        if opts.lockstep {
            // Set-points followed at once, held for the step: plant-sim's zero-order hold.
            args.extend(["--lockstep-period-s".into(), period, "--accel-limit-turns-s2".into(), "inf".into()]);
        } else {
            args.extend(["--encoder-period-s".into(), period]);
        }
        procs.push(Proc::spawn("virtual-drive", &vd, &args, opts.log_dir)?);
    } else if opts.lockstep {
        bail!("lockstep needs the emulated drives: real drives keep their own time");
    }
    // The controller first, so it is listening when the first states come.
    let mut ctrl_args = node_args(opts.robot, ctrl_port, &[rig_port]);
    ctrl_args.extend([
        "--scenario".to_owned(),
        opts.scenario.display().to_string(),
        "--kind".to_owned(),
        kind_name(opts.kind).to_owned(),
    ]);
    if opts.lockstep {
        ctrl_args.push("--time-from-seq".to_owned());
    }
    procs.push(Proc::spawn("controller", &ctrl_bin, &ctrl_args, opts.log_dir)?);
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut seen = std::collections::HashSet::new();
    wait_alive(&alive, &mut procs.iter_mut().collect::<Vec<_>>(), &["controller"], deadline, &mut seen).await?;
    let mut bridge_args = node_args(opts.robot, bridge_port, &[rig_port, ctrl_port]);
    bridge_args.extend([
        "--config".to_owned(),
        opts.bridge_config.display().to_string(),
        "--interface".to_owned(),
        opts.can.to_owned(),
    ]);
    procs.push(Proc::spawn("can-bridge", &bridge_bin, &bridge_args, opts.log_dir)?);
    wait_alive(&alive, &mut procs.iter_mut().collect::<Vec<_>>(), &["controller", "can-bridge"], deadline, &mut seen)
        .await?;

    let mut rec = Recorder::default();
    let (state_key, tel_key, ref_key) = (keys.state(), keys.controller_telemetry(), keys.reference());
    let run_deadline = Instant::now() + opts.timeout;
    let bridge_up = Instant::now();
    let duration_s = (steps.saturating_sub(1)) as f64 * ctrl_cfg.timing.control_period_s();
    let mut last_t = 0.0f64;
    let done = |rec: &Recorder, last_t: f64| {
        if opts.lockstep {
            rec.complete_rows() as u64 >= steps
        } else {
            last_t >= duration_s - 1e-9
        }
    };
    while !done(&rec, last_t) {
        if Instant::now() > run_deadline {
            bail!(
                "HIL run did not cover {duration_s:.1} s within {:.0} s ({} states); logs in {}",
                opts.timeout.as_secs_f64(),
                rec.states(),
                opts.log_dir.display()
            );
        }
        for p in &mut procs {
            if let Some(status) = p.exited() {
                bail!("{} exited during the run ({status}); its log:\n{}", p.name, p.tail());
            }
        }
        if rec.states() == 0 && bridge_up.elapsed() > FIRST_STATE_TIMEOUT {
            let bridge = procs.iter().find(|p| p.name == "can-bridge").map(Proc::tail).unwrap_or_default();
            bail!(
                "can-bridge published no robot state within {} s (both axes never in closed loop, or a drive \
                 fault during start-up); its log:\n{bridge}",
                FIRST_STATE_TIMEOUT.as_secs()
            );
        }
        let Ok(sample) = tokio::time::timeout(Duration::from_millis(100), all.recv_async()).await else { continue };
        let sample = sample.map_err(|e| anyhow!("recorder subscription closed: {e}"))?;
        let key = sample.key_expr().as_str();
        let bytes = sample.payload().to_bytes();
        if let Some(sink) = opts.sink.as_deref_mut() {
            sink.write_sample(key, &bytes)?;
        }
        if key == state_key {
            if let Ok(m) = proto::decode::<RobotState>(&bytes) {
                rec.state(m);
            }
        } else if key == tel_key {
            if let Ok(m) = proto::decode::<ControllerTelemetry>(&bytes) {
                last_t = last_t.max(m.t_s);
                (opts.progress)((m.t_s / ctrl_cfg.timing.control_period_s()) as u64, steps);
                rec.telemetry(m);
            }
        } else if key == ref_key {
            if let Ok(m) = proto::decode::<Reference>(&bytes) {
                rec.reference(m);
            }
        }
    }
    // Controller first: the bridge then stops the wheels on its command timeout.
    for p in procs.iter().rev() {
        p.terminate();
    }
    for p in &mut procs {
        let status = p.wait(Duration::from_secs(10)).await?;
        if !status.success() {
            bail!("{} failed ({status}); its log:\n{}", p.name, p.tail());
        }
    }
    drop(all);
    session.close().await.map_err(|e| anyhow!("closing session: {e}"))?;
    if opts.lockstep {
        rec.keep_answered(steps as usize);
        check_single_steps(&rec)?;
    }
    Ok(rec)
}

/// In lockstep, each state is answered once. Estimates sent again while the answer to
/// the first copy was on its way make the bridge publish the same pose twice and the
/// controller answer both: the run then no longer is the scenario, and fails.
fn check_single_steps(rec: &Recorder) -> anyhow::Result<()> {
    let (rows, _) = rec.rows();
    for pair in rows.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        let moving = a.telemetry.wheels.right_rad_s != 0.0 || a.telemetry.wheels.left_rad_s != 0.0;
        if moving && a.state.pose == b.state.pose {
            bail!(
                "lockstep broken at t = {} s: states {} and {} are the same step, both answered (the drives \
                 re-sent their estimates while the command was on its way; raise virtual-drive --retransmit-ms)",
                b.t_s(),
                a.state.header.seq,
                b.state.header.seq
            );
        }
    }
    Ok(())
}

/// A subscriber delivering samples through a FIFO channel (data or liveliness).
type SampleSub = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The launcher's own session, listening on `port`: a subscriber to every key of the
/// robot (the recorder) and one to the nodes' liveliness tokens.
async fn open_recorder(keys: &Keys, port: u16) -> anyhow::Result<(zenoh::Session, SampleSub, SampleSub)> {
    let session =
        rig_node::open_session(&ZenohArgs { zenoh_config: None, listen: vec![endpoint(port)], connect: vec![] })
            .await?;
    let all = session
        .declare_subscriber(keys.all())
        .with(zenoh::handlers::FifoChannel::new(1 << 20))
        .await
        .map_err(|e| anyhow!("subscribing to {}: {e}", keys.all()))?;
    let alive = session
        .liveliness()
        .declare_subscriber(keys.alive("*"))
        .history(true)
        .await
        .map_err(|e| anyhow!("liveliness subscriber: {e}"))?;
    Ok((session, all, alive))
}

/// Waits until the liveliness tokens of all `names` were seen (`seen` keeps the keys
/// seen so far across calls), failing early when one of `procs` exits.
async fn wait_alive(
    alive: &SampleSub,
    procs: &mut [&mut Proc],
    names: &[&str],
    deadline: Instant,
    seen: &mut std::collections::HashSet<String>,
) -> anyhow::Result<()> {
    loop {
        if names.iter().all(|n| seen.iter().any(|k| k.ends_with(&format!("/alive/{n}")))) {
            return Ok(());
        }
        for p in procs.iter_mut() {
            if let Some(status) = p.exited() {
                bail!("{} exited before the run started ({status}); its log:\n{}", p.name, p.tail());
            }
        }
        if Instant::now() > deadline {
            bail!("{names:?} did not all come up in time");
        }
        if let Ok(Ok(sample)) = tokio::time::timeout(Duration::from_millis(100), alive.recv_async()).await {
            if sample.kind() == zenoh::sample::SampleKind::Put {
                seen.insert(sample.key_expr().as_str().to_owned());
            }
        }
    }
}
