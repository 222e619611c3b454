//! The bridge's configuration file (e.g. `deploy/can/bench.toml`), in two stages.

use crate::cia402_driver::VelocityUnit;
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
    /// The operator's dead-man: with it, the wheels may be driven only while the
    /// operator's heartbeat (`rig estop --hold`) is heard, and a heartbeat missing this
    /// long while driving engages the e-stop. Absent: no heartbeat is needed.
    pub operator_heartbeat_s: Option<f64>,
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

/// A wheel's drive family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DriveKind {
    /// ODrive CANSimple, one axis per node id (0 to 63).
    #[default]
    Odrive,
    /// A CANopen CiA 402 servo drive, one node (1 to 127) per wheel.
    Cia402,
    /// The ZLAC8015D: both motors on one CANopen node, channel 1 (left) and 2 (right).
    Zlac8015d,
}

impl DriveKind {
    pub fn is_canopen(self) -> bool {
        self != DriveKind::Odrive
    }

    /// The node a frame of this family is addressed to (for routing to an interface).
    pub fn frame_node(self, f: &crate::Frame) -> u8 {
        match self {
            DriveKind::Odrive => ((f.id >> 5) & 63) as u8,
            // NMT names its node in the data; every other COB-ID ends in it.
            _ if f.id == 0 => f.payload().get(1).copied().unwrap_or(0),
            _ => (f.id & 0x7F) as u8,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawWheel {
    pub side: Side,
    pub interface: String,
    /// `odrive` (the default), `cia402` or `zlac8015d`.
    #[serde(default)]
    pub drive: DriveKind,
    pub node_id: u32,
    /// zlac8015d: the motor's channel on the node, 1 (left) or 2 (right).
    pub channel: Option<u32>,
    /// CANopen drives: encoder counts per motor turn (0x6064).
    pub counts_per_turn: Option<f64>,
    /// CANopen drives: the unit of the target velocity 0x60FF: "rpm", "0.1rpm" or
    /// "counts/s".
    pub velocity_unit: Option<String>,
    /// CANopen drives: the unit of the actual velocity 0x606C, where it differs from
    /// 0x60FF's (the ZLAC8015D reports 0.1 rpm for targets in rpm); default
    /// `velocity_unit`.
    pub actual_velocity_unit: Option<String>,
    /// CANopen drives: whether the drive has a heartbeat consumer (0x1016) and the
    /// abort connection option (0x6007), which stop it when the bridge falls silent
    /// (default true). `false` runs a drive that has neither, loudly: if the bridge
    /// dies, such a drive keeps its last target velocity.
    pub heartbeat_consumer: Option<bool>,
    pub gear_ratio: f64,
    pub direction: i32,
    pub max_wheel_speed_rad_s: f64,
    pub max_wheel_accel_rad_s2: f64,
}

/// `[canopen]`: how the bridge talks to CANopen drives (all optional).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawCanopen {
    /// How long an SDO request waits for its answer (default 0.1 s).
    pub sdo_timeout_s: Option<f64>,
    /// How often an SDO request is tried before it fails (default 3).
    pub sdo_attempts: Option<u32>,
    /// How often the drive sends its TPDOs (0x1800+n:05), ms (default 10).
    pub tpdo_event_timer_ms: Option<u32>,
    /// 0x6060: 3, profile velocity (the only mode taken: 9, cyclic synchronous
    /// velocity, would need SYNC frames, which the bridge does not send).
    pub mode: Option<i32>,
    /// 0x605A, what the drive does on the e-stop's quick stop (default 2: stop on the
    /// quick stop ramp, then SWITCH ON DISABLED).
    pub quick_stop_option: Option<i32>,
    /// The RPDO's COB-ID, as base + node id (default 0x200, RPDO1).
    pub rpdo_cob_base: Option<u32>,
    /// The TPDOs' COB-IDs, as base + node id (default 0x180, 0x280, 0x380).
    pub tpdo_cob_bases: Option<Vec<u32>>,
    /// The bridge's own node id: it produces its heartbeat on 0x700 + this id (default
    /// 127; no drive's id).
    pub master_node_id: Option<u32>,
    /// How often the bridge sends its heartbeat (default 0.05 s).
    pub master_heartbeat_period_s: Option<f64>,
    /// Written to each drive's heartbeat consumer, 0x1016:01: the drive acts (0x6007)
    /// when the bridge's heartbeat is missing this long (default 0.2 s).
    pub consumer_time_s: Option<f64>,
    /// 0x6007, what a drive does when the bridge falls silent: 1 fault, 2 disable
    /// voltage, 3 quick stop (default 3).
    pub abort_connection_option: Option<i32>,
    /// The RPDO's deadline, 0x1400:05, ms: a drive that has one acts (0x6007) when no
    /// RPDO came this long while it is enabled. 0 (the default): not written.
    pub rpdo_deadline_ms: Option<u32>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawBridgeFile {
    pub bridge: RawBridge,
    pub odometry: RawOdometry,
    #[serde(default)]
    pub canopen: RawCanopen,
    pub wheel: Vec<RawWheel>,
}

/// One wheel's drive.
#[derive(Debug, Clone, PartialEq)]
pub struct WheelConfig {
    pub interface: String,
    pub drive: DriveKind,
    pub node_id: u8,
    /// zlac8015d: 1 (left motor) or 2 (right); 0 for the other drives.
    pub channel: u8,
    /// CANopen drives: encoder counts per motor turn.
    pub counts_per_turn: f64,
    /// CANopen drives: the unit of the target velocity (0x60FF).
    pub velocity_unit: VelocityUnit,
    /// CANopen drives: the unit of the actual velocity (0x606C).
    pub actual_velocity_unit: VelocityUnit,
    /// CANopen drives: it has a heartbeat consumer (0x1016) and 0x6007 (module docs of
    /// [`RawWheel::heartbeat_consumer`]).
    pub heartbeat_consumer: bool,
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

/// Checked `[canopen]`.
#[derive(Debug, Clone, PartialEq)]
pub struct CanopenConfig {
    pub sdo_timeout_ns: u64,
    pub sdo_attempts: u32,
    pub tpdo_event_timer_ms: u16,
    pub mode: i8,
    pub quick_stop_option: i16,
    pub rpdo_cob_base: u16,
    pub tpdo_cob_bases: Vec<u16>,
    /// The bridge's heartbeat: its node id and period.
    pub master_node_id: u8,
    pub master_heartbeat_period_ns: u64,
    /// 0x1016:01's consumer time, ms.
    pub consumer_time_ms: u16,
    /// 0x6007.
    pub abort_connection_option: i16,
    /// 0x1400:05, ms; 0: not written.
    pub rpdo_deadline_ms: u16,
}

impl Default for CanopenConfig {
    fn default() -> Self {
        Self {
            sdo_timeout_ns: 100_000_000,
            sdo_attempts: 3,
            tpdo_event_timer_ms: 10,
            mode: 3,
            quick_stop_option: 2,
            rpdo_cob_base: 0x200,
            tpdo_cob_bases: vec![0x180, 0x280, 0x380],
            master_node_id: 127,
            master_heartbeat_period_ns: 50_000_000,
            consumer_time_ms: 200,
            abort_connection_option: 3,
            rpdo_deadline_ms: 0,
        }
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
    /// `bridge.operator_heartbeat_s`: the operator's dead-man, if configured.
    pub operator_heartbeat_ns: Option<u64>,
    pub geometry: Geometry,
    pub start: Pose,
    pub right: WheelConfig,
    pub left: WheelConfig,
    pub canopen: CanopenConfig,
}

impl BridgeConfig {
    /// The drive family of both wheels.
    pub fn drive(&self) -> DriveKind {
        self.right.drive
    }

    /// The CANopen drives the config says have no heartbeat consumer: nothing stops
    /// them when the bridge falls silent. Their node ids, each once.
    pub fn unwatched_nodes(&self) -> Vec<u8> {
        let mut nodes: Vec<u8> = [&self.right, &self.left]
            .into_iter()
            .filter(|w| w.drive.is_canopen() && !w.heartbeat_consumer)
            .map(|w| w.node_id)
            .collect();
        nodes.dedup();
        nodes
    }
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
        let operator = b.operator_heartbeat_s.map(|t| c.range("bridge.operator_heartbeat_s", t, 0.05, 10.0));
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
                r.drive == l.drive,
                "wheel",
                format!("drive {:?} on the right, {:?} on the left", r.drive, l.drive),
                "one drive family for both wheels",
            );
            if r.drive == DriveKind::Zlac8015d {
                c.require(
                    r.node_id == l.node_id && r.interface == l.interface,
                    "wheel",
                    format!("node_id {} and {}", r.node_id, l.node_id),
                    "one node id and interface for both wheels of a zlac8015d (its two motors)",
                );
                c.require(
                    r.counts_per_turn == l.counts_per_turn
                        && r.velocity_unit == l.velocity_unit
                        && r.actual_velocity_unit == l.actual_velocity_unit,
                    "wheel",
                    "counts_per_turn, velocity_unit or actual_velocity_unit differ",
                    "the same counts_per_turn, velocity_unit and actual_velocity_unit for both motors of a zlac8015d",
                );
                c.require(
                    r.channel != l.channel,
                    "wheel",
                    format!("channel {} on both sides", r.channel),
                    "channel 1 on one wheel and 2 on the other",
                );
            } else {
                c.require(
                    r.node_id != l.node_id,
                    "wheel",
                    format!("node_id {} on both sides", r.node_id),
                    "a different node id per wheel",
                );
            }
        }
        let canopen = check_canopen(&mut c, &raw.canopen);
        if let (Some(r), Some(l)) = (&right, &left) {
            if r.drive.is_canopen() {
                let id = canopen.master_node_id;
                c.require(
                    r.node_id != id && l.node_id != id,
                    "canopen.master_node_id",
                    id,
                    "the bridge's own node id, which no drive has",
                );
                if r.drive == DriveKind::Zlac8015d {
                    c.require(
                        r.heartbeat_consumer == l.heartbeat_consumer,
                        "wheel",
                        "heartbeat_consumer differs",
                        "the same heartbeat_consumer for both motors of a zlac8015d (one node)",
                    );
                }
            }
            if canopen.rpdo_deadline_ms > 0 {
                c.require(
                    f64::from(canopen.rpdo_deadline_ms) > cmd_timeout * 1e3,
                    "canopen.rpdo_deadline_ms",
                    canopen.rpdo_deadline_ms,
                    &format!(
                        "0 (none), or more than bridge.cmd_timeout_s ({} ms): a live bridge sends an RPDO at least that often while a drive is enabled",
                        cmd_timeout * 1e3
                    ),
                );
            }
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
            operator_heartbeat_ns: operator.map(ns),
            geometry,
            start,
            right: right.expect("checked"),
            left: left.expect("checked"),
            canopen,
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
    let canopen = w.drive.is_canopen();
    let node_id = if canopen {
        c.int_range(&key("node_id"), u64::from(w.node_id), 1, 127)
    } else {
        c.int_range(&key("node_id"), u64::from(w.node_id), 0, 63)
    };
    let channel = match (w.drive, w.channel) {
        (DriveKind::Zlac8015d, Some(ch)) => c.int_range(&key("channel"), u64::from(ch), 1, 2) as u8,
        (DriveKind::Zlac8015d, None) => {
            c.require(false, &key("channel"), "missing", "1 (the left motor) or 2 (the right) for a zlac8015d");
            1
        }
        (_, Some(ch)) => {
            c.require(false, &key("channel"), ch, "no channel: only a zlac8015d wheel has one");
            0
        }
        (_, None) => 0,
    };
    let counts_per_turn = match w.counts_per_turn {
        Some(v) => c.range(&key("counts_per_turn"), v, 1.0, 1e9),
        None if canopen => {
            c.require(false, &key("counts_per_turn"), "missing", "the encoder counts per motor turn, in [1, 1e9]");
            1.0
        }
        None => 1.0,
    };
    // A unit a config names: "rpm", "0.1rpm" or "counts/s".
    let unit = |name: &str| match name {
        "rpm" => Some(VelocityUnit::Rpm),
        "0.1rpm" => Some(VelocityUnit::DeciRpm),
        "counts/s" => Some(VelocityUnit::CountsPerS),
        _ => None,
    };
    const TARGET_UNITS: &str = "\"rpm\", \"0.1rpm\" or \"counts/s\" (the drive's 0x60FF unit)";
    let velocity_unit = match (w.velocity_unit.as_deref(), canopen) {
        (None, false) => VelocityUnit::CountsPerS,
        (None, true) => {
            c.require(false, &key("velocity_unit"), "missing", TARGET_UNITS);
            VelocityUnit::CountsPerS
        }
        (Some(name), _) => unit(name).unwrap_or_else(|| {
            c.require(false, &key("velocity_unit"), format!("{name:?}"), TARGET_UNITS);
            VelocityUnit::CountsPerS
        }),
    };
    let actual_velocity_unit = match w.actual_velocity_unit.as_deref() {
        None => velocity_unit,
        Some(name) => unit(name).unwrap_or_else(|| {
            c.require(
                false,
                &key("actual_velocity_unit"),
                format!("{name:?}"),
                "\"rpm\", \"0.1rpm\" or \"counts/s\" (the drive's 0x606C unit; default velocity_unit)",
            );
            velocity_unit
        }),
    };
    if !canopen && w.actual_velocity_unit.is_some() {
        c.require(false, &key("actual_velocity_unit"), "set", "absent: only a CANopen drive has 0x606C");
    }
    c.require(w.direction == 1 || w.direction == -1, &key("direction"), w.direction, "1 or -1");
    if !canopen && w.heartbeat_consumer.is_some() {
        c.require(
            false,
            &key("heartbeat_consumer"),
            "set",
            "absent: only a CANopen drive has one (ODrive's watchdog is its own)",
        );
    }
    Some(WheelConfig {
        interface: w.interface.clone(),
        drive: w.drive,
        node_id: node_id as u8,
        channel,
        counts_per_turn,
        velocity_unit,
        actual_velocity_unit,
        heartbeat_consumer: w.heartbeat_consumer.unwrap_or(true),
        gear_ratio: c.range(&key("gear_ratio"), w.gear_ratio, 1e-3, 1e4),
        direction: f64::from(w.direction.signum()),
        max_wheel_speed_rad_s: c.range(&key("max_wheel_speed_rad_s"), w.max_wheel_speed_rad_s, 1e-3, 1e5),
        max_wheel_accel_rad_s2: c.range(&key("max_wheel_accel_rad_s2"), w.max_wheel_accel_rad_s2, 1e-3, 1e7),
    })
}

/// `[canopen]`, checked; defaults where a key is absent.
fn check_canopen(c: &mut Checker, raw: &RawCanopen) -> CanopenConfig {
    let d = CanopenConfig::default();
    let period = raw.master_heartbeat_period_s.map(|v| c.range("canopen.master_heartbeat_period_s", v, 0.001, 10.0));
    let cob = |c: &mut Checker, key: &str, v: u32| {
        let ok = [0x180, 0x200, 0x280, 0x300, 0x380, 0x400, 0x480, 0x500].contains(&v);
        c.require(ok, key, format!("0x{v:X}"), "a PDO function code of the predefined set: 0x180 to 0x500");
        v as u16
    };
    CanopenConfig {
        sdo_timeout_ns: raw
            .sdo_timeout_s
            .map_or(d.sdo_timeout_ns, |v| ns(c.range("canopen.sdo_timeout_s", v, 0.001, 10.0))),
        sdo_attempts: raw
            .sdo_attempts
            .map_or(d.sdo_attempts, |v| c.int_range("canopen.sdo_attempts", u64::from(v), 1, 10) as u32),
        tpdo_event_timer_ms: raw.tpdo_event_timer_ms.map_or(d.tpdo_event_timer_ms, |v| {
            c.int_range("canopen.tpdo_event_timer_ms", u64::from(v), 1, 65535) as u16
        }),
        mode: match raw.mode {
            None => d.mode,
            Some(3) => 3,
            // Cyclic synchronous velocity takes its target at each SYNC, which this
            // bridge does not produce: the wheels would never get a command.
            Some(m) => {
                c.require(
                    false,
                    "canopen.mode",
                    m,
                    "3 (profile velocity; 9, cyclic synchronous velocity, needs a SYNC producer, which the bridge \
                     is not)",
                );
                d.mode
            }
        },
        quick_stop_option: raw.quick_stop_option.map_or(d.quick_stop_option, |q| {
            c.require((0..=7).contains(&q), "canopen.quick_stop_option", q, "an option code of CiA 402, 0 to 7");
            q.clamp(0, 7) as i16
        }),
        rpdo_cob_base: raw.rpdo_cob_base.map_or(d.rpdo_cob_base, |v| cob(c, "canopen.rpdo_cob_base", v)),
        tpdo_cob_bases: raw.tpdo_cob_bases.as_ref().map_or(d.tpdo_cob_bases, |v| {
            v.iter().enumerate().map(|(i, b)| cob(c, &format!("canopen.tpdo_cob_bases[{i}]"), *b)).collect()
        }),
        master_node_id: raw
            .master_node_id
            .map_or(d.master_node_id, |v| c.int_range("canopen.master_node_id", u64::from(v), 1, 127) as u8),
        master_heartbeat_period_ns: period.map_or(d.master_heartbeat_period_ns, ns),
        consumer_time_ms: {
            let least = 2.0 * period.unwrap_or(d.master_heartbeat_period_ns as f64 / 1e9);
            let v = raw.consumer_time_s.unwrap_or(f64::from(d.consumer_time_ms) / 1e3);
            let what = if raw.consumer_time_s.is_some() { v.to_string() } else { format!("{v} (the default)") };
            c.require(
                v.is_finite() && (least..=65.535).contains(&v),
                "canopen.consumer_time_s",
                what,
                &format!("in [{least}, 65.535] s: at least twice canopen.master_heartbeat_period_s"),
            );
            (v * 1e3).round().clamp(1.0, 65535.0) as u16
        },
        abort_connection_option: raw.abort_connection_option.map_or(d.abort_connection_option, |q| {
            c.require(
                (1..=3).contains(&q),
                "canopen.abort_connection_option",
                q,
                "1 (fault), 2 (disable voltage) or 3 (quick stop): what a drive does when the bridge falls silent",
            );
            q.clamp(1, 3) as i16
        }),
        rpdo_deadline_ms: raw
            .rpdo_deadline_ms
            .map_or(d.rpdo_deadline_ms, |v| c.int_range("canopen.rpdo_deadline_ms", u64::from(v), 0, 65535) as u16),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_and_mirroring() {
        let w = WheelConfig {
            interface: "can0".into(),
            drive: DriveKind::Odrive,
            channel: 0,
            counts_per_turn: 1.0,
            velocity_unit: VelocityUnit::CountsPerS,
            actual_velocity_unit: VelocityUnit::CountsPerS,
            heartbeat_consumer: true,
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
        for f in [
            "bench.toml",
            "bench-lockstep.toml",
            "robot-odrive.toml",
            "bench-cia402.toml",
            "bench-zlac8015d.toml",
            "robot-cia402.toml",
            "robot-zlac8015d.toml",
        ] {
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
        // Cyclic synchronous velocity needs SYNC frames, which the bridge does not send.
        let text = std::fs::read_to_string(dir.join("robot-cia402.toml")).unwrap().replace("mode = 3 ", "mode = 9 ");
        let raw: RawBridgeFile = toml::from_str(&text).unwrap();
        let err = BridgeConfig::check(&raw).unwrap_err().to_string();
        assert!(err.contains("`canopen.mode` = 9: must be 3 (profile velocity; 9"), "{err}");
    }

    #[test]
    fn the_operators_dead_man_is_off_unless_given_and_checked_when_it_is() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/can");
        let text = std::fs::read_to_string(dir.join("robot-odrive.toml")).unwrap();
        assert_eq!(BridgeConfig::from_text(&dir.join("robot-odrive.toml"), &text).unwrap().operator_heartbeat_ns, None);
        let with = |t: &str| text.replace("[bridge]\n", &format!("[bridge]\noperator_heartbeat_s = {t}\n"));
        assert!(with("0.5").contains("operator_heartbeat_s = 0.5"), "robot-odrive.toml has no [bridge] line");
        let c = BridgeConfig::check(&toml::from_str(&with("0.5")).unwrap()).unwrap();
        assert_eq!(c.operator_heartbeat_ns, Some(500_000_000));
        let err = BridgeConfig::check(&toml::from_str(&with("0.01")).unwrap()).unwrap_err().to_string();
        assert!(err.contains("`bridge.operator_heartbeat_s` = 0.01"), "{err}");
    }
}
