//! `rig`: the launcher of the wheel-robot HIL rig.
//!
//! `rig sim` runs plant-sim and a controller as separate processes talking over
//! Zenoh (peer mode on loopback), records the run and writes DIR/trace.csv and
//! DIR/summary.json; `rig compare` does it for the conventional and the fuzzy
//! controller and prints them side by side.

use anyhow::{bail, Context};
use clap::{Parser, Subcommand, ValueEnum};
use plant_sim::PlantConfig;
use proto::ControllerKind;
use rig::summary::{self, RunInfo, Summary};
use rig::{run, trace};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Kind {
    Conventional,
    Fuzzy,
    Kanayama,
}

impl From<Kind> for ControllerKind {
    fn from(k: Kind) -> Self {
        match k {
            Kind::Conventional => ControllerKind::Conventional,
            Kind::Fuzzy => ControllerKind::Fuzzy,
            Kind::Kanayama => ControllerKind::Kanayama,
        }
    }
}

#[derive(Debug, Clone, clap::Args)]
struct RunArgs {
    /// Scenario file (the paper scenario by default).
    #[arg(long, default_value = "deploy/scenarios/paper.toml")]
    scenario: PathBuf,
    /// Run against the wall clock instead of lockstep.
    #[arg(long)]
    realtime: bool,
    /// Step plant and controller in this process instead of over Zenoh (lockstep only).
    #[arg(long, conflicts_with = "realtime")]
    in_process: bool,
    /// Robot name in the key expressions.
    #[arg(long, default_value = "wheelbot")]
    robot: String,
    /// Directory holding the plant-sim and controller binaries (default: next to rig).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Give up when a run takes longer than this.
    #[arg(long, default_value_t = 600.0)]
    timeout_s: f64,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run one controller against plant-sim; write DIR/trace.csv and DIR/summary.json.
    Sim {
        #[arg(long, value_enum)]
        controller: Kind,
        #[arg(long, default_value = "runs/sim")]
        out: PathBuf,
        #[command(flatten)]
        run: RunArgs,
    },
    /// Run the controller against can-bridge and motor drives on a CAN interface, in
    /// real time (or, with emulated drives, in lockstep); write DIR/trace.csv and
    /// DIR/summary.json as `rig sim` does.
    Hil {
        #[arg(long, value_enum)]
        controller: Kind,
        /// CAN interface of both wheels (e.g. can0, vcan0).
        #[arg(long)]
        can: String,
        /// Start emulated ODrive axes on the interface (the bench); without it real
        /// drives are expected there.
        #[arg(long)]
        virtual_drives: bool,
        /// Step the emulated drives in lockstep (one control period per command, in
        /// virtual time): a deterministic run through the real CAN path, bridge and
        /// controller, however slow the machine.
        #[arg(long, requires = "virtual_drives")]
        lockstep: bool,
        /// can-bridge configuration (default: deploy/can/bench.toml, with --lockstep
        /// deploy/can/bench-lockstep.toml).
        #[arg(long)]
        bridge_config: Option<PathBuf>,
        /// Scenario file (the paper scenario at 50 Hz by default).
        #[arg(long, default_value = "deploy/scenarios/paper-hil.toml")]
        scenario: PathBuf,
        #[arg(long, default_value = "runs/hil")]
        out: PathBuf,
        #[arg(long, default_value = "wheelbot")]
        robot: String,
        #[arg(long)]
        bin_dir: Option<PathBuf>,
        #[arg(long, default_value_t = 600.0)]
        timeout_s: f64,
    },
    /// Engage (or with --release, release) the e-stop of a running robot: every
    /// can-bridge on its keys stops all wheels at once. Releasing clears the drives'
    /// latched errors; driving resumes on fresh commands.
    Estop {
        #[arg(long)]
        release: bool,
        #[arg(long, default_value = "wheelbot")]
        robot: String,
        #[command(flatten)]
        zenoh: rig_node::ZenohArgs,
    },
    /// Record every message of a running rig's key space into an MCAP file, until
    /// Ctrl-C (the file is finished and valid then).
    Record {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "wheelbot")]
        robot: String,
        #[command(flatten)]
        zenoh: rig_node::ZenohArgs,
    },
    /// Feed the robot states of a recording (DIR/run.mcap) to the controller and check
    /// that it reproduces the recorded wheel commands bit for bit.
    Replay {
        file: PathBuf,
        /// Configure the controller from this scenario instead of the recorded one.
        #[arg(long)]
        scenario: Option<PathBuf>,
    },
    /// Draw the paper's figures (Fig. 2–5, PNG and SVG) and a summary table from
    /// recorded runs, side by side: `rig report runs/compare/conventional runs/compare/fuzzy`.
    Report {
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        #[arg(long, default_value = "runs/report")]
        out: PathBuf,
    },
    /// Run the conventional and the fuzzy controller and print them side by side
    /// (DIR/conventional/, DIR/fuzzy/).
    Compare {
        #[arg(long, default_value = "runs/compare")]
        out: PathBuf,
        #[command(flatten)]
        run: RunArgs,
    },
}

/// Launcher of the wheel-robot HIL rig.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

fn main() -> std::process::ExitCode {
    // The launcher's own Zenoh session reports benign teardown races of the nodes it
    // stops at error level; its real failures come back as errors of the calls.
    rig_node::init_tracing_with("info,zenoh=off");
    let cli = Cli::parse();
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().expect("starting the tokio runtime");
    match runtime.block_on(dispatch(cli)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("rig: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Progress of a long run: a bar on a terminal, a plain line every 2 s otherwise.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    name: String,
    last_print: std::cell::Cell<Instant>,
}

impl Progress {
    fn new(name: &str) -> Self {
        use std::io::IsTerminal;
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = indicatif::ProgressBar::new(0);
            b.set_style(
                indicatif::ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} steps {elapsed}")
                    .expect("a valid template")
                    .progress_chars("=> "),
            );
            b.set_prefix(format!("rig: {name}"));
            b
        });
        Self { bar, name: name.to_owned(), last_print: std::cell::Cell::new(Instant::now()) }
    }

    fn update(&self, done: u64, total: u64) {
        match &self.bar {
            Some(b) => {
                b.set_length(total);
                b.set_position(done);
            }
            None if self.last_print.get().elapsed() > Duration::from_secs(2) => {
                eprintln!("rig: {}: step {done}/{total}", self.name);
                self.last_print.set(Instant::now());
            }
            None => {}
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

async fn dispatch(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Sim { controller, out, run } => {
            let s = sim(controller.into(), &out, &run).await?;
            print!("{}", summary::table(&[&s]));
            println!("wrote {0}/trace.csv, {0}/summary.json and {0}/run.mcap", out.display());
        }
        Cmd::Hil {
            controller,
            can,
            virtual_drives,
            lockstep,
            bridge_config,
            scenario,
            out,
            robot,
            bin_dir,
            timeout_s,
        } => {
            let kind: ControllerKind = controller.into();
            let bridge_config = bridge_config.unwrap_or_else(|| {
                PathBuf::from(if lockstep { "deploy/can/bench-lockstep.toml" } else { "deploy/can/bench.toml" })
            });
            let clock = if lockstep { "lockstep" } else { "realtime" };
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let plant = rig_node::config::plant(&scenario)?;
            let bridge = rig_node::config::bridge(&bridge_config)?;
            let name = run::kind_name(kind);
            eprintln!(
                "rig: {name}: HIL on {can}{} with {}, {} for {:.1} s",
                match (virtual_drives, lockstep) {
                    (true, true) => " (emulated drives, lockstep)",
                    (true, false) => " (emulated drives)",
                    _ => "",
                },
                bridge_config.display(),
                scenario.display(),
                plant.timing.steps as f64 * plant.timing.control_period_s()
            );
            let bin_dir = run::bin_dir(bin_dir.as_deref())?;
            let started = Instant::now();
            let bar = Progress::new(name);
            let progress = |done: u64, total: u64| bar.update(done, total);
            let bridge_text = std::fs::read_to_string(&bridge_config)
                .with_context(|| format!("reading {}", bridge_config.display()))?;
            let meta = rig::record::run_metadata(
                &scenario,
                name,
                &[
                    ("clock", clock.into()),
                    ("transport", format!("can:{can}")),
                    ("robot", robot.clone()),
                    ("bridge_config", bridge_text),
                ],
            )?;
            let mut sink = rig::record::McapSink::create_deferred(&out.join("run.mcap"), meta)?;
            let rec = run::hil(run::HilLaunch {
                scenario: &scenario,
                bridge_config: &bridge_config,
                bridge: &bridge,
                can: &can,
                virtual_drives,
                lockstep,
                kind,
                robot: &robot,
                bin_dir: bin_dir.clone(),
                log_dir: &out,
                timeout: Duration::from_secs_f64(timeout_s),
                progress: &progress,
                sink: Some(&mut sink),
            })
            .await?;
            bar.finish();
            sink.finish()?;
            let info = Written {
                kind,
                scenario: &scenario,
                clock,
                transport: &format!("can:{can}"),
                plant: &plant,
                controller_binary: bin_dir.join("controller"),
            };
            let s = write_run(&out, &rec, started.elapsed().as_secs_f64(), &info, lockstep)?;
            print!("{}", summary::table(&[&s]));
            println!("wrote {0}/trace.csv, {0}/summary.json and {0}/run.mcap", out.display());
        }
        Cmd::Estop { release, robot, zenoh } => {
            let keys = proto::keys::Keys::new(&robot)?;
            let session = rig_node::open_session(&zenoh).await?;
            let estop: rig_node::Pub<proto::EStop> = rig_node::Pub::declare(&session, keys.estop()).await?;
            // Repeated for a second: peers may still be discovering this session.
            for seq in 0..10 {
                let header = proto::Header {
                    seq,
                    stamp_ns: rig_node::monotonic_ns(),
                    clock: proto::ClockKind::Monotonic,
                    sender: proto::SenderId { role: proto::Role::Tool, instance: std::process::id() },
                };
                estop.put(&proto::EStop { header, engaged: !release }).await?;
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            println!("e-stop {} on {}", if release { "released" } else { "engaged" }, keys.estop());
            session.close().await.map_err(|e| anyhow::anyhow!("closing session: {e}"))?;
        }
        Cmd::Record { out, robot, zenoh } => {
            let keys = proto::keys::Keys::new(&robot)?;
            let session = rig_node::open_session(&zenoh).await?;
            let sub = session
                .declare_subscriber(keys.all())
                .with(zenoh::handlers::FifoChannel::new(1 << 20))
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to {}: {e}", keys.all()))?;
            let meta = [("robot".to_owned(), robot.clone()), ("recorded_by".to_owned(), "rig record".to_owned())]
                .into_iter()
                .collect();
            let mut sink = rig::record::McapSink::create(&out, meta)?;
            eprintln!("rig: recording {} into {} (Ctrl-C to stop)", keys.all(), out.display());
            let stop = rig_node::shutdown_signal();
            tokio::pin!(stop);
            loop {
                tokio::select! {
                    _ = &mut stop => break,
                    s = sub.recv_async() => match s {
                        Ok(s) => sink.write_sample(s.key_expr().as_str(), &s.payload().to_bytes())?,
                        Err(_) => break,
                    },
                }
            }
            let n = sink.finish()?;
            println!("wrote {n} messages to {}", out.display());
            session.close().await.map_err(|e| anyhow::anyhow!("closing session: {e}"))?;
        }
        Cmd::Replay { file, scenario } => {
            let r = rig::replay::replay(&file, scenario.as_deref())?;
            match r.first_mismatch {
                None if r.compared > 0 => println!(
                    "replayed {} states through the {} controller: all {} commands identical",
                    r.states, r.controller, r.compared
                ),
                None => bail!("{} holds no state with a recorded command to compare", file.display()),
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
        Cmd::Report { dirs, out } => {
            for f in rig::report::report(&dirs, &out)? {
                println!("wrote {}", f.display());
            }
        }
        Cmd::Compare { out, run } => {
            let conv = sim(ControllerKind::Conventional, &out.join("conventional"), &run).await?;
            let fuzzy = sim(ControllerKind::Fuzzy, &out.join("fuzzy"), &run).await?;
            print!("{}", summary::table(&[&conv, &fuzzy]));
            println!("wrote {}/{{conventional,fuzzy}}/{{trace.csv,summary.json,run.mcap}}", out.display());
        }
    }
    Ok(())
}

async fn sim(kind: ControllerKind, out: &Path, args: &RunArgs) -> anyhow::Result<Summary> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // Check both halves of the scenario here, so a bad file is reported once, clearly.
    let plant = rig_node::config::plant(&args.scenario)?;
    rig_node::config::controller(&args.scenario, kind)?;
    let name = run::kind_name(kind);
    eprintln!(
        "rig: {name}: {} steps of {}{}",
        plant.timing.steps,
        args.scenario.display(),
        if args.realtime { " in real time" } else { "" }
    );
    let started = Instant::now();
    let clock = if args.realtime { "realtime" } else { "lockstep" };
    let meta = rig::record::run_metadata(
        &args.scenario,
        name,
        &[
            ("clock", clock.into()),
            ("transport", if args.in_process { "in-process".into() } else { "zenoh".into() }),
            ("robot", args.robot.clone()),
        ],
    )?;
    let mut sink = rig::record::McapSink::create_deferred(&out.join("run.mcap"), meta)?;
    let rec = if args.in_process {
        run::in_process(&args.scenario, kind, Some(&mut sink))?
    } else {
        let bar = Progress::new(name);
        let progress = |done: u64, total: u64| bar.update(done, total);
        let rec = run::multi_process(run::Launch {
            scenario: &args.scenario,
            kind,
            realtime: args.realtime,
            robot: &args.robot,
            bin_dir: run::bin_dir(args.bin_dir.as_deref())?,
            log_dir: out,
            timeout: Duration::from_secs_f64(args.timeout_s),
            progress: &progress,
            sink: Some(&mut sink),
        })
        .await;
        bar.finish();
        rec?
    };
    sink.finish()?;
    let bin = match args.in_process {
        true => std::env::current_exe()?,
        false => run::bin_dir(args.bin_dir.as_deref())?.join("controller"),
    };
    let info = Written {
        kind,
        scenario: &args.scenario,
        clock: if args.realtime { "realtime" } else { "lockstep" },
        transport: if args.in_process { "in-process" } else { "zenoh" },
        plant: &plant,
        controller_binary: bin,
    };
    write_run(out, &rec, started.elapsed().as_secs_f64(), &info, !args.realtime)
}

/// What a run's summary says about it besides its rows.
struct Written<'a> {
    kind: ControllerKind,
    scenario: &'a Path,
    clock: &'a str,
    transport: &'a str,
    plant: &'a PlantConfig,
    controller_binary: PathBuf,
}

/// Writes DIR/trace.csv and DIR/summary.json of a recorded run. `complete`: every
/// step must be there (lockstep).
fn write_run(
    out: &Path,
    rec: &trace::Recorder,
    wall_time_s: f64,
    w: &Written<'_>,
    complete: bool,
) -> anyhow::Result<Summary> {
    let (rows, gaps) = rec.rows();
    if rows.is_empty() {
        bail!("the run recorded no complete step");
    }
    let steps = w.plant.timing.steps;
    if complete && (gaps.unanswered_states > 0 || rows.len() as u64 != steps) {
        bail!("lockstep run is incomplete: {} of {steps} steps recorded ({gaps:?})", rows.len());
    }
    let trace_path = out.join("trace.csv");
    std::fs::write(&trace_path, trace::to_csv(&rows)).with_context(|| format!("writing {}", trace_path.display()))?;
    let g = w.plant.plant.geometry;
    let summary = summary::summarize(
        &rows,
        RunInfo {
            controller: run::kind_name(w.kind),
            scenario: &w.scenario.display().to_string(),
            clock: w.clock,
            transport: w.transport,
            beta_true: [1.0 / g.wheel_radius_m, g.half_track_m / g.wheel_radius_m],
            wall_time_s,
            status: rec.status,
            gaps,
            controller_binary: Some(w.controller_binary.display().to_string()),
        },
    );
    let json_path = out.join("summary.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| format!("writing {}", json_path.display()))?;
    Ok(summary)
}
