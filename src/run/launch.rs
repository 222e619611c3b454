//! One launch description for every multi-process run: the controller binary against
//! a plant side — plant-sim (or a plant program of the user's own) over Zenoh
//! ([`PlantSide::Sim`]), or can-bridge and motor drives on a CAN interface
//! ([`PlantSide::Can`]) — recorded by the launcher's observer session until the
//! scenario is covered.

use crate::record::McapSink;
use crate::run::controller_proc::{self as cp, Controller};
use crate::run::observer::{Observer, TapPeer, TapSocket, CONTROLLER_TAP, PLANT_TAP};
use crate::run::procs::{become_subreaper, binary, endpoint, free_ports, node_args, reap_strays, Proc};
use crate::run::trace::Recorder;
use crate::run::verdict;
use anyhow::bail;
use can_bridge::cia402_driver::VelocityUnit;
use can_bridge::config::{BridgeConfig, DriveKind};
use can_bridge::lockstep_drive::LatencyParams;
use params::scenario::{Safety, Timing};
use proto::keys::{Identity, Keys};
use proto::{AnyMessage, EStop, Role, RunCommand, SenderId, SimControl, SimPhase};
use rig_node::security::IdentitySet;
use rig_node::{monotonic_header, Pub};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// How long plant-sim and the controller have to come up.
const SIM_NODES_UP_TIMEOUT: Duration = Duration::from_secs(30);
/// How long the controller and can-bridge have to come up (a guest may be slow).
const CAN_NODES_UP_TIMEOUT: Duration = Duration::from_secs(60);
/// The start request to plant-sim is repeated this often until its states come.
const START_REPEAT: Duration = Duration::from_millis(200);
/// After plant-sim reported the end, the last samples are awaited this long at most.
const FINISHED_DRAIN: Duration = Duration::from_secs(3);
/// plant-sim exited cleanly: its final status is awaited this long at most.
const PLANT_EXIT_DRAIN: Duration = Duration::from_secs(10);
/// How long a plant-sim that reported Failed is given to exit and say why.
const PLANT_GAVE_UP_WAIT: Duration = Duration::from_secs(3);
/// How long `rig hil` waits for the bridge's first robot state.
pub const FIRST_STATE_TIMEOUT: Duration = Duration::from_secs(60);
/// A run whose states or controller answers stop for this long is cut short: a node
/// hung or stopped (the nodes' own timeouts and --timeout-s are longer).
const STALL_TIMEOUT: Duration = Duration::from_secs(4);
/// After the rig engaged the e-stop of a diverging HIL run, the run is recorded this
/// much longer (the bridge's stop and its status are in the recording), with the
/// e-stop repeated every [`ESTOP_REPEAT`].
const ESTOP_DRAIN: Duration = Duration::from_secs(1);
const ESTOP_REPEAT: Duration = Duration::from_millis(200);

/// A run of the controller process against a plant side.
pub struct Launch<'a> {
    pub scenario: &'a Path,
    /// The scenario's `[timing]`, as the caller checked it.
    pub timing: Timing,
    /// The scenario's `[safety]`: a HIL run that crosses a bound is stopped at once.
    pub safety: Safety,
    pub controller: &'a Controller,
    pub robot: &'a str,
    pub bin_dir: PathBuf,
    /// Put before every node's command line (`--node-wrapper`); empty for none.
    pub node_wrapper: &'a [String],
    /// Where the nodes' logs go.
    pub log_dir: &'a Path,
    pub timeout: Duration,
    /// Called with (steps done, steps in the run).
    pub progress: &'a dyn Fn(u64, u64),
    /// Records every sample of the key space here.
    pub sink: Option<&'a mut McapSink>,
    pub plant: PlantSide<'a>,
    /// Where to write the run's operator and observer identities (and these others),
    /// if anywhere.
    pub operator_keys: Option<(&'a Path, &'a [String])>,
}

/// What answers the controller's commands.
pub enum PlantSide<'a> {
    /// plant-sim over Zenoh, in lockstep (or against the wall clock with `realtime`,
    /// its tick thread scheduled as `rt` says); or, with `program`, that command line
    /// in its place (`--plant-cmd`, proto/WIRE.md "A plant of your own").
    Sim { realtime: bool, rt: rig_node::rt::RtArgs, program: Option<&'a str> },
    /// can-bridge and motor drives on a CAN interface.
    Can(CanSide<'a>),
}

/// The CAN plant side of `rig hil`.
pub struct CanSide<'a> {
    /// Interface of both wheels.
    pub can: &'a str,
    /// Start the emulated drives (`virtual-drive`) on the interface.
    pub virtual_drives: bool,
    /// More arguments for `virtual-drive`.
    pub virtual_drive_args: &'a [String],
    /// The emulated drives step in lockstep and the controller takes time from the
    /// state's sequence number (needs `virtual_drives`).
    pub lockstep: bool,
    pub bridge_config: &'a Path,
    /// The checked bridge configuration, from `bridge_config`.
    pub bridge: &'a BridgeConfig,
    /// The scenario's `[plant.latency]`: in lockstep the emulated drives add it.
    pub latency: Option<LatencyParams>,
}

/// The run's identities (certificates and Zenoh configs, made for this run) and the
/// loopback ports of the observer, the plant side and the controller.
struct Ports {
    ids: IdentitySet,
    rig: u16,
    plant: u16,
    controller: u16,
}

impl Ports {
    /// The run's identities (the operator's, the observer's and `more` written into
    /// `operator_keys`' directory, if given), and its ports.
    fn new(robot: &str, operator_keys: Option<(&Path, &[String])>) -> anyhow::Result<Self> {
        // The run's keys are about to be in this process's memory, and its programs'
        // orphans are to come back to it.
        rig_node::security::not_dumpable();
        become_subreaper();
        let ids = IdentitySet::ephemeral(robot)?;
        if let Some((dir, more)) = operator_keys {
            let mut written = vec![Identity::Operator, Identity::Observer];
            for name in more {
                let id = Identity::ALL.into_iter().find(|i| i.name() == name.as_str());
                written
                    .push(id.ok_or_else(|| anyhow::anyhow!("--export-identities {name}: no identity of that name"))?);
            }
            ids.write_for(dir, &written)?;
            eprintln!(
                "rig: this run's operator and observer identities are in {}: rig estop --zenoh-config {}/operator.json5 --connect …",
                dir.display(),
                dir.display()
            );
        }
        let [rig, plant, controller] = free_ports()?;
        let ports = Self { ids, rig, plant, controller };
        eprintln!(
            "rig: this run's certificates are in {} until it ends; rig, plant and controller listen on {} {} {}",
            ports.ids.dir().display(),
            endpoint(rig),
            endpoint(plant),
            endpoint(controller)
        );
        Ok(ports)
    }

    /// The node arguments of a process of identity `id`.
    fn node_args(&self, robot: &str, id: Identity, listen: u16, connect: &[u16]) -> Vec<String> {
        node_args(robot, &self.ids.config_path(id), listen, connect)
    }
}

/// The nodes of a run, in start order; `exits_by_itself` is not told to stop.
struct Nodes {
    procs: Vec<Proc>,
    exits_by_itself: Vec<bool>,
}

impl Nodes {
    fn get(&mut self, name: &str) -> Option<&mut Proc> {
        self.procs.iter_mut().find(|p| p.name == name)
    }

    /// Stops the nodes in reverse start order and waits for each to exit successfully.
    /// A run that was `cut_short` stops every node, also those that would exit by
    /// themselves, and a node that failed (it may be why) is only reported.
    async fn stop(mut self, cut_short: bool) -> anyhow::Result<()> {
        for (p, _) in self.procs.iter().zip(&self.exits_by_itself).rev().filter(|(_, &own)| cut_short || !own) {
            p.terminate();
        }
        let mut failed = None;
        for p in &mut self.procs {
            match p.wait_success().await {
                Err(e) if cut_short => eprintln!("rig: warning: {e:#}"),
                Err(e) => failed = failed.or(Some(e)),
                Ok(()) => {}
            }
        }
        // Whatever a program started leaves with the run: its process group, and any
        // descendant that left it (reparented here: the launcher is their subreaper).
        for p in &self.procs {
            p.kill_group();
        }
        let strays = reap_strays();
        if !strays.is_empty() {
            eprintln!("rig: killed {} process(es) the run's programs left behind: {strays:?}", strays.len());
        }
        failed.map_or(Ok(()), Err)
    }
}

/// What a launch recorded, and what cut it short (a node that died, time that ran
/// out, the rig's e-stop of a diverging run), if anything.
pub struct Recorded {
    pub rec: Recorder,
    pub cut_short: Option<String>,
}

/// Runs the launch: starts the nodes, records until the scenario is covered (or the
/// run is cut short), stops them. In lockstep a run that was not cut short must be
/// the scenario, step for step.
pub async fn run(mut l: Launch<'_>) -> anyhow::Result<Recorded> {
    let keys = Keys::new(l.robot)?;
    let ports = Ports::new(l.robot, l.operator_keys)?;
    // In simulation the states and commands reach the recording through plant-sim's
    // tap, not as a third peer of theirs, and the rig's own controller's references
    // and telemetry through its tap (ARCHITECTURE.md, "Recording").
    // A plant program is recorded off the wire, as the CAN path is.
    let tap = match l.plant {
        PlantSide::Sim { program: None, .. } => {
            Some((TapSocket::in_runtime_dir_or(ports.ids.dir())?, tap_peers(l.controller)))
        }
        PlantSide::Sim { program: Some(_), .. } | PlantSide::Can(_) => None,
    };
    let rig_key = ports.ids.key_pem(Identity::Rig);
    let mut observer = Observer::open(&keys, &ports.ids.config_path(Identity::Rig), rig_key, ports.rig, tap).await?;
    let started = match &l.plant {
        PlantSide::Sim { realtime, rt, program: None } => start_sim(&l, *realtime, *rt, &ports, &mut observer).await,
        PlantSide::Sim { realtime, program: Some(line), .. } => {
            start_plant_program(&l, line, *realtime, &ports, &mut observer).await
        }
        PlantSide::Can(can) => start_can(&l, can, &ports, &mut observer).await,
    };
    // A node (the controller program above all) that never started or never declared
    // itself: the run is incomplete, no step was taken.
    let mut nodes = started.map_err(|e| verdict::NotTracked {
        outcome: verdict::Outcome::Incomplete,
        what: "the run".into(),
        reason: format!("{e:#}"),
    })?;
    let mut watch = match &l.plant {
        PlantSide::Sim { program, .. } => {
            let plant = if program.is_some() { PLANT_PROGRAM } else { "plant-sim" };
            Watch::Sim(SimWatch::new(&observer, &keys, plant).await?)
        }
        PlantSide::Can(c) => Watch::Can(CanWatch::new(l.timing, c.lockstep, c.latency.clone())),
    };
    let mut guard = Guard::new(&l, &observer, &keys).await?;
    let (mut rec, cut_short) = record(&mut l, &mut observer, &mut nodes, &mut watch, &mut guard).await?;
    // A node that would not stop (a program that ignores SIGTERM) or failed as it
    // stopped does not take the record with it: the run is written, and judged
    // incomplete with what went wrong.
    let cut_short = match nodes.stop(cut_short.is_some()).await {
        Ok(()) => cut_short,
        Err(e) => cut_short.or(Some(format!("{e:#}"))),
    };
    if cut_short.is_some() {
        // What the nodes said while they stopped, the plant's final status among it
        // (its count of missing commands is the run's).
        drain(&mut l, &mut observer, &mut rec).await?;
    }
    // The tap's last copies (the last command's, above all) may be read after the
    // final status, which came by Zenoh: plant-sim has exited, so its stream ends.
    for sample in observer.rest_of_tap(TAP_END_WAIT).await {
        keep_late(&mut l, &mut rec, sample)?;
    }
    // A recording that lost samples is not the whole run.
    let cut_short = cut_short.or_else(|| observer.lost());
    rec.rejected = observer.rejected.clone();
    observer.close().await?;
    let rec = finish_recording(rec, &watch, cut_short.is_some())?;
    Ok(Recorded { rec, cut_short })
}

/// Stops a HIL run that crosses a bound of `[safety]`: the rig engages the e-stop,
/// and the bridge sets zero and then idle (the controller is not trusted to stop
/// itself). plant-sim moves no wheels: its runs are judged when they end.
struct Guard {
    safety: Safety,
    estop: Option<Pub<EStop>>,
    /// The rig's own judgment of each state (the scenario's reference then): the
    /// controller's telemetry alone is not trusted to say that the robot left its path.
    judge: Option<crate::run::judge::Judge>,
    /// The time of the latest judged state, for a command's crossing.
    last_t_s: f64,
    seq: u64,
    tripped: Option<Instant>,
    last_put: Option<Instant>,
}

impl Guard {
    async fn new(l: &Launch<'_>, obs: &Observer, keys: &Keys) -> anyhow::Result<Self> {
        let (estop, judge) = match &l.plant {
            PlantSide::Can(can) => {
                let config = l.controller.check_scenario(l.scenario)?;
                let time_base = crate::run::judge::time_base(can.lockstep, l.timing.control_period_ns);
                let judge = crate::run::judge::Judge::new(&config, time_base);
                (Some(Pub::declare(obs.session(), keys.estop()).await?), Some(judge))
            }
            PlantSide::Sim { .. } => (None, None),
        };
        Ok(Self { safety: l.safety, estop, judge, last_t_s: 0.0, seq: 0, tripped: None, last_put: None })
    }

    /// Checks a state (against the scenario's reference, by the rig), a wheel command
    /// (its wheel speeds) and the controller's telemetry (its estimates); trips on the
    /// first crossing.
    fn observe(&mut self, m: &AnyMessage, rec: &Recorder) {
        if self.estop.is_none() || self.tripped.is_some() {
            return;
        }
        let crossing = match m {
            AnyMessage::ControllerTelemetry(t) => verdict::check_step(&self.safety, rec.state_of(t.state_seq), t),
            AnyMessage::State(s) if rec.plant == Some(s.header.sender) => self.judge.as_mut().and_then(|j| {
                let judged = j.step(s);
                self.last_t_s = judged.t_s;
                verdict::check_judged_state(&self.safety, s, &judged)
            }),
            AnyMessage::WheelCmd(c) if c.header.sender.role == Role::Controller => {
                verdict::check_command(&self.safety, c, self.last_t_s)
            }
            _ => None,
        };
        if let Some(c) = crossing {
            eprintln!("rig: diverged: {}; e-stop engaged", c.describe());
            self.tripped = Some(Instant::now());
        }
    }

    /// Once tripped: the e-stop, repeated while the run drains; what cut the run
    /// short once it has drained.
    async fn tick(&mut self) -> anyhow::Result<Option<String>> {
        let (Some(at), Some(estop)) = (self.tripped, &self.estop) else { return Ok(None) };
        if self.last_put.is_none_or(|t| t.elapsed() >= ESTOP_REPEAT) {
            let sender = SenderId { role: Role::Rig, instance: std::process::id() };
            let header = monotonic_header(self.seq, sender);
            estop.put(&EStop { header, engaged: true }).await?;
            self.seq += 1;
            self.last_put = Some(Instant::now());
        }
        Ok((at.elapsed() >= ESTOP_DRAIN).then(|| "stopped by the rig's e-stop: the run crossed a safety bound".into()))
    }
}

/// Starts the controller: the built-in `controller` binary with its node arguments,
/// scenario, kind and `extra` (its flags for the HIL lockstep timeline); or the
/// user's program with the run in its environment ([`cp::ENV_ZENOH_CONFIG`] …), its
/// Zenoh config made for it here: the run's controller identity, listening on the
/// controller's port and connecting to `connect`.
fn start_controller(
    l: &Launch<'_>,
    ports: &Ports,
    connect: &[u16],
    extra: &[&str],
    lockstep: bool,
    tap: Option<&Path>,
) -> anyhow::Result<Proc> {
    let kind = match l.controller {
        Controller::Builtin(kind) => kind,
        Controller::Program(line) => {
            let config = cp::program_zenoh_config(&ports.ids, Identity::Controller, ports.controller, connect)?;
            let scenario = std::path::absolute(l.scenario)?;
            let env = cp::program_env(&config, l.robot, &scenario, l.timing.control_period_s(), lockstep);
            return Proc::spawn_shell("controller", line, &env, l.log_dir, None);
        }
        Controller::Ros2 { ros_connect } => {
            let mut a = ports.node_args(l.robot, Identity::Controller, ports.controller, connect);
            a.extend(["--scenario".to_owned(), l.scenario.display().to_string(), "--as-controller".to_owned()]);
            for e in ros_connect {
                a.extend(["--ros-connect".to_owned(), e.clone()]);
            }
            if lockstep {
                // Simulated time: a twist holds until the next.
                a.push("--hold-twist".to_owned());
            }
            let key = ports.ids.key_pem(Identity::Controller);
            let bin = binary(&l.bin_dir, "ros2-bridge")?;
            return Proc::spawn_with_key("controller", l.node_wrapper, &bin, &a, l.log_dir, key);
        }
    };
    let mut a = ports.node_args(l.robot, Identity::Controller, ports.controller, connect);
    a.extend(["--scenario".to_owned(), l.scenario.display().to_string(), "--controller".to_owned(), kind.to_string()]);
    // The launcher stops the controller itself, after the run's last answers are in.
    a.push("--keep-running".to_owned());
    a.extend(extra.iter().map(|s| (*s).to_owned()));
    if let Some(tap) = tap {
        a.extend(["--tap".to_owned(), tap.display().to_string()]);
    }
    let key = ports.ids.key_pem(Identity::Controller);
    Proc::spawn_with_key("controller", l.node_wrapper, &binary(&l.bin_dir, "controller")?, &a, l.log_dir, key)
}

/// Who hands the recorder copies in `rig sim`: plant-sim, and the controller when
/// it is the rig's own (a program or the ROS 2 adapter is recorded off the wire).
fn tap_peers(controller: &Controller) -> &'static [TapPeer] {
    match controller {
        Controller::Builtin(_) => &[PLANT_TAP, CONTROLLER_TAP],
        Controller::Program(_) | Controller::Ros2 { .. } => &[PLANT_TAP],
    }
}

/// plant-sim (waiting for the start request) and the controller, both up.
async fn start_sim(
    l: &Launch<'_>,
    realtime: bool,
    rt: rig_node::rt::RtArgs,
    ports: &Ports,
    obs: &mut Observer,
) -> anyhow::Result<Nodes> {
    let plant_bin = binary(&l.bin_dir, "plant-sim")?;
    let mut plant_args = ports.node_args(l.robot, Identity::Plant, ports.plant, &[ports.rig]);
    plant_args.extend(["--scenario".to_owned(), l.scenario.display().to_string(), "--wait-for-start".to_owned()]);
    if realtime {
        plant_args.push("--realtime".to_owned());
    }
    if let Some(p) = rt.rt_priority {
        plant_args.extend(["--rt-priority".to_owned(), p.to_string()]);
    }
    if let Some(c) = rt.cpu {
        plant_args.extend(["--cpu".to_owned(), c.to_string()]);
    }
    if let Some(tap) = obs.tap_path_for(PLANT_TAP) {
        plant_args.extend(["--tap".to_owned(), tap.display().to_string()]);
    }
    let key = ports.ids.key_pem(Identity::Plant);
    let plant = Proc::spawn_with_key("plant-sim", l.node_wrapper, &plant_bin, &plant_args, l.log_dir, key)?;
    obs.expect_tap_from(PLANT_TAP, plant.pid().unwrap_or(0));
    let mut procs = vec![plant];
    let controller_tap = obs.tap_path_for(CONTROLLER_TAP);
    let controller = start_controller(l, ports, &[ports.plant, ports.rig], &[], !realtime, controller_tap)?;
    obs.expect_tap_from(CONTROLLER_TAP, controller.pid().unwrap_or(0));
    procs.push(controller);
    obs.wait_alive(&mut procs, &["plant-sim", "controller"], Instant::now() + SIM_NODES_UP_TIMEOUT).await?;
    Ok(Nodes { procs, exits_by_itself: vec![true, false] })
}

/// The name of a plant program: its process, its log (DIR/plant.log) and its
/// liveliness token (`alive/plant`).
pub const PLANT_PROGRAM: &str = "plant";

/// A plant program of the user's own (`--plant-cmd`) in plant-sim's place, with the run
/// in its environment as a controller program has it ([`cp::program_env`]) and the
/// plant's identity, then the controller; both up.
async fn start_plant_program(
    l: &Launch<'_>,
    line: &str,
    realtime: bool,
    ports: &Ports,
    obs: &mut Observer,
) -> anyhow::Result<Nodes> {
    if matches!(l.controller, Controller::Program(_)) {
        eprintln!(
            "rig: note: the controller and the plant are both programs of this user, so each can read the other's \
             key file (docs/src/security.md)"
        );
    }
    let config = cp::program_zenoh_config(&ports.ids, Identity::Plant, ports.plant, &[ports.rig])?;
    let scenario = std::path::absolute(l.scenario)?;
    let env = cp::program_env(&config, l.robot, &scenario, l.timing.control_period_s(), !realtime);
    let mut procs = vec![Proc::spawn_shell(PLANT_PROGRAM, line, &env, l.log_dir, None)?];
    procs.push(start_controller(l, ports, &[ports.plant, ports.rig], &[], !realtime, None)?);
    obs.wait_alive(&mut procs, &[PLANT_PROGRAM, "controller"], Instant::now() + SIM_NODES_UP_TIMEOUT).await?;
    Ok(Nodes { procs, exits_by_itself: vec![true, false] })
}

/// The emulated drives (if asked for), the controller, then can-bridge, all up.
async fn start_can(l: &Launch<'_>, can: &CanSide<'_>, ports: &Ports, obs: &mut Observer) -> anyhow::Result<Nodes> {
    let bridge_bin = binary(&l.bin_dir, "can-bridge")?;
    let mut procs = Vec::new();
    if can.virtual_drives {
        let vd = binary(&l.bin_dir, "virtual-drive")?;
        let args = virtual_drive_args(can, l.timing);
        procs.push(Proc::spawn_with_key("virtual-drive", l.node_wrapper, &vd, &args, l.log_dir, None)?);
    } else if can.lockstep {
        bail!("lockstep needs the emulated drives: real drives keep their own time");
    }
    // The controller first, so it is listening when the first states come.
    let extra: &[&str] = if can.lockstep { &["--time-from-seq"] } else { &[] };
    procs.push(start_controller(l, ports, &[ports.rig], extra, can.lockstep, None)?);
    let deadline = Instant::now() + CAN_NODES_UP_TIMEOUT;
    obs.wait_alive(&mut procs, &["controller"], deadline).await?;
    let mut bridge_args = ports.node_args(l.robot, Identity::Plant, ports.plant, &[ports.rig, ports.controller]);
    bridge_args.extend(["--bridge-config".to_owned(), can.bridge_config.display().to_string()]);
    bridge_args.extend(["--can".to_owned(), can.can.to_owned()]);
    // Its first state must reach the recorder and the controller: the bridge waits for
    // their tokens, so their subscriptions are known to it (a state published before
    // was lost to the recorder under load, and a lockstep run shifted by one step).
    bridge_args.extend(["--wait-for", "rig", "--wait-for", "controller"].map(str::to_owned));
    // Drives that do not come up end the run, with their errors, instead of a wait.
    bridge_args.push("--exit-on-start-failure".to_owned());
    if can.bridge.drive().is_canopen() {
        // A state per control period, as the emulated ODrive's encoder estimates.
        let ms = (l.timing.control_period_s() * 1e3).round().clamp(1.0, 65535.0);
        bridge_args.extend(["--tpdo-event-timer-ms".to_owned(), format!("{ms}")]);
    }
    let key = ports.ids.key_pem(Identity::Plant);
    procs.push(Proc::spawn_with_key("can-bridge", l.node_wrapper, &bridge_bin, &bridge_args, l.log_dir, key)?);
    obs.wait_alive(&mut procs, &["controller", "can-bridge"], deadline).await?;
    let exits_by_itself = vec![false; procs.len()];
    Ok(Nodes { procs, exits_by_itself })
}

/// The emulated drives' arguments: encoder estimates at the control rate (the bridge
/// publishes a state per estimate), in lockstep or not.
fn virtual_drive_args(can: &CanSide<'_>, timing: Timing) -> Vec<String> {
    let period = format!("{}", timing.control_period_s());
    // The emulated drives' watchdog backs up the bridge's command timeout, five of
    // them (0.5 s with bench.toml), so a bridge config sized for a slow guest sizes
    // the drives too.
    let watchdog_s = (5.0 * can.bridge.cmd_timeout_ns as f64 / 1e9).max(0.5);
    let mut args = vec!["--can".to_owned(), can.can.to_owned(), "--watchdog-s".to_owned(), watchdog_s.to_string()];
    args.extend(drive_args(can.bridge));
    if can.lockstep {
        // Set-points followed at once, held for the step: plant-sim's zero-order hold.
        args.extend(["--lockstep-period-s".into(), period, "--accel-limit-turns-s2".into(), "inf".into()]);
        if let Some(l) = &can.latency {
            let s = |ns: u64| format!("{}", ns as f64 / 1e9);
            args.extend(["--actuation-delay-s".into(), s(l.actuation_delay_ns)]);
            args.extend(["--actuation-jitter-s".into(), s(l.actuation_jitter_ns)]);
            args.extend(["--latency-seed".into(), l.seed.to_string()]);
        }
    } else {
        args.extend(["--encoder-period-s".into(), period]);
    }
    args.extend(can.virtual_drive_args.iter().cloned());
    args
}

/// The emulation of the drives the bridge config names: ODrive axes, CiA 402 nodes
/// (one per wheel) or a ZLAC8015D, with its node ids and units.
fn drive_args(bridge: &BridgeConfig) -> Vec<String> {
    let (r, l) = (&bridge.right, &bridge.left);
    let (drive, nodes) = match bridge.drive() {
        DriveKind::Odrive => ("odrive", format!("{},{}", r.node_id, l.node_id)),
        DriveKind::Cia402 => ("cia402", format!("{},{}", r.node_id, l.node_id)),
        DriveKind::Zlac8015d => ("zlac8015d", r.node_id.to_string()),
    };
    let mut args = vec!["--drive".to_owned(), drive.to_owned(), "--nodes".to_owned(), nodes];
    if bridge.drive().is_canopen() {
        let unit = |u: VelocityUnit| match u {
            VelocityUnit::Rpm => "rpm",
            VelocityUnit::DeciRpm => "0.1rpm",
            VelocityUnit::CountsPerS => "counts-s",
        };
        args.extend(["--counts-per-turn".to_owned(), r.counts_per_turn.to_string()]);
        args.extend(["--velocity-unit".to_owned(), unit(r.velocity_unit).to_owned()]);
        if r.actual_velocity_unit != r.velocity_unit {
            args.extend(["--actual-velocity-unit".to_owned(), unit(r.actual_velocity_unit).to_owned()]);
        }
    }
    args
}

/// Receives the run's samples into the recorder (and the sink) until `watch` says the
/// run is over; cut short (with the reason) when a node fails, the plant side gives
/// up, time runs out or the guard stopped a diverging run.
async fn record(
    l: &mut Launch<'_>,
    obs: &mut Observer,
    nodes: &mut Nodes,
    watch: &mut Watch,
    guard: &mut Guard,
) -> anyhow::Result<(Recorder, Option<String>)> {
    // In lockstep simulation the states and commands come through plant-sim's tap in
    // the order plant-sim put and got them: a command before its state is one it
    // ignored (a real-time plant's tick thread puts the states, another thread gets
    // the commands, so there the order of their copies is not the plant's).
    let ordered = matches!(l.plant, PlantSide::Sim { realtime: false, program: None, .. });
    let mut rec = if ordered { Recorder::plant_ordered() } else { Recorder::default() };
    let mut stall = Stall::default();
    let deadline = Instant::now() + l.timeout;
    loop {
        watch.tick(&rec).await?;
        if let Some(why) = guard.tick().await? {
            return Ok((rec, Some(why)));
        }
        if let Some(signal) = crate::run::signals::received() {
            return Ok((rec, Some(format!("interrupted by signal {signal}"))));
        }
        if watch.done(&rec) {
            return Ok((rec, None));
        }
        if Instant::now() > deadline {
            let (what, t) = (watch.unfinished(), l.timeout.as_secs_f64());
            let why =
                format!("{what} within {t:.0} s ({} states recorded); logs in {}", rec.states(), l.log_dir.display());
            return Ok((rec, Some(why)));
        }
        if let Err(e) = watch.check(&rec, nodes) {
            return Ok((rec, Some(format!("{e:#}"))));
        }
        if let Some(why) = stall.check(nodes) {
            return Ok((rec, Some(why)));
        }
        let Some(sample) = obs.next().await? else { continue };
        // A status that is not the plant's neither ends nor judges the run.
        if let Some(m) = sample.message().filter(|m| rec.ingest_at(m, sample.received_ns)) {
            stall.observe(m);
            guard.observe(m, &rec);
            if let Err(e) = watch.observe(m, &rec, l.progress, nodes) {
                return Ok((rec, Some(format!("{e:#}"))));
            }
        }
        if let Some(sink) = l.sink.as_deref_mut() {
            sink.write(sample)?;
        }
    }
}

/// The samples still arriving after the nodes of a cut-short run were stopped: until
/// none came for [`DRAIN_QUIET`], for [`DRAIN_MAX`] at most.
async fn drain(l: &mut Launch<'_>, obs: &mut Observer, rec: &mut Recorder) -> anyhow::Result<()> {
    let until = Instant::now() + DRAIN_MAX;
    let mut last = Instant::now();
    while Instant::now() < until && last.elapsed() < DRAIN_QUIET {
        let Some(sample) = obs.next().await? else { continue };
        last = Instant::now();
        keep_late(l, rec, sample)?;
    }
    Ok(())
}

/// A sample that came after the run was judged: recorded and counted, not judged.
fn keep_late(l: &mut Launch<'_>, rec: &mut Recorder, sample: crate::record::sample::Sample) -> anyhow::Result<()> {
    if let Some(m) = sample.message() {
        rec.ingest(m);
    }
    if let Some(sink) = l.sink.as_deref_mut() {
        sink.write(sample)?;
    }
    Ok(())
}

const DRAIN_QUIET: Duration = Duration::from_millis(300);
/// How long the tap's stream may take to end once plant-sim has exited.
const TAP_END_WAIT: Duration = Duration::from_secs(5);
const DRAIN_MAX: Duration = Duration::from_secs(2);

/// When the run's states and the controller's answers last arrived.
#[derive(Default)]
struct Stall {
    last_state: Option<Instant>,
    last_answer: Option<Instant>,
}

impl Stall {
    fn observe(&mut self, m: &AnyMessage) {
        match m {
            AnyMessage::State(_) => self.last_state = Some(Instant::now()),
            AnyMessage::WheelCmd(c) if c.header.sender.role == Role::Controller => {
                self.last_answer = Some(Instant::now())
            }
            _ => {}
        }
    }

    /// Once states flow: what has not come for [`STALL_TIMEOUT`], and which nodes
    /// are stopped.
    fn check(&self, nodes: &Nodes) -> Option<String> {
        let first = self.last_state?;
        let silent = |at: Option<Instant>| at.unwrap_or(first).elapsed() > STALL_TIMEOUT;
        let what = match (silent(self.last_state), silent(self.last_answer)) {
            (true, true) => "no state and no controller answer",
            (true, false) => "no state",
            (false, true) => "no controller answer",
            (false, false) => return None,
        };
        let stopped: Vec<&str> = nodes.procs.iter().filter(|p| p.is_stopped()).map(|p| p.name).collect();
        let stopped = match stopped.is_empty() {
            true => String::new(),
            false => format!(" ({} stopped)", stopped.join(", ")),
        };
        Some(format!("{what} for {:.0} s: a node hung{stopped}", STALL_TIMEOUT.as_secs_f64()))
    }
}

/// A CAN run keeps the scenario's steps: at most one row per step, the first `steps`
/// answered states; in lockstep (unless it was cut short) each was answered once.
fn finish_recording(mut rec: Recorder, watch: &Watch, cut_short: bool) -> anyhow::Result<Recorder> {
    if let Watch::Can(w) = watch {
        // In real time too: the bridge publishes a state per pair of fresh drive
        // estimates, and under load in a guest those came faster than the control
        // period (253 states in the 4.98 s of 250 steps, a bunched pair counted twice).
        rec.keep_answered(w.steps as usize);
        match (w.end, w.first_stamp_ns) {
            // Nothing after the state that reached the scenario's end.
            (Some((seq, _)), _) => rec.keep_through(seq),
            // Cut short (by the rig's e-stop, say) and drained: nothing past the end.
            (None, Some(first)) if !w.lockstep => {
                rec.keep_stamped_until(first + (w.duration_s * 1e9) as u64 + w.period_ns / 2)
            }
            _ => {}
        }
        if w.lockstep && !cut_short {
            // With an actuation delay a command moves the wheels only this many steps
            // later.
            let lag = w.latency.as_ref().map_or(0, |l| l.max_ns().div_ceil(w.period_ns.max(1)) as usize);
            check_single_steps(&rec, lag)?;
        }
    }
    Ok(rec)
}

/// What decides when a run is over, per plant side.
enum Watch {
    Sim(SimWatch),
    Can(CanWatch),
}

/// plant-sim (or a plant program) runs the scenario and reports its end in its status.
struct SimWatch {
    /// The plant's process: plant-sim or [`PLANT_PROGRAM`].
    plant: &'static str,
    control: Pub<SimControl>,
    start_seq: u64,
    last_start: Option<Instant>,
    finished_at: Option<Instant>,
    plant_exited_at: Option<Instant>,
}

/// The bridge publishes states as long as it runs: the run is over when the
/// controller's telemetry covers the scenario (in lockstep: every step answered).
struct CanWatch {
    steps: u64,
    period_s: f64,
    duration_s: f64,
    lockstep: bool,
    period_ns: u64,
    /// The delay the lockstep drives add.
    latency: Option<LatencyParams>,
    last_t_s: f64,
    /// The stamp of the first state the controller answered.
    first_stamp_ns: Option<u64>,
    /// Real time: the first answered state at or past the scenario's end, and when its
    /// command came (its telemetry and reference are then drained for a moment).
    end: Option<(u64, Instant)>,
    /// States answered before they arrived here.
    unresolved: std::collections::BTreeSet<u64>,
    started: Instant,
}

impl SimWatch {
    async fn new(obs: &Observer, keys: &Keys, plant: &'static str) -> anyhow::Result<Self> {
        let control = Pub::declare(obs.session(), keys.sim_control()).await?;
        Ok(Self { plant, control, start_seq: 0, last_start: None, finished_at: None, plant_exited_at: None })
    }

    /// The start request, repeated until the plant is seen running.
    async fn tick(&mut self, rec: &Recorder) -> anyhow::Result<()> {
        if rec.states() > 0 || self.last_start.is_some_and(|t| t.elapsed() <= START_REPEAT) {
            return Ok(());
        }
        let sender = SenderId { role: Role::Rig, instance: std::process::id() };
        let header = monotonic_header(self.start_seq, sender);
        self.control.put(&SimControl { header, command: RunCommand::Start }).await?;
        self.start_seq += 1;
        self.last_start = Some(Instant::now());
        Ok(())
    }

    fn done(&self, rec: &Recorder) -> bool {
        let total = rec.status.map_or(0, |s| s.steps_done) as usize;
        self.finished_at.is_some_and(|t| rec.complete_rows() >= total || t.elapsed() > FINISHED_DRAIN)
    }

    fn check(&mut self, nodes: &mut Nodes) -> anyhow::Result<()> {
        let name = self.plant;
        let plant = nodes.get(name).expect("the plant was started");
        match plant.exited() {
            // A plant that finished may exit before the recorder has caught up with
            // its last samples: keep draining for a while.
            Some(status)
                if status.success()
                    && self.finished_at.is_none()
                    && self.plant_exited_at.get_or_insert_with(Instant::now).elapsed() > PLANT_EXIT_DRAIN =>
            {
                bail!("{name} exited but its final status never arrived; its log:\n{}", plant.tail());
            }
            Some(status) if !status.success() && self.finished_at.is_none() => {
                bail!("{name} failed during the run ({status}); its log:\n{}", plant.tail())
            }
            _ => {}
        }
        // A program may exit by itself once the plant reported the end.
        match self.finished_at {
            None => nodes.get("controller").expect("the controller was started").check_running("during the run"),
            Some(_) => Ok(()),
        }
    }

    fn observe(&mut self, m: &AnyMessage, progress: &dyn Fn(u64, u64), nodes: &mut Nodes) -> anyhow::Result<()> {
        let AnyMessage::SimStatus(s) = m else { return Ok(()) };
        progress(s.steps_done, s.steps_total);
        match s.phase {
            SimPhase::Failed => {
                // What the plant said as it gave up is logged just after this status:
                // wait for it to exit, then name its words, its log first.
                let name = self.plant;
                let said = nodes.get(name).map(|p| p.last_error(PLANT_GAVE_UP_WAIT)).unwrap_or_default();
                let mut procs: Vec<&Proc> = nodes.procs.iter().collect();
                procs.sort_by_key(|p| p.name != name);
                let tails: Vec<String> = procs.iter().map(|p| p.tail()).collect();
                let said = said.map(|e| format!(": {e}")).unwrap_or_default();
                bail!("{name} gave up at step {}{said}; logs:\n{}", s.steps_done, tails.join("\n"))
            }
            SimPhase::Finished => self.finished_at = Some(Instant::now()),
            _ => {}
        }
        Ok(())
    }
}

impl CanWatch {
    fn new(timing: Timing, lockstep: bool, latency: Option<LatencyParams>) -> Self {
        let steps = timing.steps;
        let period_s = timing.control_period_s();
        let duration_s = steps.saturating_sub(1) as f64 * period_s;
        let period_ns = timing.control_period_ns;
        Self {
            steps,
            period_s,
            duration_s,
            lockstep,
            period_ns,
            latency,
            last_t_s: 0.0,
            first_stamp_ns: None,
            end: None,
            unresolved: Default::default(),
            started: Instant::now(),
        }
    }

    fn done(&self, rec: &Recorder) -> bool {
        match self.lockstep {
            true => rec.complete_rows() as u64 >= self.steps,
            // The last step's telemetry and reference follow its command: drained until
            // they are in, for a few periods at most.
            // An earlier state answered before it arrived may still turn out the end.
            false => self.end.is_some_and(|(seq, at)| {
                let settled = rec.is_answered(seq) && self.unresolved.range(..seq).next().is_none();
                settled || at.elapsed() > self.end_drain()
            }),
        }
    }

    fn end_drain(&self) -> Duration {
        Duration::from_secs_f64((5.0 * self.period_s).max(0.2))
    }

    fn check(&self, rec: &Recorder, nodes: &mut Nodes) -> anyhow::Result<()> {
        for p in &mut nodes.procs {
            p.check_running("during the run")?;
        }
        if rec.states() == 0 && self.started.elapsed() > FIRST_STATE_TIMEOUT {
            let bridge = nodes.get("can-bridge").map(|p| p.tail()).unwrap_or_default();
            bail!(
                "can-bridge published no robot state within {} s (both axes never in closed loop, or a drive \
                 fault during start-up); its log:\n{bridge}",
                FIRST_STATE_TIMEOUT.as_secs()
            );
        }
        Ok(())
    }

    /// A controller's command: the time of the state it answers, from the first
    /// answered state's stamp (what any controller's own timeline is in real time).
    fn observe(&mut self, m: &AnyMessage, rec: &Recorder, progress: &dyn Fn(u64, u64)) {
        // The controller's command and the bridge's state come over different links: a
        // command can arrive before the state it answers, which then settles it.
        let seq = match m {
            AnyMessage::WheelCmd(c) if c.header.sender.role == Role::Controller => c.state_seq,
            AnyMessage::State(s) if self.unresolved.remove(&s.header.seq) => s.header.seq,
            _ => return,
        };
        let Some(state) = rec.state_of(seq) else {
            self.unresolved.insert(seq);
            return;
        };
        // The controller's own timeline starts at the state it took its first step on
        // (the rows' time); the first answer seen here, until that one is known.
        let first = match rec.controllers_first_state() {
            Some(s) => *self.first_stamp_ns.insert(s.header.stamp_ns),
            None => *self.first_stamp_ns.get_or_insert(state.header.stamp_ns),
        };
        let t_s = state.header.stamp_ns.saturating_sub(first) as f64 / 1e9;
        self.last_t_s = self.last_t_s.max(t_s);
        // The first answered state at the end: one settled late may come before it.
        if !self.lockstep && t_s >= self.duration_s - 1e-9 && self.end.is_none_or(|(e, _)| seq < e) {
            self.end = Some((seq, self.end.map_or_else(Instant::now, |(_, at)| at)));
        }
        progress(((self.last_t_s / self.period_s) as u64).min(self.steps), self.steps);
    }
}

impl Watch {
    async fn tick(&mut self, rec: &Recorder) -> anyhow::Result<()> {
        match self {
            Watch::Sim(w) => w.tick(rec).await,
            Watch::Can(_) => Ok(()),
        }
    }

    fn done(&self, rec: &Recorder) -> bool {
        match self {
            Watch::Sim(w) => w.done(rec),
            Watch::Can(w) => w.done(rec),
        }
    }

    /// What a run that timed out did not do.
    fn unfinished(&self) -> String {
        match self {
            Watch::Sim(_) => "run did not finish".to_owned(),
            Watch::Can(w) => format!("HIL run did not cover {:.1} s", w.duration_s),
        }
    }

    fn check(&mut self, rec: &Recorder, nodes: &mut Nodes) -> anyhow::Result<()> {
        match self {
            Watch::Sim(w) => w.check(nodes),
            Watch::Can(w) => w.check(rec, nodes),
        }
    }

    fn observe(
        &mut self,
        m: &AnyMessage,
        rec: &Recorder,
        progress: &dyn Fn(u64, u64),
        nodes: &mut Nodes,
    ) -> anyhow::Result<()> {
        match self {
            Watch::Sim(w) => w.observe(m, progress, nodes),
            Watch::Can(w) => {
                w.observe(m, rec, progress);
                Ok(())
            }
        }
    }
}

/// In lockstep, each state is answered once. Estimates sent again while the answer to
/// the first copy was on its way make the bridge publish the same pose twice and the
/// controller answer both: the run then no longer is the scenario, and fails. A step
/// whose wheels turn (the command of `lag` steps before it, with an actuation delay)
/// must move the pose.
fn check_single_steps(rec: &Recorder, lag: usize) -> anyhow::Result<()> {
    let (rows, _) = rec.rows();
    for (i, pair) in rows.windows(2).enumerate().skip(lag) {
        let (a, b) = (&pair[0], &pair[1]);
        let acting = rows[i - lag].command;
        let moving = acting.right_rad_s != 0.0 || acting.left_rad_s != 0.0;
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

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{ClockKind, ControllerKind, Header, RobotState, WheelCommand};

    const PERIOD_NS: u64 = 20_000_000;
    const BRIDGE: SenderId = SenderId { role: Role::CanBridge, instance: 0 };
    const CONTROLLER: SenderId = SenderId { role: Role::Controller, instance: 0 };

    fn state(seq: u64) -> AnyMessage {
        AnyMessage::State(RobotState {
            header: Header { seq, stamp_ns: 1_000 + seq * PERIOD_NS, clock: ClockKind::Monotonic, sender: BRIDGE },
            pose: proto::Pose::default(),
            wheels: proto::WheelSpeeds::default(),
        })
    }

    fn command(seq: u64) -> AnyMessage {
        AnyMessage::WheelCmd(WheelCommand {
            header: Header { seq, stamp_ns: 0, clock: ClockKind::Monotonic, sender: CONTROLLER },
            state_seq: seq,
            wheels: proto::WheelSpeeds::default(),
        })
    }

    fn telemetry(seq: u64) -> AnyMessage {
        let header = Header { seq, stamp_ns: 0, clock: ClockKind::Monotonic, sender: CONTROLLER };
        let t_s = seq as f64 * PERIOD_NS as f64 / 1e9;
        AnyMessage::ControllerTelemetry(crate::run::trace::zero_telemetry(header, ControllerKind::Kanayama, t_s))
    }

    /// A real-time run of 10 steps ends at the first answered state at t ≥ 0.18 s (state
    /// 9), even when commands arrive before the states they answer (another link), and
    /// only once that state's telemetry is in; the record is cut there.
    #[test]
    fn a_real_time_run_ends_at_the_first_answered_state_at_the_end_whatever_the_arrival_order() {
        let mut w = CanWatch::new(Timing { control_period_ns: PERIOD_NS, steps: 10 }, false, None);
        let mut rec = Recorder::default();
        let feed = |m: AnyMessage, rec: &mut Recorder, w: &mut CanWatch| {
            assert!(rec.ingest(&m));
            w.observe(&m, rec, &|_, _| {});
        };
        for k in 0..8 {
            feed(state(k), &mut rec, &mut w);
            feed(command(k), &mut rec, &mut w);
            feed(telemetry(k), &mut rec, &mut w);
        }
        // States 8 and 9 come after their commands; 10's before.
        for m in [command(8), telemetry(8), state(8), command(9), state(10), command(10), telemetry(10)] {
            feed(m, &mut rec, &mut w);
        }
        assert!(!w.done(&rec), "state 9's own arrival is still to come");
        feed(state(9), &mut rec, &mut w);
        assert_eq!(w.end.map(|(s, _)| s), Some(9), "the first at the end, settled late");
        assert!(!w.done(&rec), "its telemetry is still to come");
        feed(telemetry(9), &mut rec, &mut w);
        assert!(w.done(&rec));
        let rec = finish_recording(rec, &Watch::Can(w), false).unwrap();
        let (rows, _) = rec.rows();
        assert_eq!(rows.last().map(|r| r.state.header.seq), Some(9), "nothing after the end");
        assert_eq!(rows.len(), 10);
    }
}
