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

/// The keys of one robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
    robot: String,
}

impl Keys {
    pub fn new(robot: &str) -> Result<Self, InvalidRobotName> {
        let ok = !robot.is_empty()
            && robot.len() <= 64
            && robot.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-');
        if !ok {
            return Err(InvalidRobotName { name: robot.to_owned() });
        }
        Ok(Self { prefix: format!("{ROOT}/v{PROTOCOL_MAJOR}/{robot}"), robot: robot.to_owned() })
    }

    pub fn robot(&self) -> &str {
        &self.robot
    }

    /// [`crate::RobotState`], from plant-sim or can-bridge.
    pub fn state(&self) -> String {
        format!("{}/state", self.prefix)
    }
    /// [`crate::WheelCommand`], from the controller.
    pub fn wheel_cmd(&self) -> String {
        format!("{}/cmd/wheels", self.prefix)
    }
    /// [`crate::Reference`], from the controller.
    pub fn reference(&self) -> String {
        format!("{}/reference", self.prefix)
    }
    /// [`crate::ControllerTelemetry`], from the controller.
    pub fn controller_telemetry(&self) -> String {
        format!("{}/telemetry/controller", self.prefix)
    }
    /// [`crate::SimStatus`], from plant-sim.
    pub fn sim_status(&self) -> String {
        format!("{}/sim/status", self.prefix)
    }
    /// [`crate::SimControl`], from the run supervisor to plant-sim.
    pub fn sim_control(&self) -> String {
        format!("{}/sim/control", self.prefix)
    }
    /// [`crate::DriveStatus`], from the CAN bridge.
    pub fn drive_status(&self) -> String {
        format!("{}/drive/status", self.prefix)
    }
    /// [`crate::EStop`], from anyone allowed to stop the robot.
    pub fn estop(&self) -> String {
        format!("{}/estop", self.prefix)
    }
    /// Liveliness token of a node, e.g. `alive/controller`.
    pub fn alive(&self, node: &str) -> String {
        format!("{}/alive/{node}", self.prefix)
    }
    /// Every key of this robot in this protocol version.
    pub fn all(&self) -> String {
        format!("{}/**", self.prefix)
    }
    /// Every key of this robot in *any* protocol version: subscribe to it to notice
    /// peers that speak another version (see [`version_of`]).
    pub fn all_versions(&self) -> String {
        format!("{ROOT}/*/{}/**", self.robot)
    }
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
    fn keys_carry_version_and_robot() {
        let k = Keys::new("bot-1").unwrap();
        assert_eq!(k.state(), "rig/v1/bot-1/state");
        assert_eq!(k.wheel_cmd(), "rig/v1/bot-1/cmd/wheels");
        assert_eq!(k.all_versions(), "rig/*/bot-1/**");
        assert_eq!(version_of(&k.state()), Some(1));
        assert_eq!(version_of("rig/v2/bot-1/state"), Some(2));
        assert_eq!(version_of("other/v1/x"), None);
        assert_eq!(version_of("rig/vx/bot"), None);
    }

    #[test]
    fn robot_names_that_would_break_the_key_space_are_refused() {
        for bad in ["", "a/b", "*", "Bot", "a b", &"x".repeat(65)] {
            assert!(Keys::new(bad).is_err(), "{bad:?} accepted");
        }
    }
}
