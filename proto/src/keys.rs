//! Key expressions of the rig, all in one place.
//!
//! `rig/v<major>/<robot>/<topic>`: the protocol major version is part of the key, so
//! nodes of different major versions never see each other's samples.

use crate::PROTOCOL_MAJOR;

/// First segment of every key.
pub const ROOT: &str = "rig";

/// Why a robot name cannot be used in a key.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("robot name {name:?} must be 1–64 characters of a-z, 0-9, '_' or '-'")]
pub struct InvalidRobotName {
    pub name: String,
}

/// Every data topic of a robot's key space (`rig/v3/<robot>/<topic>`), one per
/// message type. The one table of the key space: keys are built with
/// [`Keys::key`] and taken apart with [`parse_key`], nowhere by hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// [`crate::RobotState`], from plant-sim or can-bridge.
    State,
    /// [`crate::WheelCommand`], from the controller.
    WheelCmd,
    /// [`crate::Reference`], from the controller.
    Reference,
    /// [`crate::ControllerTelemetry`], from the controller.
    ControllerTelemetry,
    /// [`crate::SimStatus`], from plant-sim.
    SimStatus,
    /// [`crate::SimControl`], from the run supervisor to plant-sim.
    SimControl,
    /// [`crate::DriveStatus`], from the CAN bridge.
    DriveStatus,
    /// [`crate::EStop`] engaging the e-stop, from anyone allowed to stop the robot. A
    /// release here is refused and logged by every node: releases travel on
    /// [`Topic::EStopRelease`], which only the operator may put.
    EStop,
    /// [`crate::LoopDelay`], from plant-sim or can-bridge.
    LoopDelay,
    /// [`crate::BusStatus`], from the CAN bridge.
    BusStatus,
    /// [`crate::WheelCommand`] of a person driving by hand (role `Teleop`), from the
    /// ROS 2 adapter; plant-sim and can-bridge heed it only when configured to.
    TeleopCmd,
    /// [`crate::EStop`] releasing the e-stop (`rig estop --release`): the operator's
    /// alone, so that no other identity (a process of the run, a stolen key of the
    /// robot's) can set the wheels turning again after a stop.
    EStopRelease,
    /// [`crate::EStop`] as the operator's heartbeat (`rig estop --hold`), the operator
    /// alone: `engaged` false says the operator is there (it never releases), true
    /// engages the e-stop. A bridge with `operator_heartbeat_s` drives only while it
    /// hears it.
    OperatorHeartbeat,
}

impl Topic {
    pub const ALL: [Topic; 13] = [
        Topic::State,
        Topic::WheelCmd,
        Topic::Reference,
        Topic::ControllerTelemetry,
        Topic::SimStatus,
        Topic::SimControl,
        Topic::DriveStatus,
        Topic::EStop,
        Topic::LoopDelay,
        Topic::BusStatus,
        Topic::TeleopCmd,
        Topic::EStopRelease,
        Topic::OperatorHeartbeat,
    ];

    /// The topic's part of the key, after `rig/v3/<robot>/`.
    pub const fn path(self) -> &'static str {
        match self {
            Topic::State => "state",
            Topic::WheelCmd => "cmd/wheels",
            Topic::Reference => "reference",
            Topic::ControllerTelemetry => "telemetry/controller",
            Topic::SimStatus => "sim/status",
            Topic::SimControl => "sim/control",
            Topic::DriveStatus => "drive/status",
            Topic::EStop => "estop",
            Topic::LoopDelay => "loop_delay",
            Topic::BusStatus => "drive/bus",
            Topic::TeleopCmd => "cmd/teleop",
            Topic::EStopRelease => "estop/release",
            Topic::OperatorHeartbeat => "estop/heartbeat",
        }
    }

    /// The topic whose [`Topic::path`] is `path`.
    pub fn from_path(path: &str) -> Option<Topic> {
        Self::ALL.into_iter().find(|t| t.path() == path)
    }
}

/// Who may put on the rig's keys. Each is one certificate per robot (its common name
/// is `<name>.<robot>`, [`Identity::name`]; the [`Identity::fleet_wide`] ones have one
/// for the fleet, named [`Identity::name`]) and one subject of the Zenoh access
/// control, which denies everything it does not allow (ARCHITECTURE.md, "Trust").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Identity {
    /// The controller process.
    Controller,
    /// What answers the controller: plant-sim or can-bridge.
    Plant,
    /// The `rig` launcher: supervisor and recorder of a run.
    Rig,
    /// A person's tool that may stop the robot (`rig estop`).
    Operator,
    /// A read-only tool (`rig record`, a viewer): subscribes, never puts.
    Observer,
    /// A Zenoh router (`rig router`) between hosts: it enforces the access control on
    /// what each process puts, and the processes behind it accept what it forwards.
    Router,
    /// The ROS 2 adapter (`ros2-bridge`): reads the robot, may put teleop commands.
    Teleop,
}

impl Identity {
    pub const ALL: [Identity; 7] = [
        Identity::Controller,
        Identity::Plant,
        Identity::Rig,
        Identity::Operator,
        Identity::Observer,
        Identity::Router,
        Identity::Teleop,
    ];

    /// The certificate's common name and the access-control subject's id.
    pub const fn name(self) -> &'static str {
        match self {
            Identity::Controller => "controller",
            Identity::Plant => "plant",
            Identity::Rig => "rig",
            Identity::Operator => "operator",
            Identity::Observer => "observer",
            Identity::Router => "router",
            Identity::Teleop => "teleop",
        }
    }

    pub fn from_name(name: &str) -> Option<Identity> {
        Self::ALL.into_iter().find(|i| i.name() == name)
    }

    /// Acts for every robot of a fleet, not one: the router (it forwards what it
    /// checked) and the observer (it only subscribes). Every other identity is one
    /// robot's (`controller.<robot>`), and puts on that robot's keys only.
    pub const fn fleet_wide(self) -> bool {
        matches!(self, Identity::Router | Identity::Observer)
    }

    /// May declare a node's liveliness token (`alive/<node>`): the processes of a run.
    pub const fn declares_liveliness(self) -> bool {
        matches!(self, Identity::Controller | Identity::Plant | Identity::Rig | Identity::Teleop)
    }
}

impl Topic {
    /// The identities whose puts on this topic are accepted; every other put is
    /// dropped by the receiving process.
    pub const fn writers(self) -> &'static [Identity] {
        match self {
            Topic::State | Topic::SimStatus | Topic::DriveStatus | Topic::LoopDelay | Topic::BusStatus => {
                &[Identity::Plant]
            }
            Topic::WheelCmd | Topic::Reference | Topic::ControllerTelemetry => &[Identity::Controller],
            Topic::SimControl => &[Identity::Rig],
            Topic::EStop => &[Identity::Operator, Identity::Rig],
            Topic::TeleopCmd => &[Identity::Teleop],
            Topic::EStopRelease => &[Identity::Operator],
            Topic::OperatorHeartbeat => &[Identity::Operator],
        }
    }
}

impl std::fmt::Display for Topic {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.path())
    }
}

/// The robot name every command uses when it is given none.
pub const DEFAULT_ROBOT: &str = "wheelbot";

/// The keys of one robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
    robot: String,
}

impl Keys {
    pub fn new(robot: &str) -> Result<Self, InvalidRobotName> {
        if !valid_robot_name(robot) {
            return Err(InvalidRobotName { name: robot.to_owned() });
        }
        Ok(Self { prefix: format!("{ROOT}/v{PROTOCOL_MAJOR}/{robot}"), robot: robot.to_owned() })
    }

    pub fn robot(&self) -> &str {
        &self.robot
    }

    /// The key of `topic` for this robot.
    pub fn key(&self, topic: Topic) -> String {
        format!("{}/{}", self.prefix, topic.path())
    }

    /// The topic of `key` if it is one of this robot's keys in this protocol version.
    pub fn topic_of(&self, key: &str) -> Option<Topic> {
        parse_key(key).filter(|k| k.robot == self.robot).map(|k| k.topic)
    }

    pub fn state(&self) -> String {
        self.key(Topic::State)
    }
    pub fn wheel_cmd(&self) -> String {
        self.key(Topic::WheelCmd)
    }
    pub fn reference(&self) -> String {
        self.key(Topic::Reference)
    }
    pub fn controller_telemetry(&self) -> String {
        self.key(Topic::ControllerTelemetry)
    }
    pub fn sim_status(&self) -> String {
        self.key(Topic::SimStatus)
    }
    pub fn sim_control(&self) -> String {
        self.key(Topic::SimControl)
    }
    pub fn drive_status(&self) -> String {
        self.key(Topic::DriveStatus)
    }
    pub fn estop(&self) -> String {
        self.key(Topic::EStop)
    }

    /// Where the operator releases the e-stop ([`Topic::EStopRelease`]).
    pub fn estop_release(&self) -> String {
        self.key(Topic::EStopRelease)
    }
    /// The operator's heartbeat ([`Topic::OperatorHeartbeat`]).
    pub fn operator_heartbeat(&self) -> String {
        self.key(Topic::OperatorHeartbeat)
    }
    pub fn loop_delay(&self) -> String {
        self.key(Topic::LoopDelay)
    }
    pub fn bus_status(&self) -> String {
        self.key(Topic::BusStatus)
    }
    /// Liveliness token of a node, e.g. `alive/controller`.
    pub fn alive(&self, node: &str) -> String {
        format!("{}/{ALIVE}/{node}", self.prefix)
    }
    /// The node whose liveliness token `key` is, if it is one of this robot's.
    pub fn alive_node<'k>(&self, key: &'k str) -> Option<&'k str> {
        key.strip_prefix(self.prefix.as_str())?.strip_prefix('/')?.strip_prefix(ALIVE)?.strip_prefix('/')
    }
    /// Every key of this robot in this protocol version.
    pub fn all(&self) -> String {
        format!("{}/**", self.prefix)
    }
    /// The key expression of `topic` for every robot and protocol version (an
    /// access-control rule covers a fleet).
    pub fn any_robot(topic: Topic) -> String {
        format!("{ROOT}/*/*/{}", topic.path())
    }
    /// The key expression of `topic` for `robot` in every protocol version (an
    /// access-control rule of one robot's identities).
    pub fn robot_any_version(robot: &str, topic: Topic) -> String {
        format!("{ROOT}/*/{robot}/{}", topic.path())
    }
    /// The liveliness tokens of `robot` in every protocol version.
    pub fn alive_any_version(robot: &str) -> String {
        format!("{ROOT}/*/{robot}/{ALIVE}/*")
    }
    /// The liveliness tokens of every robot and protocol version.
    pub fn any_alive() -> String {
        format!("{ROOT}/*/*/{ALIVE}/*")
    }
    /// Every key of every robot.
    pub fn everything() -> String {
        format!("{ROOT}/**")
    }
    /// Every key of this robot in *any other* protocol version than this one, as key
    /// expressions that together match those keys and no key of this version:
    /// subscribe to them to notice peers that speak another version (see
    /// [`version_of`]). A subscription that matched this version too (`rig/*/…`)
    /// would draw every message of the robot to every node that watches.
    ///
    /// The version chunk is `v` and digits, so the other versions are those whose
    /// digits part from this version's at some position (`v0$*`, `v1$*`, `v2$*`,
    /// `v4$*`, … for v3) or go on after them (`v30$*` … `v39$*`).
    pub fn other_versions(&self) -> Vec<String> {
        let ours = PROTOCOL_MAJOR.to_string();
        let mut chunks = Vec::new();
        for (i, d) in ours.char_indices() {
            for c in ('0'..='9').filter(|&c| c != d) {
                chunks.push(format!("v{}{c}$*", &ours[..i]));
            }
        }
        chunks.extend(('0'..='9').map(|c| format!("v{ours}{c}$*")));
        chunks.into_iter().map(|v| format!("{ROOT}/{v}/{}/**", self.robot)).collect()
    }
}

/// Segment of the liveliness tokens, after the robot.
const ALIVE: &str = "alive";

fn valid_robot_name(robot: &str) -> bool {
    !robot.is_empty()
        && robot.len() <= 64
        && robot.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-')
}

/// A data key of this protocol version, taken apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParsedKey<'k> {
    pub robot: &'k str,
    pub topic: Topic,
}

/// The robot and topic of `key`, if it is a data key of this protocol version
/// (`rig/v3/<robot>/<topic>`); `None` for anything else, which callers count as
/// unknown.
pub fn parse_key(key: &str) -> Option<ParsedKey<'_>> {
    let mut parts = key.splitn(4, '/');
    if parts.next()? != ROOT || version_of(key)? != u32::from(PROTOCOL_MAJOR) {
        return None;
    }
    let robot = parts.nth(1)?;
    let topic = Topic::from_path(parts.next()?)?;
    valid_robot_name(robot).then_some(ParsedKey { robot, topic })
}

/// The protocol major version named in a key, if the key is a rig key.
pub fn version_of(key: &str) -> Option<u32> {
    let mut parts = key.split('/');
    if parts.next()? != ROOT {
        return None;
    }
    parts.next()?.strip_prefix('v')?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_plant_states_only_the_controller_commands_and_no_observer_puts() {
        assert_eq!(Topic::State.writers(), [Identity::Plant]);
        assert_eq!(Topic::WheelCmd.writers(), [Identity::Controller]);
        assert_eq!(Topic::SimControl.writers(), [Identity::Rig]);
        assert_eq!(Topic::EStop.writers(), [Identity::Operator, Identity::Rig]);
        // A release: the operator's alone.
        assert_eq!(Topic::EStopRelease.writers(), [Identity::Operator]);
        assert_eq!(Topic::OperatorHeartbeat.writers(), [Identity::Operator]);
        assert!(Topic::ALL.iter().all(|t| !t.writers().contains(&Identity::Observer)));
        assert!(Topic::ALL.iter().all(|t| !t.writers().is_empty()), "a topic nobody may put on");
        for i in Identity::ALL {
            assert_eq!(Identity::from_name(i.name()), Some(i));
        }
        assert_eq!(Keys::any_robot(Topic::State), "rig/*/*/state");
    }

    #[test]
    fn keys_carry_version_and_robot() {
        let k = Keys::new("bot-1").unwrap();
        assert_eq!(k.state(), "rig/v3/bot-1/state");
        assert_eq!(k.wheel_cmd(), "rig/v3/bot-1/cmd/wheels");
        assert!(k.other_versions().contains(&"rig/v2$*/bot-1/**".to_owned()), "{:?}", k.other_versions());
        assert_eq!(version_of(&k.state()), Some(3));
        assert_eq!(version_of("rig/v7/bot-1/state"), Some(7));
        assert_eq!(version_of("other/v1/x"), None);
        assert_eq!(version_of("rig/vx/bot"), None);
    }

    #[test]
    fn every_topic_key_parses_back_and_nothing_else_does() {
        let k = Keys::new("bot-1").unwrap();
        for t in Topic::ALL {
            assert_eq!(parse_key(&k.key(t)), Some(ParsedKey { robot: "bot-1", topic: t }), "{t}");
            assert_eq!(k.topic_of(&k.key(t)), Some(t));
            assert_eq!(Keys::new("other").unwrap().topic_of(&k.key(t)), None);
        }
        let paths: std::collections::HashSet<_> = Topic::ALL.iter().map(|t| t.path()).collect();
        assert_eq!(paths.len(), Topic::ALL.len(), "two topics share a path");
        for bad in ["rig/v3/bot-1/stat", "rig/v2/bot-1/state", "rig/v3/Bot/state", "rig/v3/bot-1", "x/v2/bot-1/state"] {
            assert_eq!(parse_key(bad), None, "{bad}");
        }
        assert_eq!(parse_key(&k.alive("controller")), None);
        assert_eq!(k.alive_node(&k.alive("controller")), Some("controller"));
        assert_eq!(k.alive_node("rig/v3/other/alive/controller"), None);
    }

    #[test]
    fn robot_names_that_would_break_the_key_space_are_refused() {
        for bad in ["", "a/b", "*", "Bot", "a b", &"x".repeat(65)] {
            assert!(Keys::new(bad).is_err(), "{bad:?} accepted");
        }
    }
}
