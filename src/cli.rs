//! The `rig` command line: one struct of arguments per command.

use proto::ControllerKind;
use std::path::PathBuf;

/// Launcher of the wheel-robot HIL rig.
#[derive(Debug, clap::Parser)]
#[command(version, arg_required_else_help = true)]
pub struct Cli {
    /// Print the shell completion script for SHELL (bash, zsh, fish, elvish,
    /// powershell) and exit: `rig completions SHELL`, as the node binaries take it.
    #[arg(long, value_name = "SHELL", exclusive = true)]
    pub completions: Option<clap_complete::Shell>,
    #[command(subcommand)]
    pub cmd: Option<Cmd>,
}

#[derive(Debug, clap::Subcommand)]
pub enum Cmd {
    /// Run one controller against plant-sim; write DIR/trace.csv and DIR/summary.json.
    Sim(SimArgs),
    /// Run the controller against can-bridge and motor drives on a CAN interface, in
    /// real time (or, with emulated drives, in lockstep); write DIR/trace.csv and
    /// DIR/summary.json as `rig sim` does.
    Hil(HilArgs),
    /// Engage (or with --release, release) the e-stop of a running robot: every
    /// can-bridge on its keys stops all wheels at once. Releasing clears the drives'
    /// latched errors; driving resumes on fresh commands.
    Estop(EstopArgs),
    /// Record every message of a running rig's key space into an MCAP file, until
    /// Ctrl-C (the file is finished and valid then).
    Record(RecordArgs),
    /// Feed the robot states of a recording (DIR/run.mcap) to the controller and check
    /// that it reproduces the recorded wheel commands bit for bit.
    Replay(ReplayArgs),
    /// Draw the paper's figures (Fig. 2–5, PNG and SVG) and a summary table from
    /// recorded runs, side by side: `rig report runs/compare/conventional runs/compare/fuzzy`.
    Report(ReportArgs),
    /// Run the conventional and the fuzzy controller and print them side by side
    /// (DIR/conventional/, DIR/fuzzy/).
    Compare(CompareArgs),
    /// Tabulate the tracking error against actuation delay, with and without the
    /// controller's delay compensation (horizon = delay), at several control rates, in
    /// process and in lockstep; print the markdown table and write DIR/table.md.
    SweepDelay(SweepDelayArgs),
    /// The robustness matrix: every combination of a sweep file's axes (plant errors,
    /// delay, noise, limits, reference, controller, compensation, seeds), in process and
    /// in lockstep on every core; DIR/results.csv, DIR/summary.md and heatmaps. A sweep
    /// that was stopped resumes where it was.
    Sweep(SweepArgs),
    /// Make a CA, one certificate per identity (controller, plant, rig, operator,
    /// observer, router, teleop) and a Zenoh config per identity (QUIC with mutual certificates
    /// and the rig's access control) into DIR, for a deployment on a robot and bench PCs;
    /// with several --robot, each robot's own identities (a fleet).
    Certs(CertsArgs),
    /// Rewrite a recording whose writer was killed (no summary section, a half-written
    /// last chunk) as a complete MCAP file: every message up to the last whole chunk.
    /// The file is rewritten in place, the cut original kept as FILE.cut (FILE.cut.N
    /// when that exists). A file that is no MCAP, or already complete (unless
    /// --force), is refused and left as it is.
    Recover(RecoverArgs),
    /// Start the run of a plant-sim waiting for it (`plant-sim --wait-for-start`, e.g. on
    /// another host): repeat Start until the plant's first state is seen.
    Start(RunControlArgs),
    /// Stop a running plant-sim's run: repeat Stop until its final status is seen.
    Stop(RunControlArgs),
    /// A Zenoh router from a config file (the rig's own Zenoh, no plugins): the hub
    /// the processes of one or many robots connect to across hosts.
    Router(RouterArgs),
    /// Print the shell completion script of `rig` for SHELL (bash, zsh, fish, elvish,
    /// powershell): e.g. `rig completions bash > /etc/bash_completion.d/rig`.
    Completions { shell: clap_complete::Shell },
    /// Write the man pages of `rig` and its commands (rig.1, rig-sim.1, …) and of the node
    /// binaries next to it (controller.1, plant-sim.1, can-bridge.1, …) into DIR.
    Man {
        #[arg(long, default_value = "man")]
        out: PathBuf,
    },
}

/// `--json`: the command's result as one JSON object on stdout instead of text.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct JsonArg {
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, clap::Args)]
pub struct RunControlArgs {
    #[arg(long, default_value = proto::keys::DEFAULT_ROBOT)]
    pub robot: String,
    /// Give up (exit 1) when the plant has not answered within this many seconds.
    #[arg(long, default_value_t = 10.0, value_parser = rig_node::number_in(0.1, 3600.0))]
    pub timeout_s: f64,
    #[command(flatten)]
    pub zenoh: rig_node::ZenohArgs,
}

#[derive(Debug, Clone, clap::Args)]
pub struct RouterArgs {
    /// The router's Zenoh config (its mode must be "router").
    #[arg(long, default_value_os_t = rig_node::config::default_path("zenoh/router.json5"))]
    pub config: PathBuf,
    /// Listen on this endpoint instead of the config's (repeat for several).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Print the router's link and session counts every this many seconds (0: never).
    #[arg(long, default_value_t = 0.0, value_parser = rig_node::number_in(0.0, 3600.0))]
    pub stats_every_s: f64,
}

#[derive(Debug, Clone, clap::Args)]
pub struct RecoverArgs {
    pub file: PathBuf,
    /// Write the recovered file here instead (FILE is left as it is; OUT must not exist).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Rewrite a file that is already complete too (the original is still kept).
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Scenario file (the paper scenario by default).
    #[arg(long, default_value_os_t = rig_node::config::default_path("scenarios/paper.toml"))]
    pub scenario: PathBuf,
    /// Run against the wall clock instead of lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// Step plant and controller in this process instead of over Zenoh (lockstep only).
    #[arg(long, conflicts_with = "realtime")]
    pub in_process: bool,
    /// Simulate the loop delay measured in the run in DIR (its loop_delay.csv, e.g. of
    /// a `rig hil` run) as plant-sim's actuation delay; the scenario used is written
    /// to OUT/scenario.toml.
    #[arg(long, value_name = "DIR")]
    pub latency_from: Option<PathBuf>,
    /// With --realtime: plant-sim's tick thread's scheduling (SCHED_FIFO, CPU).
    #[command(flatten)]
    pub rt: rig_node::rt::RtArgs,
    /// Any program as the plant, in plant-sim's place: the command line is run with
    /// `sh -c` and given the run (and the plant's identity) in RIG_ZENOH_CONFIG,
    /// RIG_ROBOT, RIG_SCENARIO, RIG_CONTROL_PERIOD_S and RIG_LOCKSTEP; it publishes the
    /// states and answers the run's start (docs/src/plant.md, proto/WIRE.md "A plant of
    /// your own").
    #[arg(long, value_name = "'PROGRAM ARGS…'", conflicts_with = "in_process", value_parser = plant_cmd)]
    pub plant_cmd: Option<String>,
    #[command(flatten)]
    pub nodes: NodeArgs,
    #[command(flatten)]
    pub live: crate::record::live::LiveArgs,
}

/// `--plant-cmd`: a command line that is not empty.
fn plant_cmd(line: &str) -> Result<String, String> {
    match line.trim().is_empty() {
        true => Err("it is empty: give the command line of the plant program".to_owned()),
        false => Ok(line.to_owned()),
    }
}

/// How a run finds and names its processes.
#[derive(Debug, Clone, clap::Args)]
pub struct NodeArgs {
    /// Robot name in the key expressions.
    #[arg(long, default_value = proto::keys::DEFAULT_ROBOT)]
    pub robot: String,
    /// Directory holding the rig's other binaries (controller, plant-sim, can-bridge,
    /// virtual-drive; default: next to rig).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// A command put before every node the rig starts (plant-sim, controller,
    /// can-bridge, virtual-drive, ros2-bridge), split at spaces: `chrt -f 50`,
    /// `taskset -c 3`, `systemd-run --user --scope`, or an emulator such as
    /// `qemu-aarch64-static -L /usr/aarch64-linux-gnu`. It must exec the node (the rig
    /// knows each node by its process). Not put before a program of the user's own
    /// (`--controller-cmd`), whose line is the user's to write.
    #[arg(long, value_name = "'CMD ARGS…'", env = "RIG_NODE_WRAPPER", value_parser = node_wrapper)]
    pub node_wrapper: Option<NodeWrapper>,
    /// Give up when a run takes longer than this (seconds, 1 to 10^6).
    #[arg(long, default_value_t = 600.0, value_parser = rig_node::number_in(1.0, 1e6))]
    pub timeout_s: f64,
    /// Write the operator's and the observer's identity of this run into DIR (a new
    /// directory, mode 0700), for `rig estop` and `rig record` against the running run.
    /// Without it these keys exist nowhere. A program of the same user that can read DIR
    /// can act as the operator: keep DIR out of the controller program's reach.
    #[arg(long, value_name = "DIR")]
    pub operator_keys: Option<PathBuf>,
    /// With --operator-keys: more identities of the run to write there (names, comma
    /// separated), for the tests that act as the run's own processes.
    #[arg(long, hide = true, value_delimiter = ',', requires = "operator_keys")]
    pub export_identities: Vec<String>,
}

/// Which controller runs: a built-in law, or a program of the user's own.
#[derive(Debug, Clone, clap::Args)]
pub struct ControllerArgs {
    /// A built-in control law, or `ros2`: a ROS 2 node's cmd_vel through ros2-bridge
    /// (docs/src/controller.md).
    #[arg(long, value_parser = crate::run::controller_proc::choice_parser(), required_unless_present = "controller_cmd")]
    pub controller: Option<crate::run::controller_proc::ControllerChoice>,
    /// Any program as the controller: the command line is run with `sh -c` and given
    /// the run in RIG_ZENOH_CONFIG, RIG_ROBOT, RIG_SCENARIO, RIG_CONTROL_PERIOD_S and
    /// RIG_LOCKSTEP (docs/src/controller.md).
    #[arg(long, value_name = "'PROGRAM ARGS…'", conflicts_with = "controller")]
    pub controller_cmd: Option<String>,
    /// With `--controller ros2`: the Zenoh endpoint of the ROS 2 side (rmw_zenoh's
    /// router; repeat for several).
    #[arg(long, value_name = "ENDPOINT", default_value = "tcp/127.0.0.1:7447")]
    pub ros_connect: Vec<String>,
}

impl ControllerArgs {
    pub fn controller(&self) -> anyhow::Result<crate::run::controller_proc::Controller> {
        let cmd = self.controller_cmd.as_deref();
        crate::run::controller_proc::Controller::from_choice(self.controller, cmd, &self.ros_connect)
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct SimArgs {
    #[command(flatten)]
    pub controller: ControllerArgs,
    #[arg(long, default_value = "runs/sim")]
    pub out: PathBuf,
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Clone, clap::Args)]
pub struct HilArgs {
    #[command(flatten)]
    pub controller: ControllerArgs,
    /// CAN interface of both wheels (e.g. can0, vcan0).
    #[arg(long)]
    pub can: String,
    /// Start the emulated drives the bridge config names on the interface (ODrive
    /// axes, CiA 402 drives or a ZLAC8015D: `virtual-drive`, the bench); without it
    /// real drives are expected there.
    #[arg(long)]
    pub virtual_drives: bool,
    /// One more argument for `virtual-drive` (repeat for several), e.g.
    /// `--virtual-drive-arg=--velocity-time-constant-s=0.05`.
    #[arg(long, requires = "virtual_drives", allow_hyphen_values = true, value_name = "ARG")]
    pub virtual_drive_arg: Vec<String>,
    /// Step the emulated drives in lockstep (one control period per command, in
    /// virtual time): a deterministic run through the real CAN path, bridge and
    /// controller, however slow the machine.
    #[arg(long, requires = "virtual_drives")]
    pub lockstep: bool,
    /// can-bridge configuration (default: deploy/can/bench.toml, with --lockstep
    /// deploy/can/bench-lockstep.toml).
    #[arg(long)]
    pub bridge_config: Option<PathBuf>,
    /// Scenario file (the paper scenario at 50 Hz by default).
    #[arg(long, default_value_os_t = rig_node::config::default_path("scenarios/paper-hil.toml"))]
    pub scenario: PathBuf,
    #[arg(long, default_value = "runs/hil")]
    pub out: PathBuf,
    #[command(flatten)]
    pub nodes: NodeArgs,
    #[command(flatten)]
    pub live: crate::record::live::LiveArgs,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Clone, clap::Args)]
pub struct EstopArgs {
    #[arg(long, conflicts_with = "hold")]
    pub release: bool,
    /// Stay linked: put the operator's heartbeat (rig/v3/<robot>/estop/heartbeat) every
    /// --heartbeat-period-s, and stop the wheels on a key press (without a terminal:
    /// on each line); `r` releases the e-stop, `q` or the end of input quits. A bridge
    /// with `operator_heartbeat_s` in its config drives only while the heartbeat is
    /// heard, and engages the e-stop when it lapses (docs/src/hosts.md).
    #[arg(long)]
    pub hold: bool,
    /// With --hold: how often the heartbeat is put.
    #[arg(long, default_value_t = 0.1, value_parser = rig_node::number_in(0.01, 5.0), requires = "hold")]
    pub heartbeat_period_s: f64,
    /// Give up (exit 1) when no link to the router is up within this many seconds (a
    /// client config); a plant side then has 1 s more to confirm.
    #[arg(long, default_value_t = 2.0, value_parser = rig_node::number_in(0.1, 60.0))]
    pub timeout_s: f64,
    /// How long a plant side has to confirm, once the link is up (the request is
    /// repeated every 100 ms meanwhile); more over a slow or lossy link.
    #[arg(long, default_value_t = 1.0, value_parser = rig_node::number_in(0.1, 60.0))]
    pub confirm_s: f64,
    #[arg(long, default_value = proto::keys::DEFAULT_ROBOT)]
    pub robot: String,
    #[command(flatten)]
    pub zenoh: rig_node::ZenohArgs,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Clone, clap::Args)]
pub struct CertsArgs {
    /// Directory to create (it must not exist); keys are written with mode 0600.
    #[arg(long)]
    pub out: PathBuf,
    /// A host name or IP address the processes are reached at (repeat for each);
    /// connecting processes check it. Default: localhost and 127.0.0.1.
    #[arg(long = "host", value_name = "NAME")]
    pub hosts: Vec<String>,
    /// Days until the certificates expire.
    #[arg(long, default_value_t = 365, value_parser = clap::value_parser!(u32).range(1..=3650))]
    pub valid_days: u32,
    /// Where the files will be installed (the configs name them there), e.g.
    /// /etc/rig/certs. Default: DIR itself. With --router: where the robot's services
    /// load their files from, as systemd credentials; DIR/robot/ then holds those files
    /// (router, plant and controller, their configs naming /run/credentials/UNIT/), and
    /// the other configs name DIR (docs/src/deploy.md).
    #[arg(long, value_name = "DIR")]
    pub install_dir: Option<PathBuf>,
    /// Link the processes through one router at this endpoint (e.g.
    /// quic/robot.local:7447) instead of a peer mesh: router.json5 is the router's
    /// config (`rig router --config`), every other config a client of it.
    #[arg(long, value_name = "ENDPOINT")]
    pub router: Option<String>,
    /// With --router: the router also listens on a Unix stream socket at this absolute
    /// path, for the processes on its own host (e.g. /run/rig/router.sock): each
    /// identity gets NAME.unix.json5, a client of the socket that proves its identity
    /// with a password of its own (docs/src/security.md, "The router's Unix socket").
    #[arg(long, value_name = "PATH", requires = "router")]
    pub unix_socket: Option<PathBuf>,
    /// The robot the identities are for (repeat for a fleet: each robot gets its own
    /// controller, plant, rig, operator and teleop identities, in DIR/ROBOT/, and each
    /// puts on its own robot's keys only; the router and observer serve them all).
    /// Default: wheelbot.
    #[arg(long = "robot", value_name = "NAME")]
    pub robots: Vec<String>,
}

#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    #[arg(long)]
    pub out: PathBuf,
    /// Give up (exit 1) when no link to the router is up within this many seconds (a
    /// client config).
    #[arg(long, default_value_t = 10.0, value_parser = rig_node::number_in(0.1, 3600.0))]
    pub timeout_s: f64,
    #[arg(long, default_value = proto::keys::DEFAULT_ROBOT)]
    pub robot: String,
    /// The scenario the robot's controller runs, kept in the file so that `rig replay`
    /// can replay it.
    #[arg(long, default_value_os_t = rig_node::config::default_path("scenarios/paper.toml"))]
    pub scenario: PathBuf,
    /// The control law the robot's controller runs. Default: the one its telemetry names.
    #[arg(long, value_parser = rig_node::controller_kind_parser())]
    pub controller: Option<proto::ControllerKind>,
    #[command(flatten)]
    pub zenoh: rig_node::ZenohArgs,
}

#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    pub file: PathBuf,
    /// Replay through this program (a controller of your own, started as `rig sim
    /// --controller-cmd` starts it): each recorded state is put to it, one at a time,
    /// and its answer compared with the recorded command. Default for a recording of a
    /// program's run: the command line it recorded.
    #[arg(long, value_name = "'PROGRAM ARGS…'")]
    pub controller_cmd: Option<String>,
    /// Configure the controller from this scenario instead of the recorded one.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Clone, clap::Args)]
pub struct ReportArgs {
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    #[arg(long, default_value = "runs/report")]
    pub out: PathBuf,
}

#[derive(Debug, Clone, clap::Args)]
pub struct CompareArgs {
    #[arg(long, default_value = "runs/compare")]
    pub out: PathBuf,
    /// A program of the user's own, run beside the built-in laws (DIR/program/).
    #[arg(long, value_name = "'PROGRAM ARGS…'")]
    pub controller_cmd: Option<String>,
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub json: JsonArg,
}

#[derive(Debug, Clone, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    pub merge: Option<SweepCmd>,
    /// Sweep file (TOML; docs/src/sweeps.md), e.g. deploy/sweeps/robustness.toml.
    #[arg(required = true)]
    pub file: Option<PathBuf>,
    /// Run only shard K of N (0 ≤ K < N): the cells whose index is K modulo N, the same
    /// split on every machine; `rig sweep merge` joins the shards' DIRs.
    // A negative K (`--shard -1/3`) is this option's bad value, not another option.
    #[arg(long, value_name = "K/N", allow_hyphen_values = true)]
    pub shard: Option<crate::batch::matrix::Shard>,
    /// Output directory (default: runs/sweep/<the file's name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Worker threads (default: one per core).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u16).range(0..=1024))]
    pub jobs: u16,
    /// Keep every cell's trace as DIR/cells/NNNNN.trace.csv (what `rig sim --in-process
    /// --scenario DIR/cells/NNNNN.toml` writes as trace.csv).
    #[arg(long)]
    pub traces: bool,
    /// Discard the results of an earlier sweep in DIR instead of resuming it.
    #[arg(long)]
    pub restart: bool,
    /// Run every cell through this plant program in plant-sim's place (the file's
    /// `plant_cmd` key, overridden): each cell a lockstep `rig sim --plant-cmd`, its
    /// run kept in DIR/cells/NNNNN.run; the command line is started in the current
    /// directory.
    #[arg(long, value_name = "'PROGRAM ARGS…'", value_parser = plant_cmd)]
    pub plant_cmd: Option<String>,
}

#[derive(Debug, Clone, clap::Subcommand)]
pub enum SweepCmd {
    /// Join the shards of one sweep (`rig sweep FILE --shard K/N --out DIR`, every K of
    /// 0..N) into OUT: results.csv (the bytes the unsharded sweep writes), summary.md and
    /// the heatmaps. Shards of another sweep, missing, overlapping or unfinished ones are
    /// refused by name.
    Merge {
        /// Output directory.
        out: PathBuf,
        /// The shards' output directories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
    },
}

#[derive(Debug, Clone, clap::Args)]
pub struct SweepDelayArgs {
    #[arg(long, default_value_os_t = rig_node::config::default_path("scenarios/paper.toml"))]
    pub scenario: PathBuf,
    #[arg(long, default_value = "fuzzy", value_parser = rig_node::controller_kind_parser())]
    pub controller: ControllerKind,
    /// Control rates (1 to 100000 Hz).
    #[arg(long, value_delimiter = ',', default_value = "100,1000", value_parser = rig_node::number_in(1.0, 1e5))]
    pub rates_hz: Vec<f64>,
    /// Actuation delays (0 to 10000 ms).
    #[arg(long, value_delimiter = ',', default_value = "0,10,20,30,40,50,60,70,80,90,100", value_parser = rig_node::number_in(0.0, 1e4))]
    pub delays_ms: Vec<f64>,
    #[arg(long, default_value = "runs/delay-sweep")]
    pub out: PathBuf,
}

/// `--node-wrapper`'s command: its words, at least one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeWrapper(pub Vec<String>);

impl NodeWrapper {
    /// The words of an optional wrapper (none: empty).
    pub fn words(w: &Option<NodeWrapper>) -> &[String] {
        w.as_ref().map_or(&[], |w| &w.0[..])
    }
}

fn node_wrapper(v: &str) -> Result<NodeWrapper, String> {
    let words: Vec<String> = v.split_whitespace().map(str::to_owned).collect();
    if words.is_empty() {
        return Err("an empty wrapper: give a command, e.g. 'chrt -f 50'".to_owned());
    }
    Ok(NodeWrapper(words))
}
