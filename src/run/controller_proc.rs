//! Which program is a run's controller: one of the built-in laws (the rig's
//! `controller` binary) or any program of the user's own (`--controller-cmd`), given
//! the run through its environment (docs/src/controller.md).

use anyhow::Context;
use proto::ControllerKind;
use std::path::Path;

/// The environment a controller program gets (proto/WIRE.md, "A controller of your
/// own"): a Zenoh config file holding the run's controller identity and the endpoints
/// to connect to, the robot name, the checked scenario file, the control period, and
/// whether each state is to be answered in lockstep.
pub const ENV_ZENOH_CONFIG: &str = "RIG_ZENOH_CONFIG";
pub const ENV_ROBOT: &str = "RIG_ROBOT";
pub const ENV_SCENARIO: &str = "RIG_SCENARIO";
pub const ENV_CONTROL_PERIOD_S: &str = "RIG_CONTROL_PERIOD_S";
pub const ENV_LOCKSTEP: &str = "RIG_LOCKSTEP";

/// A run's controller.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Controller {
    /// A built-in law, run by the rig's `controller` binary.
    Builtin(ControllerKind),
    /// A command line, run with `sh -c`; it is the controller process.
    Program(String),
    /// A ROS 2 node's `cmd_vel`, through `ros2-bridge --as-controller` connected to
    /// the ROS 2 side at these endpoints (rmw_zenoh's router by default).
    Ros2 { ros_connect: Vec<String> },
}

/// What `--controller` names: a built-in law, or `ros2`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerChoice {
    Builtin(ControllerKind),
    Ros2,
}

/// The parser of `--controller`: the built-in kinds' names and `ros2`.
pub fn choice_parser() -> impl clap::builder::TypedValueParser<Value = ControllerChoice> {
    use clap::builder::TypedValueParser;
    let names: Vec<&str> = ControllerKind::ALL.iter().map(|k| k.name()).chain(["ros2"]).collect();
    clap::builder::PossibleValuesParser::new(names).map(|name| match ControllerKind::from_name(&name) {
        Some(k) => ControllerChoice::Builtin(k),
        None => ControllerChoice::Ros2,
    })
}

impl Controller {
    /// From `--controller KIND` or `--controller-cmd 'PROGRAM ARGS…'` (clap makes
    /// them exclusive and requires one).
    pub fn from_args(kind: Option<ControllerKind>, cmd: Option<&str>) -> anyhow::Result<Self> {
        Self::from_choice(kind.map(ControllerChoice::Builtin), cmd, &[])
    }

    /// From `--controller KIND|ros2` (with `--ros-connect`) or `--controller-cmd`.
    pub fn from_choice(
        choice: Option<ControllerChoice>,
        cmd: Option<&str>,
        ros_connect: &[String],
    ) -> anyhow::Result<Self> {
        match (choice, cmd) {
            (Some(ControllerChoice::Builtin(k)), None) => Ok(Self::Builtin(k)),
            (Some(ControllerChoice::Ros2), None) => Ok(Self::Ros2 { ros_connect: ros_connect.to_vec() }),
            (None, Some(c)) if !c.trim().is_empty() => Ok(Self::Program(c.to_owned())),
            (None, Some(_)) => anyhow::bail!("--controller-cmd is empty: give the command line of the controller"),
            _ => anyhow::bail!("give --controller KIND or --controller-cmd 'PROGRAM ARGS…'"),
        }
    }

    /// Its name in summaries, tables and the recording's metadata: the kind, or
    /// `program`.
    pub fn name(&self) -> &str {
        match self {
            Self::Builtin(k) => k.name(),
            Self::Program(_) => "program",
            Self::Ros2 { .. } => "ros2",
        }
    }

    /// The built-in kind, if it is one.
    pub fn kind(&self) -> Option<ControllerKind> {
        match self {
            Self::Builtin(k) => Some(*k),
            Self::Program(_) | Self::Ros2 { .. } => None,
        }
    }

    /// The kind whose checked configuration gives the reference the rig judges by:
    /// the scenario's `[reference]` (and `controller.p_offset_m`) is the same for every
    /// kind, and the Kanayama one needs no other file.
    pub fn reference_kind(&self) -> ControllerKind {
        self.kind().unwrap_or(ControllerKind::Kanayama)
    }

    /// What the summary names as the controller's executable: the built-in
    /// `controller` or `ros2-bridge` in `bin_dir`, or the program's command line.
    pub fn binary(&self, bin_dir: &Path) -> std::path::PathBuf {
        match self {
            Self::Builtin(_) => bin_dir.join("controller"),
            Self::Program(line) => line.into(),
            Self::Ros2 { .. } => bin_dir.join("ros2-bridge"),
        }
    }

    /// Checks the scenario's controller half for this controller (for a program: its
    /// reference and timing).
    pub fn check_scenario(&self, scenario: &Path) -> anyhow::Result<controller::ControllerConfig> {
        Ok(rig_node::config::controller(scenario, self.reference_kind())?)
    }
}

/// Writes the Zenoh config of a program of the user's own into the run's identity set
/// `ids`: identity `id` (the controller, or the plant), listening on `listen` and
/// connecting to `connect`, with that identity's private key written as the file the
/// config names (the only key of the run that is a file: [`IdentitySet::write_key_file`]).
///
/// [`IdentitySet::write_key_file`]: rig_node::security::IdentitySet::write_key_file
pub fn program_zenoh_config(
    ids: &rig_node::security::IdentitySet,
    id: proto::keys::Identity,
    listen: u16,
    connect: &[u16],
) -> anyhow::Result<std::path::PathBuf> {
    use crate::run::procs::endpoint;
    ids.write_key_file(id)?;
    let connect: Vec<String> = connect.iter().map(|&p| endpoint(p)).collect();
    let stem = Path::new(id.name());
    let text = rig_node::security::zenoh_config_text(
        ids.dir(),
        stem,
        Some(&ids.robots()[0]),
        ids.robots(),
        &[endpoint(listen)],
        &connect,
    );
    let config = ids.dir().join(format!("{}-program.json5", id.name()));
    std::fs::write(&config, text).with_context(|| format!("writing {}", config.display()))?;
    Ok(config)
}

/// The environment of a controller or plant program (the names above).
pub fn program_env(
    zenoh_config: &Path,
    robot: &str,
    scenario: &Path,
    period_s: f64,
    lockstep: bool,
) -> [(&'static str, String); 5] {
    [
        (ENV_ZENOH_CONFIG, zenoh_config.display().to_string()),
        (ENV_ROBOT, robot.to_owned()),
        (ENV_SCENARIO, scenario.display().to_string()),
        (ENV_CONTROL_PERIOD_S, rig_node::shortest(period_s)),
        (ENV_LOCKSTEP, if lockstep { "1" } else { "0" }.to_owned()),
    ]
}

impl std::fmt::Display for Controller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Builtin(k) => write!(f, "{k}"),
            Self::Program(c) => write!(f, "`{c}`"),
            Self::Ros2 { ros_connect } => write!(f, "ros2 (cmd_vel from {})", ros_connect.join(", ")),
        }
    }
}
