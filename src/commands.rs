//! What each `rig` command does, one function per command (`src/main.rs` only
//! dispatches).

use crate::batch::progress::Progress;
use crate::batch::{replay, report};
use crate::cli::{
    CertsArgs, CompareArgs, EstopArgs, HilArgs, RecordArgs, RecoverArgs, ReplayArgs, ReportArgs, RouterArgs, RunArgs,
    RunControlArgs, SimArgs, SweepArgs, SweepDelayArgs,
};
use crate::record::live::LiveView;
use crate::record::sample::{Rejected, Sample};
use crate::record::McapSink;
use crate::run::controller_proc::Controller;
use crate::run::launch::{self, CanSide, Launch, PlantSide, Recorded};
use crate::run::procs;
use crate::run::run_dir::{RunDir, RunFacts, NODES};
use crate::run::summary::{self, Summary};
use crate::run::{self, Recording};
use anyhow::{anyhow, bail, Context};
use can_bridge::config::BridgeConfig;
use proto::keys::Keys;
use proto::{
    ControllerKind, DriveStatus, EStop, RobotState, Role, RunCommand, SenderId, SimControl, SimPhase, SimStatus,
};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// `rig estop` repeats its request this often until a plant side confirms it in its
/// drive status, for at most `--confirm-s`.
const ESTOP_REPEAT_PERIOD: Duration = Duration::from_millis(100);
/// Samples `rig record` buffers between the session and the file.
const RECORD_QUEUE_SAMPLES: usize = 1 << 20;
/// `rig start` and `rig stop` repeat their request this often until the plant answers.
const RUN_CONTROL_REPEAT: Duration = Duration::from_millis(200);

/// Prints `value` as one line of JSON.
fn print_json(value: &impl serde::Serialize) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string(value)?);
    Ok(())
}

pub async fn sim(a: SimArgs) -> anyhow::Result<()> {
    let s = run_sim(&a.controller.controller()?, &a.out, &a.run).await?;
    if a.json.json {
        print_json(&s)?;
    } else {
        print!("{}", summary::table(&[&s]));
        println!("wrote {0}/trace.csv, {0}/summary.json and {0}/run.mcap", a.out.display());
    }
    Ok(s.verdict.require_tracked(&format!("the {} run", s.controller))?)
}

pub async fn compare(a: CompareArgs) -> anyhow::Result<()> {
    let builtin = |k| Controller::Builtin(k);
    let conv = run_sim(&builtin(ControllerKind::Conventional), &a.out.join("conventional"), &a.run).await?;
    let fuzzy = run_sim(&builtin(ControllerKind::Fuzzy), &a.out.join("fuzzy"), &a.run).await?;
    let program = match &a.controller_cmd {
        Some(line) => Some(run_sim(&Controller::from_args(None, Some(line))?, &a.out.join("program"), &a.run).await?),
        None => None,
    };
    if a.json.json {
        print_json(&serde_json::json!({ "conventional": conv, "fuzzy": fuzzy, "program": program }))?;
    } else {
        let mut all = vec![&conv, &fuzzy];
        all.extend(&program);
        print!("{}", summary::table(&all));
        let dirs = if program.is_some() { "conventional,fuzzy,program" } else { "conventional,fuzzy" };
        println!("wrote {}/{{{dirs}}}/{{trace.csv,summary.json,run.mcap}}", a.out.display());
    }
    conv.verdict.require_tracked("the conventional run")?;
    if let Some(p) = &program {
        p.verdict.require_tracked("the program's run")?;
    }
    Ok(fuzzy.verdict.require_tracked("the fuzzy run")?)
}

/// The scenario of `rig sim`: the given one, or with `--latency-from DIR` a copy in
/// `out` whose `[plant.latency]` is the loop delay measured in DIR.
fn sim_scenario(args: &RunArgs, out: &Path) -> anyhow::Result<PathBuf> {
    let Some(from) = &args.latency_from else { return Ok(args.scenario.clone()) };
    let csv = std::path::absolute(from.join("loop_delay.csv"))?;
    if !csv.is_file() {
        bail!(
            "{} does not exist: --latency-from needs a run directory whose plant side reported its loop delay",
            csv.display()
        );
    }
    let text = crate::batch::sweep::derived_scenario(&args.scenario, |t| {
        for (key, value) in [
            ("actuation_delay_s", toml::Value::from(0.0)),
            ("actuation_jitter_s", 0.0.into()),
            ("seed", 1.into()),
            ("histogram", csv.display().to_string().into()),
        ] {
            crate::batch::sweep::set(t, "plant.latency", key, value);
        }
    })?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join("scenario.toml");
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// One controller against plant-sim (or in process), written to `out`.
async fn run_sim(controller: &Controller, out: &Path, args: &RunArgs) -> anyhow::Result<Summary> {
    let scenario = sim_scenario(args, out)?;
    let args = &RunArgs { scenario, ..args.clone() };
    // Check both halves of the scenario here, so a bad file is reported once, clearly.
    let plant = rig_node::config::plant(&args.scenario)?;
    controller.check_scenario(&args.scenario)?;
    let safety = rig_node::config::safety(&args.scenario)?;
    let in_process_kind = match (args.in_process, controller) {
        (true, Controller::Program(_) | Controller::Ros2 { .. }) => {
            bail!("--in-process steps the built-in laws only, not a program or ROS 2")
        }
        (true, Controller::Builtin(k)) => Some(*k),
        (false, _) => None,
    };
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let realtime = if args.realtime { " in real time" } else { "" };
    let against = args.plant_cmd.as_ref().map(|p| format!(" against the plant `{p}`")).unwrap_or_default();
    eprintln!("rig: {controller}: {} steps of {}{realtime}{against}", plant.timing.steps, args.scenario.display());
    let controller_binary = match args.in_process {
        true => std::env::current_exe()?,
        false => controller.binary(&procs::bin_dir(args.nodes.bin_dir.as_deref())?),
    };
    let facts = RunFacts {
        controller,
        scenario: &args.scenario,
        clock: if args.realtime { "realtime" } else { "lockstep" },
        transport: if args.in_process { "in-process" } else { "zenoh" },
        plant: &plant,
        controller_binary,
        complete: !args.realtime,
        safety,
        unwatched_drives: Vec::new(),
        plant_program: args.plant_cmd.as_deref(),
    };
    let live = LiveView::start(&args.live, &live_channels(&args.nodes.robot)?).await?;
    let mut dir = RunDir::create(out, &facts, &[("robot", args.nodes.robot.clone())], live.as_ref())?;
    let rec = if let Some(kind) = in_process_kind {
        let keys = Keys::new(&args.nodes.robot)?;
        let rec = run::in_process(&args.scenario, kind, Some(Recording { keys: &keys, sink: dir.sink() }))?;
        Recorded { rec, cut_short: None }
    } else {
        let bar = Progress::new(controller.name());
        let rec = launch::run(Launch {
            scenario: &args.scenario,
            timing: plant.timing,
            safety,
            controller,
            robot: &args.nodes.robot,
            bin_dir: procs::bin_dir(args.nodes.bin_dir.as_deref())?,
            node_wrapper: crate::cli::NodeWrapper::words(&args.nodes.node_wrapper),
            log_dir: out,
            timeout: Duration::from_secs_f64(args.nodes.timeout_s),
            progress: &|done, total| bar.update(done, total),
            sink: Some(dir.sink()),
            plant: PlantSide::Sim { realtime: args.realtime, rt: args.rt, program: args.plant_cmd.as_deref() },
            operator_keys: args.nodes.operator_keys.as_deref().map(|d| (d, &args.nodes.export_identities[..])),
        })
        .await;
        bar.finish();
        rec?
    };
    let summary = dir.finish(&rec.rec, &facts, rec.cut_short);
    if let Some(live) = live {
        live.stop().await;
    }
    summary
}

pub async fn hil(a: HilArgs) -> anyhow::Result<()> {
    let bridge_config = a.bridge_config.clone().unwrap_or_else(|| {
        rig_node::config::default_path(if a.lockstep { "can/bench-lockstep.toml" } else { "can/bench.toml" })
    });
    // Check every file here, so a bad one is reported once, clearly.
    let plant = rig_node::config::plant(&a.scenario)?;
    let controller = a.controller.controller()?;
    controller.check_scenario(&a.scenario)?;
    let safety = rig_node::config::safety(&a.scenario)?;
    let bridge_text = rig_node::config::read(&bridge_config)?;
    let bridge = BridgeConfig::from_text(&bridge_config, &bridge_text)?;
    let drives = match (a.virtual_drives, a.lockstep) {
        (true, true) => " (emulated drives, lockstep)",
        (true, false) => " (emulated drives)",
        _ => "",
    };
    let duration_s = plant.timing.steps as f64 * plant.timing.control_period_s();
    let (can, scenario) = (&a.can, a.scenario.display());
    eprintln!(
        "rig: {controller}: HIL on {can}{drives} with {}, {scenario} for {duration_s:.1} s",
        bridge_config.display()
    );
    if a.lockstep && plant.plant.latency.as_ref().is_some_and(|l| l.histogram.is_some()) {
        bail!("{}: the lockstep drives take a fixed delay and a uniform jitter, not a histogram", a.scenario.display());
    }
    if plant.plant.latency.is_some() && !a.lockstep {
        eprintln!(
            "rig: note: [plant.latency] is simulated by lockstep drives only; in real time the path's own delay acts"
        );
    }
    let bin_dir = procs::bin_dir(a.nodes.bin_dir.as_deref())?;
    let transport = format!("can:{can}");
    let controller_binary = controller.binary(&bin_dir);
    let facts = RunFacts {
        controller: &controller,
        scenario: &a.scenario,
        clock: if a.lockstep { "lockstep" } else { "realtime" },
        transport: &transport,
        plant: &plant,
        controller_binary,
        complete: a.lockstep,
        safety,
        unwatched_drives: bridge.unwatched_nodes(),
        plant_program: None,
    };
    let live = LiveView::start(&a.live, &live_channels(&a.nodes.robot)?).await?;
    let extra = [("robot", a.nodes.robot.clone()), ("bridge_config", bridge_text)];
    let mut dir = RunDir::create(&a.out, &facts, &extra, live.as_ref())?;
    let bar = Progress::new(controller.name());
    let side = CanSide {
        can,
        virtual_drives: a.virtual_drives,
        virtual_drive_args: &a.virtual_drive_arg,
        lockstep: a.lockstep,
        bridge_config: &bridge_config,
        bridge: &bridge,
        latency: plant.plant.latency.clone(),
    };
    let rec = launch::run(Launch {
        scenario: &a.scenario,
        timing: plant.timing,
        safety,
        controller: &controller,
        robot: &a.nodes.robot,
        bin_dir,
        node_wrapper: crate::cli::NodeWrapper::words(&a.nodes.node_wrapper),
        log_dir: &a.out,
        timeout: Duration::from_secs_f64(a.nodes.timeout_s),
        progress: &|done, total| bar.update(done, total),
        sink: Some(dir.sink()),
        plant: PlantSide::Can(side),
        operator_keys: a.nodes.operator_keys.as_deref().map(|d| (d, &a.nodes.export_identities[..])),
    })
    .await?;
    bar.finish();
    let s = dir.finish(&rec.rec, &facts, rec.cut_short);
    if let Some(live) = live {
        live.stop().await;
    }
    let s = s?;
    if a.json.json {
        print_json(&s)?;
    } else {
        print!("{}", summary::table(&[&s]));
        println!("wrote {0}/trace.csv, {0}/summary.json and {0}/run.mcap", a.out.display());
    }
    Ok(s.verdict.require_tracked(&format!("the {} HIL run", s.controller))?)
}

pub fn certs(a: CertsArgs) -> anyhow::Result<()> {
    use rig_node::security::{CertOptions, IdentitySet};
    let mut options = CertOptions::loopback(a.valid_days);
    if !a.hosts.is_empty() {
        options.hosts = a.hosts.clone();
    }
    if !a.robots.is_empty() {
        options.robots = a.robots.clone();
    }
    let set = match &a.router {
        Some(r) if !r.starts_with("quic/") => bail!("--router {r}: the rig's secure links are QUIC (quic/HOST:PORT)"),
        Some(r) => IdentitySet::create_routed(&a.out, &options, a.install_dir.as_deref(), r, a.unix_socket.as_deref())?,
        None => IdentitySet::create(&a.out, &options, a.install_dir.as_deref(), &[], &[])?,
    };
    println!("wrote {}: ca.pem and, for each identity, NAME.pem, NAME.key and NAME.json5:", a.out.display());
    for robot in set.robots() {
        if set.robots().len() > 1 {
            println!("robot {robot}:");
        }
        for id in proto::keys::Identity::ALL.into_iter().filter(|i| !i.fleet_wide()) {
            println!("  {:<10} {}", id.name(), set.config_path_of(robot, id).display());
        }
    }
    if set.robots().len() > 1 {
        println!("the fleet's:");
    }
    for id in proto::keys::Identity::ALL.into_iter().filter(|i| i.fleet_wide()) {
        println!("  {:<10} {}", id.name(), set.config_path(id).display());
    }
    println!(
        "robots: {} (each identity puts on its own robot's keys only); hosts: {}; valid for {} days",
        set.robots().join(", "),
        options.hosts.join(", "),
        a.valid_days
    );
    println!("give each process the config of its identity: --zenoh-config DIR/NAME.json5 (docs/src/security.md)");
    if let Some(r) = &a.router {
        println!("linked through the router at {r}: run it with `rig router --config DIR/router.json5`");
    }
    if let Some(p) = &a.unix_socket {
        println!(
            "and through its Unix socket {} on the router's host: NAME.unix.json5 (every config is 0600: \
             it holds its identity's password; the router's dictionary is {})",
            p.display(),
            rig_node::security::LocalSocket::DICTIONARY
        );
    }
    if let (Some(_), Some(install)) = (&a.router, &a.install_dir) {
        let robot = a.out.join(rig_node::security::ROBOT_DIR);
        println!(
            "the robot's services' files (router, plant, controller; nothing of the other identities) are in {}: \
             install them as root's, 0600, in {} (sudo install -d -m700 {1} && sudo install -m600 {}/* {1}/); \
             each unit loads its own as systemd credentials",
            robot.display(),
            install.display(),
            robot.display()
        );
    }
    Ok(())
}

/// A file given on the command line; one that is not here but names a shipped default
/// (`deploy/sweeps/robustness.toml`, or `sweeps/robustness.toml`) is found where the
/// defaults are, as a scenario is (`$RIG_CONFIG_DIR`, /etc/rig, ./deploy, the embedded
/// copy): the shipped sweeps run from any directory.
fn shipped_or_given(p: &Path) -> PathBuf {
    if p.exists() || p.is_absolute() {
        return p.to_owned();
    }
    let rel = p.strip_prefix("deploy").unwrap_or(p);
    match rel.to_str() {
        Some(name) if rig_node::config::EMBEDDED.iter().any(|(n, _)| *n == name) => {
            rig_node::config::default_path(name)
        }
        _ => p.to_owned(),
    }
}

/// `rig recover`: never loses a byte. A file that is no MCAP, or already complete
/// (without `--force`), is refused untouched; the original is kept as FILE.cut (or
/// FILE.cut.N when that exists), and the recovered file is written beside it first,
/// then renamed over FILE.
pub fn recover(a: RecoverArgs) -> anyhow::Result<()> {
    use crate::record::{mcap_state, McapState};
    let file = &a.file;
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    match mcap_state(&bytes) {
        McapState::NotMcap => {
            bail!("{} is not an MCAP file (it does not start with the MCAP magic); it is left as it is", file.display())
        }
        McapState::Complete if !a.force => bail!(
            "{} is a complete MCAP file (summary and closing magic): nothing to recover; it is left as it is \
             (--force rewrites it anyway, keeping the original)",
            file.display()
        ),
        _ => {}
    }
    let Some(out) = &a.out else { return recover_in_place(file, &bytes) };
    if out.exists() {
        bail!("{} exists: --out names a new file ({} is left as it is)", out.display(), file.display());
    }
    let r = crate::record::recover_bytes(file, &bytes, out)?;
    print_recovered(&r, out);
    Ok(())
}

fn recover_in_place(file: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let name = |suffix: &str| {
        let mut n = file.as_os_str().to_owned();
        n.push(suffix);
        PathBuf::from(n)
    };
    let keep = std::iter::once(name(".cut"))
        .chain((1..1000).map(|i| name(&format!(".cut.{i}"))))
        .find(|p| !p.exists())
        .ok_or_else(|| anyhow!("{}.cut and 999 numbered copies exist: remove some first", file.display()))?;
    let tmp = name(&format!(".recovering-{}", std::process::id()));
    let r = crate::record::recover_bytes(file, bytes, &tmp);
    let r = match r {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
    };
    // The original gets its second name before the recovered file takes the first.
    if std::fs::hard_link(file, &keep).is_err() {
        std::fs::copy(file, &keep).with_context(|| format!("keeping {} as {}", file.display(), keep.display()))?;
    }
    std::fs::rename(&tmp, file).with_context(|| format!("writing {}", file.display()))?;
    println!("kept the original as {}", keep.display());
    print_recovered(&r, file);
    Ok(())
}

fn print_recovered(r: &crate::record::Recovered, target: &Path) {
    let end = if r.was_cut { "cut inside a record" } else { "whole up to its last record" };
    println!(
        "recovered {} messages and {} metadata records into {} (the original was {end})",
        r.messages,
        r.metadata,
        target.display()
    );
}

/// The channels of a run on `robot` that the live view makes before a client connects.
fn live_channels(robot: &str) -> anyhow::Result<Vec<crate::record::live::ChannelSpec>> {
    Ok(crate::record::run_channels(&Keys::new(robot)?, &NODES))
}

pub async fn estop(mut a: EstopArgs) -> anyhow::Result<()> {
    let keys = Keys::new(&a.robot)?;
    a.zenoh.connect_timeout_s.get_or_insert(a.timeout_s);
    if a.hold {
        return estop_hold(&a, &keys).await;
    }
    // However the link behaves, the e-stop returns: link, confirmation, closing.
    let bound = Duration::from_secs_f64(a.zenoh.connect_timeout_s.unwrap_or(a.timeout_s) + a.confirm_s + 4.0);
    match tokio::time::timeout(bound, estop_within(&a, &keys)).await {
        Ok(r) => r,
        Err(_) => bail!(
            "the e-stop was not confirmed within {:.1} s on {}: the link did not answer; {}",
            bound.as_secs_f64(),
            estop_key(&a, &keys),
            unconfirmed(&a)
        ),
    }
}

/// Where the e-stop is put: a release has a key of its own, which only the operator
/// may put on (the nodes refuse a release on the engage key).
fn estop_key(a: &EstopArgs, keys: &Keys) -> String {
    if a.release {
        keys.estop_release()
    } else {
        keys.estop()
    }
}

/// What an unconfirmed e-stop means for the operator (docs/src/hosts.md, "Two hosts").
fn unconfirmed(a: &EstopArgs) -> &'static str {
    match a.release {
        false => "the wheels may still turn: use the robot's own emergency stop",
        true => "the e-stop may still be engaged",
    }
}

async fn estop_within(a: &EstopArgs, keys: &Keys) -> anyhow::Result<()> {
    let session = rig_node::open_robot_session(&a.zenoh, rig_node::Insecure::Warn, keys)
        .await
        .with_context(|| format!("the e-stop was not sent on {}; {}", estop_key(a, keys), unconfirmed(a)))?;
    let station = Station::declare(&session, keys).await?;
    let confirmed = station.request(a.release, Duration::from_secs_f64(a.confirm_s)).await?;
    rig_node::close_session(session).await?;
    report_estop(a, keys, a.release, &confirmed)
}

/// What `rig estop` says of one request: the plant sides that confirmed it, or the
/// error that none did.
fn report_estop(a: &EstopArgs, keys: &Keys, release: bool, confirmed: &[SenderId]) -> anyhow::Result<()> {
    let what = if release { "released" } else { "engaged" };
    let key = if release { keys.estop_release() } else { keys.estop() };
    let unconfirmed = if release {
        "the e-stop may still be engaged"
    } else {
        "the wheels may still turn: use the robot's own emergency stop"
    };
    if confirmed.is_empty() {
        bail!(
            "no plant side confirmed the e-stop {what} within {} s on {key} (is a bridge or plant-sim running on this robot's keys, with an identity this one can reach?); {unconfirmed}",
            a.confirm_s,
        );
    }
    let by: Vec<String> = confirmed.iter().map(|s| format!("{:?} {}", s.role, s.instance)).collect();
    if a.json.json {
        print_json(&serde_json::json!({ "estop": what, "key": key, "confirmed_by": by }))?;
    } else {
        println!("e-stop {what} on {key}: confirmed by {}", by.join(", "));
    }
    Ok(())
}

/// The operator's side of the e-stop on one session: the engage and release keys,
/// the heartbeat, and the plant sides' drive status that confirms.
struct Station {
    engage: rig_node::Pub<EStop>,
    release: rig_node::Pub<EStop>,
    heartbeat: rig_node::Pub<EStop>,
    status: rig_node::Sub<DriveStatus>,
    seq: std::sync::atomic::AtomicU64,
}

impl Station {
    async fn declare(session: &zenoh::Session, keys: &Keys) -> anyhow::Result<Self> {
        Ok(Self {
            engage: rig_node::Pub::declare(session, keys.estop()).await?,
            release: rig_node::Pub::declare(session, keys.estop_release()).await?,
            heartbeat: rig_node::Pub::declare(session, keys.operator_heartbeat()).await?,
            status: rig_node::Sub::declare(session, keys.drive_status()).await?,
            seq: Default::default(),
        })
    }

    fn message(&self, engaged: bool) -> EStop {
        let seq = self.seq.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let sender = SenderId { role: Role::Tool, instance: std::process::id() };
        EStop { header: rig_node::monotonic_header(seq, sender), engaged }
    }

    async fn beat(&self) -> anyhow::Result<()> {
        self.heartbeat.put(&self.message(false)).await
    }

    /// Engages (or releases) the e-stop, repeating the request every 100 ms until a
    /// plant side confirms it, and one period more for the others, or `confirm`
    /// passes: who confirmed.
    async fn request(&self, release: bool, confirm: Duration) -> anyhow::Result<Vec<SenderId>> {
        let deadline = tokio::time::Instant::now() + confirm;
        let mut confirmed: Vec<SenderId> = Vec::new();
        while self.status.try_recv().is_some() {}
        while tokio::time::Instant::now() < deadline {
            match release {
                true => self.release.put(&self.message(false)).await?,
                false => self.engage.put(&self.message(true)).await?,
            }
            let until = (tokio::time::Instant::now() + ESTOP_REPEAT_PERIOD).min(deadline);
            while let Ok(Some(d)) = tokio::time::timeout_at(until, self.status.recv()).await {
                if d.estop_engaged != release && !confirmed.contains(&d.header.sender) {
                    confirmed.push(d.header.sender);
                }
            }
            if !confirmed.is_empty() {
                break;
            }
        }
        Ok(confirmed)
    }
}

/// What the operator asked for at the keyboard (`rig estop --hold`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum HoldKey {
    Stop,
    Release,
    Quit,
}

/// A key (a terminal, put in non-canonical mode while it is read) or a line (any other
/// input) as what the operator asks for; the end of input quits.
fn hold_key(first: Option<u8>) -> HoldKey {
    match first {
        None | Some(b'q') | Some(b'Q') => HoldKey::Quit,
        Some(b'r') | Some(b'R') => HoldKey::Release,
        Some(_) => HoldKey::Stop,
    }
}

/// Reads the operator's keys on a thread of its own into `tx`. On a terminal, one
/// byte at a time, without echo or line editing (restored when the input ends or the
/// process exits through [`TerminalMode`]'s drop); otherwise one line at a time.
fn read_hold_keys(tx: tokio::sync::mpsc::UnboundedSender<HoldKey>) -> Option<TerminalMode> {
    use std::io::{BufRead, Read};
    let terminal = TerminalMode::raw_stdin();
    let per_byte = terminal.is_some();
    std::thread::spawn(move || {
        let stdin = std::io::stdin();
        if per_byte {
            let mut byte = [0u8; 1];
            loop {
                let key = match stdin.lock().read(&mut byte) {
                    Ok(1) => hold_key(Some(byte[0])),
                    _ => HoldKey::Quit,
                };
                if tx.send(key).is_err() || key == HoldKey::Quit {
                    return;
                }
            }
        }
        let mut lines = stdin.lock();
        loop {
            let mut line = String::new();
            let key = match lines.read_line(&mut line) {
                Ok(0) | Err(_) => HoldKey::Quit,
                // An empty line (Enter) stops the wheels.
                Ok(_) => hold_key(Some(line.trim().bytes().next().unwrap_or(b'\n'))),
            };
            if tx.send(key).is_err() || key == HoldKey::Quit {
                return;
            }
        }
    });
    terminal
}

/// The terminal's mode before `rig estop --hold` made it non-canonical; restored on drop.
struct TerminalMode(libc::termios);

impl TerminalMode {
    fn raw_stdin() -> Option<Self> {
        // SAFETY: tcgetattr/tcsetattr on fd 0 with a termios of our own.
        unsafe {
            if libc::isatty(0) != 1 {
                return None;
            }
            let mut t: libc::termios = std::mem::zeroed();
            if libc::tcgetattr(0, &mut t) != 0 {
                return None;
            }
            let saved = t;
            t.c_lflag &= !(libc::ICANON | libc::ECHO);
            t.c_cc[libc::VMIN] = 1;
            t.c_cc[libc::VTIME] = 0;
            (libc::tcsetattr(0, libc::TCSANOW, &t) == 0).then_some(Self(saved))
        }
    }
}

impl Drop for TerminalMode {
    fn drop(&mut self) {
        // SAFETY: restoring the mode read from fd 0.
        unsafe { libc::tcsetattr(0, libc::TCSANOW, &self.0) };
    }
}

/// `rig estop --hold`: one session, the heartbeat every period, and the e-stop on the
/// operator's key press, each request confirmed (or said not to be) as `rig estop`
/// does, until `q` or the end of input.
async fn estop_hold(a: &EstopArgs, keys: &Keys) -> anyhow::Result<()> {
    let session = rig_node::open_robot_session(&a.zenoh, rig_node::Insecure::Warn, keys)
        .await
        .context("the operator's link was not made; no heartbeat is sent and the e-stop is not held")?;
    let station = Station::declare(&session, keys).await?;
    let (tx, mut keys_rx) = tokio::sync::mpsc::unbounded_channel();
    let _terminal = read_hold_keys(tx);
    let period = Duration::from_secs_f64(a.heartbeat_period_s);
    eprintln!(
        "rig: holding the e-stop of {}: the heartbeat every {} s on {}; press a key to stop the wheels (without a terminal: Enter), r to release, q to quit",
        a.robot,
        a.heartbeat_period_s,
        keys.operator_heartbeat()
    );
    let mut ticks = tokio::time::interval(period);
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let shutdown = rig_node::shutdown_signal();
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            _ = ticks.tick() => station.beat().await?,
            k = keys_rx.recv() => {
                let key = k.unwrap_or(HoldKey::Quit);
                if key == HoldKey::Quit {
                    break;
                }
                let release = key == HoldKey::Release;
                // The heartbeat goes on while the request waits for its confirmation.
                let confirm = station.request(release, Duration::from_secs_f64(a.confirm_s));
                tokio::pin!(confirm);
                let confirmed = loop {
                    tokio::select! {
                        c = &mut confirm => break c?,
                        _ = ticks.tick() => station.beat().await?,
                    }
                };
                if let Err(e) = report_estop(a, keys, release, &confirmed) {
                    eprintln!("rig: error: {e:#}");
                }
            }
        }
    }
    rig_node::close_session(session).await?;
    eprintln!("rig: the heartbeat stopped: a bridge with operator_heartbeat_s engages its e-stop if it drives");
    Ok(())
}

pub async fn record(mut a: RecordArgs) -> anyhow::Result<()> {
    let keys = Keys::new(&a.robot)?;
    a.zenoh.connect_timeout_s.get_or_insert(a.timeout_s);
    let session = rig_node::open_session(&a.zenoh, rig_node::Insecure::Warn).await?;
    let sub = session
        .declare_subscriber(keys.all())
        .with(zenoh::handlers::FifoChannel::new(RECORD_QUEUE_SAMPLES))
        .await
        .map_err(|e| anyhow!("subscribing to {}: {e}", keys.all()))?;
    // The scenario (and the controller, when named) make the file replayable; without
    // --controller, `rig replay` takes the law the recorded telemetry names.
    let kind = a.controller.map(|k| k.to_string()).unwrap_or_default();
    let extra = [("robot", a.robot.clone()), ("recorded_by", "rig record".to_owned())];
    let mut meta = crate::run::run_dir::run_metadata(&a.scenario, &kind, &extra)?;
    if a.controller.is_none() {
        meta.remove("controller");
    }
    let mut sink = McapSink::create(&a.out, meta)?;
    eprintln!("rig: recording {} into {} (Ctrl-C to stop)", keys.all(), a.out.display());
    let stop = rig_node::shutdown_signal();
    tokio::pin!(stop);
    let mut rejected = Rejected::default();
    let mut write = |s: zenoh::sample::Sample| -> anyhow::Result<()> {
        let sample = Sample::from_wire(s.key_expr().as_str(), s.payload().to_bytes().into_owned());
        rejected.count(&sample);
        sink.write(sample)
    };
    loop {
        let s = tokio::select! {
            _ = &mut stop => {
                // What arrived before the signal is recorded too: a recorder behind
                // the run (a loaded host) still has the run's last samples queued, and
                // more waiting on the full queue. Drained until 200 ms pass without
                // one, for at most 2 s (a run still going is cut there).
                let until = tokio::time::Instant::now() + Duration::from_secs(2);
                while tokio::time::Instant::now() < until {
                    match tokio::time::timeout(Duration::from_millis(200), sub.recv_async()).await {
                        Ok(Ok(s)) => write(s)?,
                        _ => break,
                    }
                }
                break;
            }
            s = sub.recv_async() => match s { Ok(s) => s, Err(_) => break },
        };
        write(s)?;
    }
    rejected.report();
    let r = sink.finish()?;
    println!("wrote {} messages to {} ({} not recorded)", r.messages, a.out.display(), r.dropped);
    rig_node::close_session(session).await
}

pub async fn replay(a: ReplayArgs) -> anyhow::Result<()> {
    let recorded_cmd = match &a.controller_cmd {
        Some(_) => None,
        None => replay::recorded_program(&a.file)?,
    };
    let r = match (&a.controller_cmd, &recorded_cmd) {
        // A line given here runs here; the recorded one where it was recorded.
        (Some(line), _) => replay::replay_program(&a.file, a.scenario.as_deref(), line, None).await?,
        (None, Some((line, cwd))) => {
            replay::replay_program(&a.file, a.scenario.as_deref(), line, cwd.as_deref()).await?
        }
        (None, None) => replay::replay(&a.file, a.scenario.as_deref())?,
    };
    if a.json.json {
        let m = r.first_mismatch.as_ref().map(|m| {
            serde_json::json!({ "step": m.step, "t_s": m.t_s, "field": m.field, "recorded": m.recorded, "replayed": m.replayed })
        });
        print_json(&serde_json::json!({
            "controller": r.controller,
            "states": r.states,
            "compared": r.compared,
            "unreceived": r.unreceived,
            "identical": m.is_none() && r.compared > 0,
            "first_mismatch": m,
        }))?;
    }
    match r.first_mismatch {
        None if r.compared > 0 && a.json.json => Ok(()),
        None if r.compared > 0 => {
            let (n, c, k) = (r.states, r.controller, r.compared);
            print!("replayed {n} states through the {c} controller: all {k} commands identical");
            match r.unreceived {
                0 => println!(),
                u => println!(" ({u} recorded states never reached the controller and were not replayed)"),
            }
            Ok(())
        }
        None => bail!("{} holds no state with a recorded command to compare", a.file.display()),
        Some(m) => bail!(
            "first mismatch at step {} (t = {} s): {} recorded {}, replayed {} ({} commands matched before it)",
            m.step,
            m.t_s,
            m.field,
            m.recorded,
            m.replayed,
            r.compared - 1
        ),
    }
}

pub fn report(a: ReportArgs) -> anyhow::Result<()> {
    for f in report::report(&a.dirs, &a.out)? {
        println!("wrote {}", f.display());
    }
    Ok(())
}

pub fn sweep_delay(a: SweepDelayArgs) -> anyhow::Result<()> {
    let table = crate::batch::sweep::sweep(&a.scenario, a.controller, &a.rates_hz, &a.delays_ms, &a.out)?;
    print!("{table}");
    println!("wrote {}/table.md (and the scenario of every run)", a.out.display());
    Ok(())
}

pub fn sweep(a: SweepArgs) -> anyhow::Result<()> {
    if let Some(crate::cli::SweepCmd::Merge { out, dirs }) = &a.merge {
        let results = crate::batch::matrix::merge_shards(out, dirs)?;
        let tracked = results.iter().filter(|r| r.outcome == crate::run::verdict::Outcome::Tracked).count();
        println!(
            "rig: sweep merge: {} shards, {} cells: {tracked} tracked, {} not",
            dirs.len(),
            results.len(),
            results.len() - tracked
        );
        println!("wrote {0}/results.csv, {0}/summary.md, {0}/verdict.png, {0}/rms.png (and .svg)", out.display());
        return Ok(());
    }
    let file = a.file.clone().ok_or_else(|| anyhow!("rig sweep: no sweep file given"))?;
    let file = shipped_or_given(&file);
    let sweep = crate::batch::matrix::Sweep::load_with(&file, a.plant_cmd.as_deref())?;
    let stem = file.file_stem().map_or("sweep".into(), |s| s.to_string_lossy().into_owned());
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("runs/sweep").join(stem));
    let cells = sweep.cells().iter().filter(|c| a.shard.is_none_or(|s| s.holds(c.index))).count();
    let jobs = match a.jobs {
        0 => std::thread::available_parallelism().map_or(1, usize::from),
        n => usize::from(n),
    };
    let part = a.shard.map_or(String::new(), |s| format!(" (shard {s})"));
    eprintln!("rig: sweep {}{part}: {cells} cells of {} on {jobs} threads", file.display(), sweep.scenario.display());
    if let Some((line, _)) = &sweep.plant_cmd {
        eprintln!("rig: sweep: each cell a lockstep rig sim through the plant program `{line}`");
    }
    let bar = std::sync::Mutex::new(Progress::with_unit("sweep", "cells"));
    let progress = |done: usize, total: usize| {
        if let Ok(bar) = bar.lock() {
            bar.update(done as u64, total as u64)
        }
    };
    let run = crate::batch::matrix::run_sweep(
        &sweep,
        &crate::batch::matrix::Options {
            out: &out,
            jobs,
            traces: a.traces,
            restart: a.restart,
            shard: a.shard,
            progress: &progress,
        },
    )?;
    bar.lock().map_err(|_| anyhow!("a worker panicked"))?.finish();
    let tracked = run.results.iter().filter(|r| r.outcome == crate::run::verdict::Outcome::Tracked).count();
    let ran = run.results.len() - run.resumed;
    let per_min = if run.wall_time_s > 0.0 { ran as f64 / run.wall_time_s * 60.0 } else { 0.0 };
    println!(
        "rig: sweep: {} cells ({ran} run, {} resumed) in {:.1} s ({per_min:.0} runs/min): {tracked} tracked, {} not",
        run.results.len(),
        run.resumed,
        run.wall_time_s,
        run.results.len() - tracked
    );
    println!("wrote {0}/results.csv, {0}/summary.md, {0}/verdict.png, {0}/rms.png (and .svg)", out.display());
    Ok(())
}

/// `rig start` / `rig stop`: the run control of a plant-sim on another host. Start is
/// repeated until the plant's first state arrives, Stop until its final status does.
pub async fn run_control(mut a: RunControlArgs, command: RunCommand) -> anyhow::Result<()> {
    let keys = Keys::new(&a.robot)?;
    a.zenoh.connect_timeout_s.get_or_insert(a.timeout_s);
    let session = rig_node::open_session(&a.zenoh, rig_node::Insecure::Warn).await?;
    let control: rig_node::Pub<SimControl> = rig_node::Pub::declare(&session, keys.sim_control()).await?;
    let states: rig_node::Sub<RobotState> = rig_node::Sub::declare(&session, keys.state()).await?;
    let status: rig_node::Sub<SimStatus> = rig_node::Sub::declare(&session, keys.sim_status()).await?;
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(a.timeout_s);
    let sender = SenderId { role: Role::Rig, instance: std::process::id() };
    let mut answer = None;
    let mut seq = 0;
    while answer.is_none() && tokio::time::Instant::now() < deadline {
        control.put(&SimControl { header: rig_node::monotonic_header(seq, sender), command }).await?;
        seq += 1;
        let until = (tokio::time::Instant::now() + RUN_CONTROL_REPEAT).min(deadline);
        answer = match command {
            RunCommand::Start => match tokio::time::timeout_at(until, states.recv()).await {
                Ok(Some(s)) => Some(format!(
                    "running: first state seq {} from {:?} {}",
                    s.header.seq, s.header.sender.role, s.header.sender.instance
                )),
                _ => None,
            },
            RunCommand::Stop => loop {
                match tokio::time::timeout_at(until, status.recv()).await {
                    Ok(Some(s)) if s.phase != SimPhase::Running => {
                        break Some(format!(
                            "stopped after {} of {} steps ({:?})",
                            s.steps_done, s.steps_total, s.phase
                        ));
                    }
                    Ok(Some(_)) => continue,
                    _ => break None,
                }
            },
        };
    }
    rig_node::close_session(session).await?;
    let what = match command {
        RunCommand::Start => "Start",
        RunCommand::Stop => "Stop",
    };
    let Some(answer) = answer else {
        bail!(
            "no plant answered {what} on {} within {} s (is plant-sim running with --wait-for-start on this robot's keys, reachable with this Zenoh config?)",
            keys.sim_control(),
            a.timeout_s
        );
    };
    println!("{what} sent to {}: {answer}", a.robot);
    Ok(())
}

/// `rig router`: a Zenoh session in router mode until SIGINT or SIGTERM.
pub async fn router(a: RouterArgs) -> anyhow::Result<()> {
    // Its key and every client's password are about to be in memory: closed to other
    // processes of the same user (/proc/PID/mem, ptrace), as every node is.
    rig_node::security::not_dumpable();
    let zenoh =
        rig_node::ZenohArgs { zenoh_config: Some(a.config.clone()), listen: a.listen.clone(), ..Default::default() };
    let config = rig_node::zenoh_config(&zenoh)?;
    rig_node::security::check_tls_files(&config).with_context(|| format!("in {}", a.config.display()))?;
    let mode = config.get_json("mode").unwrap_or_default();
    if mode.trim_matches('"') != "router" {
        bail!("{}: mode is {mode}, a router's config says mode: \"router\"", a.config.display());
    }
    let why = rig_node::security::insecurities(&config);
    if !why.is_empty() {
        tracing::warn!(config = %a.config.display(), "insecure router config ({}): anyone who reaches it can put on every key", why.join("; "));
    }
    let listening = config.get_json("listen/endpoints").unwrap_or_default();
    let session = zenoh::open(config).await.map_err(|e| anyhow!("opening the router ({}): {e}", a.config.display()))?;
    println!("router {} listening on {listening} ({})", session.zid(), a.config.display());
    let stop = rig_node::shutdown_signal();
    tokio::pin!(stop);
    let every = Duration::from_secs_f64(a.stats_every_s);
    loop {
        tokio::select! {
            _ = &mut stop => break,
            _ = tokio::time::sleep(every), if a.stats_every_s > 0.0 => println!("{}", router_stats(&session).await),
        }
    }
    println!("router stopped");
    rig_node::close_session(session).await
}

/// The robots and nodes alive through a router, and its peers and routers.
async fn router_stats(session: &zenoh::Session) -> String {
    let mut nodes = 0usize;
    let mut robots = std::collections::BTreeSet::new();
    if let Ok(replies) = session.liveliness().get(Keys::any_alive()).timeout(Duration::from_millis(500)).await {
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(token) = reply.result() {
                nodes += 1;
                if let Some(robot) = token.key_expr().as_str().split('/').nth(2) {
                    robots.insert(robot.to_owned());
                }
            }
        }
    }
    let peers = session.info().peers_zid().await.count();
    let routers = session.info().routers_zid().await.count();
    format!("router: {} robots, {nodes} nodes alive; {peers} peers, {routers} routers linked", robots.len())
}

/// The node binaries whose man pages `rig man` collects (each prints its own with `--man`).
pub const NODE_BINARIES: [&str; 5] = ["controller", "plant-sim", "can-bridge", "virtual-drive", "ros2-bridge"];

/// The EXIT STATUS section of every man page of `rig` (roff).
const MAN_EXIT_STATUS: &str = ".SH \"EXIT STATUS\"\n\
A run's is its verdict's:\n.TP\n0\ntracked (also: the command did what it was asked)\n\
.TP\n1\nan error (a bad config names the file, key and allowed range)\n\
.TP\n2\na usage error of the command line\n\
.TP\n3\ndiverged: non-finite or out-of-bounds commands or states\n\
.TP\n4\nincomplete: the run did not reach its end (the reason names why)\n\
.TP\n5\noff_track: bounded, but outside the scenario's [verdict] tolerances\n";

/// The ENVIRONMENT section of every man page of `rig` (roff).
const MAN_ENVIRONMENT: &str = ".SH ENVIRONMENT\n\
.TP\nRIG_BIN_DIR\nwhere the node binaries are (default: next to rig)\n\
.TP\nRIG_CONFIG_DIR\nsearched first for scenarios and configs, then /etc/rig, then ./deploy\n\
.TP\nRUST_LOG\nlog filter (tracing's env-filter syntax), e.g. info or rig=debug\n\
.TP\nRIG_ZENOH_CONFIG, RIG_ROBOT, RIG_SCENARIO, RIG_CONTROL_PERIOD_S, RIG_LOCKSTEP\n\
given by the rig to a controller program of the user's own (--controller-cmd)\n";

/// Makes this process end quietly on a closed stdout (SIGPIPE's default action), for
/// the commands that only print (`rig man`, `rig completions`: `rig man | head -1`).
/// Not for the others: they hold sockets.
pub fn quiet_on_closed_stdout() {
    // SAFETY: signal(2) with a valid signal and SIG_DFL.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
}

/// `rig man`: the man pages of `rig` and of each of its commands (and of theirs: rig-sweep-merge)
/// into `out`, and those of the node binaries next to rig (or in `$RIG_BIN_DIR`),
/// each asked with `--man`. Every page a page names is written.
pub fn man(out: &Path) -> anyhow::Result<()> {
    quiet_on_closed_stdout();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // The pages do not list `help` (its own --help says it all).
    let mut rig = <crate::cli::Cli as clap::CommandFactory>::command().disable_help_subcommand(true);
    rig.build();
    fn pages(cmd: &clap::Command, name: &str, bin: &str, out: &mut Vec<(String, clap::Command)>) {
        let page = cmd.clone().display_name(name.to_owned()).bin_name(bin.to_owned());
        out.push((name.to_owned(), page));
        for sub in cmd.get_subcommands().filter(|s| !s.is_hide_set()) {
            let sub = sub.clone().disable_help_subcommand(true);
            pages(&sub, &format!("{name}-{}", sub.get_name()), &format!("{bin} {}", sub.get_name()), out);
        }
    }
    let mut all = Vec::new();
    pages(&rig, "rig", "rig", &mut all);
    for (name, cmd) in all {
        let path = out.join(format!("{name}.1"));
        let mut bytes = Vec::new();
        clap_mangen::Man::new(cmd).title(name.to_uppercase()).render(&mut bytes)?;
        bytes.extend_from_slice(MAN_EXIT_STATUS.as_bytes());
        bytes.extend_from_slice(MAN_ENVIRONMENT.as_bytes());
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    let dir = procs::bin_dir(None)?;
    for name in NODE_BINARIES {
        let bin = procs::binary(&dir, name)?;
        let page = std::process::Command::new(&bin)
            .arg("--man")
            .stdin(std::process::Stdio::null())
            .output()
            .with_context(|| format!("running {} --man", bin.display()))?;
        if !page.status.success() || !String::from_utf8_lossy(&page.stdout).contains(".TH ") {
            bail!(
                "{} --man gave no man page ({}): {}",
                bin.display(),
                page.status,
                String::from_utf8_lossy(&page.stderr)
            );
        }
        let path = out.join(format!("{name}.1"));
        std::fs::write(&path, page.stdout).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
