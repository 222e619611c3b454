//! A `geometry_msgs/msg/Twist` as a wheel command: `linear.x` is the heading speed v
//! and `angular.z` the turn rate ω of eq. (3), turned into wheel speeds by eq. (3)
//! with the configured nominal geometry (ω1 = (v + Rω)/r, ω2 = (v − Rω)/r). A
//! command over the wheel speed limit is scaled down whole, so the robot keeps the
//! curvature it was asked for. The other components cannot be driven by two wheels:
//! a twist that sets them is refused, as is a non-finite one.

use crate::msg::Twist;
use kinematics::{Geometry, WheelSpeeds};

/// Why a twist is not driven.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TeleopError {
    #[error("a twist component is not finite")]
    NonFinite,
    #[error("a differential drive moves along x and turns about z only; linear.y/z or angular.x/y is set")]
    NotPlanar,
}

/// Twists into wheel commands.
#[derive(Debug, Clone, Copy)]
pub struct Teleop {
    geometry: Geometry,
    limit_rad_s: f64,
}

/// A twist as wheel speeds, and whether they were scaled to the limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drive {
    pub wheels: WheelSpeeds,
    pub limited: bool,
}

impl Teleop {
    /// `limit_rad_s`: the largest |wheel speed| commanded (the scenario's
    /// `wheel_speed_limit_rad_s`).
    pub fn new(geometry: Geometry, limit_rad_s: f64) -> Self {
        Self { geometry, limit_rad_s }
    }

    pub fn drive(&self, t: &Twist) -> Result<Drive, TeleopError> {
        let all = [t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z];
        if !all.iter().all(|v| v.is_finite()) {
            return Err(TeleopError::NonFinite);
        }
        if [t.linear.y, t.linear.z, t.angular.x, t.angular.y].iter().any(|v| *v != 0.0) {
            return Err(TeleopError::NotPlanar);
        }
        let w = self.geometry.wheels_from_twist(kinematics::Twist { v_m_s: t.linear.x, omega_rad_s: t.angular.z });
        let peak = w.right_rad_s.abs().max(w.left_rad_s.abs());
        if peak <= self.limit_rad_s {
            return Ok(Drive { wheels: w, limited: false });
        }
        let k = self.limit_rad_s / peak;
        Ok(Drive {
            wheels: WheelSpeeds { right_rad_s: w.right_rad_s * k, left_rad_s: w.left_rad_s * k },
            limited: true,
        })
    }
}

/// The teleop side of the adapter: the latest twist, and the command answering each
/// robot state from it. Silent until the first twist (a read-only adapter never
/// commands); a twist older than the timeout, or a refused one, answers zero wheels.
#[derive(Debug, Clone)]
pub struct TeleopLoop {
    teleop: Teleop,
    sender: proto::SenderId,
    /// `None`: a twist holds until the next (lockstep, where time is simulated).
    timeout_ns: Option<u64>,
    latest: Option<(WheelSpeeds, u64)>,
    seq: u64,
    pub refused: u64,
    pub limited: u64,
}

impl TeleopLoop {
    pub fn new(teleop: Teleop, sender: proto::SenderId, timeout_ns: Option<u64>) -> Self {
        Self { teleop, sender, timeout_ns, latest: None, seq: 0, refused: 0, limited: 0 }
    }

    /// A twist arrived at `now_ns` (monotonic).
    pub fn on_twist(&mut self, t: &Twist, now_ns: u64) -> Result<Drive, TeleopError> {
        match self.teleop.drive(t) {
            Ok(d) => {
                self.limited += u64::from(d.limited);
                self.latest = Some((d.wheels, now_ns));
                Ok(d)
            }
            Err(e) => {
                self.refused += 1;
                self.latest = Some((WheelSpeeds::ZERO, now_ns));
                Err(e)
            }
        }
    }

    /// Whether a twist has come.
    pub fn has_twist(&self) -> bool {
        self.latest.is_some()
    }

    /// The command answering `state` at `now_ns`, once a twist has come.
    pub fn answer(&mut self, state: &proto::RobotState, stamp: proto::Header) -> Option<proto::WheelCommand> {
        self.latest?;
        Some(self.answer_or_zero(state, stamp))
    }

    /// The command answering `state`: zero before the first twist (the bridge as the
    /// run's controller answers every state).
    pub fn answer_or_zero(&mut self, state: &proto::RobotState, stamp: proto::Header) -> proto::WheelCommand {
        let (wheels, at) = self.latest.unwrap_or((WheelSpeeds::ZERO, stamp.stamp_ns));
        let fresh = self.timeout_ns.is_none_or(|t| stamp.stamp_ns.saturating_sub(at) <= t);
        let wheels = if fresh { wheels } else { WheelSpeeds::ZERO };
        let header = proto::Header { seq: self.seq, sender: self.sender, ..stamp };
        self.seq += 1;
        proto::WheelCommand {
            header,
            state_seq: state.header.seq,
            wheels: proto::WheelSpeeds { right_rad_s: wheels.right_rad_s, left_rad_s: wheels.left_rad_s },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Vector3;

    const G: Geometry = Geometry { wheel_radius_m: 0.15, half_track_m: 0.5, p_offset_m: 0.0 };

    fn twist(v: f64, w: f64) -> Twist {
        Twist { linear: Vector3 { x: v, y: 0.0, z: 0.0 }, angular: Vector3 { x: 0.0, y: 0.0, z: w } }
    }

    #[test]
    fn a_twist_is_eq_3_inverted() {
        // v = 0.3 m/s, ω = 0.6 rad/s: ω1 = (0.3 + 0.5·0.6)/0.15 = 4, ω2 = (0.3 − 0.3)/0.15 = 0.
        let d = Teleop::new(G, 100.0).drive(&twist(0.3, 0.6)).unwrap();
        assert!((d.wheels.right_rad_s - 4.0).abs() < 1e-12 && d.wheels.left_rad_s.abs() < 1e-12, "{d:?}");
        assert!(!d.limited);
    }

    #[test]
    fn over_the_limit_both_wheels_scale_alike() {
        let d = Teleop::new(G, 2.0).drive(&twist(0.3, 0.6)).unwrap();
        assert_eq!((d.wheels.right_rad_s, d.limited), (2.0, true));
        assert!(d.wheels.left_rad_s.abs() < 1e-12);
        let d = Teleop::new(G, 1.0).drive(&twist(-0.6, 0.0)).unwrap();
        assert_eq!((d.wheels.right_rad_s, d.wheels.left_rad_s), (-1.0, -1.0));
    }

    fn state(seq: u64) -> proto::RobotState {
        let header = proto::Header {
            seq,
            stamp_ns: 0,
            clock: proto::ClockKind::Sim,
            sender: proto::SenderId { role: proto::Role::PlantSim, instance: 1 },
        };
        proto::RobotState { header, pose: proto::Pose::default(), wheels: proto::WheelSpeeds::default() }
    }

    fn at(ns: u64) -> proto::Header {
        let sender = proto::SenderId { role: proto::Role::Teleop, instance: 0 };
        proto::Header { seq: 0, stamp_ns: ns, clock: proto::ClockKind::Monotonic, sender }
    }

    #[test]
    fn the_loop_is_silent_until_a_twist_then_answers_each_state_and_zeroes_when_stale() {
        let sender = proto::SenderId { role: proto::Role::Teleop, instance: 3 };
        let mut l = TeleopLoop::new(Teleop::new(G, 100.0), sender, Some(500_000_000));
        assert_eq!(l.answer(&state(0), at(0)), None);
        l.on_twist(&twist(0.3, 0.6), 1_000_000_000).unwrap();
        let c = l.answer(&state(7), at(1_100_000_000)).unwrap();
        assert_eq!((c.state_seq, c.header.seq, c.header.sender), (7, 0, sender));
        assert!((c.wheels.right_rad_s - 4.0).abs() < 1e-12);
        let c = l.answer(&state(8), at(1_600_000_001)).unwrap();
        assert_eq!((c.wheels.right_rad_s, c.wheels.left_rad_s, c.header.seq), (0.0, 0.0, 1), "stale: zero");
        // A refused twist stops the wheels too.
        assert!(l.on_twist(&twist(f64::NAN, 0.0), 2_000_000_000).is_err());
        let c = l.answer(&state(9), at(2_000_000_000)).unwrap();
        assert_eq!((c.wheels.right_rad_s, l.refused), (0.0, 1));
    }

    #[test]
    fn non_finite_and_non_planar_twists_are_refused() {
        let t = Teleop::new(G, 10.0);
        assert_eq!(t.drive(&twist(f64::NAN, 0.0)), Err(TeleopError::NonFinite));
        assert_eq!(t.drive(&twist(0.0, f64::INFINITY)), Err(TeleopError::NonFinite));
        let mut sideways = twist(0.1, 0.0);
        sideways.linear.y = 0.1;
        assert_eq!(t.drive(&sideways), Err(TeleopError::NotPlanar));
    }
}
