//! The bridge's configuration file (e.g. `deploy/can/bench.toml`), in two stages.

use kinematics::{Geometry, Pose};
use params::scenario::RawPose;
use params::{load_text, Checker, LoadError, ParamErrors};
use serde::Deserialize;
use std::path::Path;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawBridge {
    pub cmd_timeout_s: f64,
    pub max_command_age_s: f64,
    pub heartbeat_period_s: f64,
    pub startup_timeout_s: f64,
    pub status_period_s: f64,
    /// Instance of the only controller whose commands are accepted; absent: the first
    /// controller heard is latched.
    pub controller_instance: Option<u32>,
    /// Also heed teleop commands (role Teleop, on the teleop key: a person driving
    /// through the ROS 2 adapter) while no controller drives. Default: false.
    #[serde(default)]
    pub accept_teleop: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawOdometry {
    pub wheel_radius_m: f64,
    pub half_track_m: f64,
    pub p_offset_m: f64,
    pub start: RawPose,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Right,
    Left,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawWheel {
    pub side: Side,
    pub interface: String,
    pub node_id: u32,
    pub gear_ratio: f64,
    pub direction: i32,
    pub max_wheel_speed_rad_s: f64,
    pub max_wheel_accel_rad_s2: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawBridgeFile {
    pub bridge: RawBridge,
    pub odometry: RawOdometry,
    pub wheel: Vec<RawWheel>,
}

/// One wheel's drive.
#[derive(Debug, Clone, PartialEq)]
pub struct WheelConfig {
    pub interface: String,
    pub node_id: u8,
    /// Motor turns per wheel turn.
    pub gear_ratio: f64,
    /// +1 or −1: a mirrored side turns the other way for forward.
    pub direction: f64,
    pub max_wheel_speed_rad_s: f64,
    pub max_wheel_accel_rad_s2: f64,
}

impl WheelConfig {
    /// Wheel rad/s → motor turns/s.
    pub fn motor_turns_s(&self, wheel_rad_s: f64) -> f64 {
        self.direction * self.gear_ratio * wheel_rad_s / std::f64::consts::TAU
    }

    /// Motor turns → wheel radians.
    pub fn wheel_rad(&self, motor_turns: f64) -> f64 {
        self.direction * motor_turns * std::f64::consts::TAU / self.gear_ratio
    }

    /// Motor turns/s → wheel rad/s.
    pub fn wheel_rad_s(&self, motor_turns_s: f64) -> f64 {
        self.direction * motor_turns_s * std::f64::consts::TAU / self.gear_ratio
    }
}

/// Checked bridge configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct BridgeConfig {
    pub cmd_timeout_ns: u64,
    pub max_command_age_ns: u64,
    pub heartbeat_period_ns: u64,
    pub startup_timeout_ns: u64,
    pub status_period_ns: u64,
    pub controller_instance: Option<u32>,
    pub accept_teleop: bool,
    pub geometry: Geometry,
    pub start: Pose,
    pub right: WheelConfig,
    pub left: WheelConfig,
}

fn ns(s: f64) -> u64 {
    (s * 1e9).round() as u64
}

impl BridgeConfig {
    /// The checked bridge configuration `text`, read from `file` (named in errors).
    pub fn from_text(file: &Path, text: &str) -> Result<Self, LoadError> {
        load_text(file, text, Self::check)
    }

    pub fn check(raw: &RawBridgeFile) -> Result<Self, ParamErrors> {
        let mut c = Checker::new();
        let b = &raw.bridge;
        let cmd_timeout = c.range("bridge.cmd_timeout_s", b.cmd_timeout_s, 0.005, 10.0);
        let age = c.range("bridge.max_command_age_s", b.max_command_age_s, 0.001, 10.0);
        let hb = c.range("bridge.heartbeat_period_s", b.heartbeat_period_s, 0.001, 10.0);
        let startup = c.range("bridge.startup_timeout_s", b.startup_timeout_s, 0.01, 60.0);
        let status = c.range("bridge.status_period_s", b.status_period_s, 0.001, 10.0);
        let o = &raw.odometry;
        let geometry = Geometry {
            wheel_radius_m: c.range("odometry.wheel_radius_m", o.wheel_radius_m, 1e-3, 10.0),
            half_track_m: c.range("odometry.half_track_m", o.half_track_m, 1e-3, 10.0),
            p_offset_m: c.range("odometry.p_offset_m", o.p_offset_m, 0.0, 10.0),
        };
        let start = o.start.check(&mut c, "odometry.start");
        let right = check_wheel(&mut c, &raw.wheel, Side::Right);
        let left = check_wheel(&mut c, &raw.wheel, Side::Left);
        if let (Some(r), Some(l)) = (&right, &left) {
            c.require(
                r.node_id != l.node_id,
                "wheel",
                format!("node_id {} on both sides", r.node_id),
                "a different node id per wheel",
            );
        }
        c.finish(())?;
        Ok(BridgeConfig {
            cmd_timeout_ns: ns(cmd_timeout),
            max_command_age_ns: ns(age),
            heartbeat_period_ns: ns(hb),
            startup_timeout_ns: ns(startup),
            status_period_ns: ns(status),
            controller_instance: b.controller_instance,
            accept_teleop: b.accept_teleop,
            geometry,
            start,
            right: right.expect("checked"),
            left: left.expect("checked"),
        })
    }
}

/// The one `[[wheel]]` of `side`, checked.
fn check_wheel(c: &mut Checker, wheels: &[RawWheel], side: Side) -> Option<WheelConfig> {
    let found: Vec<(usize, &RawWheel)> = wheels.iter().enumerate().filter(|(_, w)| w.side == side).collect();
    let name = if side == Side::Right { "right" } else { "left" };
    c.require(
        found.len() == 1,
        "wheel",
        format!("{} with side = \"{name}\"", found.len()),
        "exactly one [[wheel]] per side (right, left)",
    );
    let &(i, w) = found.first()?;
    let key = |k: &str| format!("wheel[{i}].{k}");
    c.require(!w.interface.is_empty(), &key("interface"), "\"\"", "a CAN interface name, e.g. can0");
    c.int_range(&key("node_id"), u64::from(w.node_id), 0, 63);
    c.require(w.direction == 1 || w.direction == -1, &key("direction"), w.direction, "1 or -1");
    Some(WheelConfig {
        interface: w.interface.clone(),
        node_id: w.node_id.min(63) as u8,
        gear_ratio: c.range(&key("gear_ratio"), w.gear_ratio, 1e-3, 1e4),
        direction: f64::from(w.direction.signum()),
        max_wheel_speed_rad_s: c.range(&key("max_wheel_speed_rad_s"), w.max_wheel_speed_rad_s, 1e-3, 1e5),
        max_wheel_accel_rad_s2: c.range(&key("max_wheel_accel_rad_s2"), w.max_wheel_accel_rad_s2, 1e-3, 1e7),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_and_mirroring() {
        let w = WheelConfig {
            interface: "can0".into(),
            node_id: 0,
            gear_ratio: 10.0,
            direction: -1.0,
            max_wheel_speed_rad_s: 1.0,
            max_wheel_accel_rad_s2: 1.0,
        };
        // One wheel turn per second (2π rad/s) is ten motor turns per second, mirrored.
        assert!((w.motor_turns_s(std::f64::consts::TAU) + 10.0).abs() < 1e-12);
        assert!((w.wheel_rad_s(-10.0) - std::f64::consts::TAU).abs() < 1e-12);
    }

    #[test]
    fn the_shipped_configs_check_and_bad_values_name_their_key() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/can");
        for f in ["bench.toml", "robot-odrive.toml"] {
            let text = std::fs::read_to_string(dir.join(f)).unwrap();
            BridgeConfig::from_text(&dir.join(f), &text).unwrap_or_else(|e| panic!("{f}: {e}"));
        }
        let text = std::fs::read_to_string(dir.join("bench.toml"))
            .unwrap()
            .replace("direction = -1", "direction = 0")
            .replace("node_id = 1", "node_id = 70");
        let raw: RawBridgeFile = toml::from_str(&text).unwrap();
        let err = BridgeConfig::check(&raw).unwrap_err().to_string();
        assert!(err.contains("`wheel[1].direction` = 0: must be 1 or -1"), "{err}");
        assert!(err.contains("`wheel[1].node_id` = 70: must be an integer in [0, 63]"), "{err}");
    }
}
