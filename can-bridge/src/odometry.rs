//! The bridge's odometry: the pose of the tracked point P from the two wheels'
//! encoder estimates, by model (2) of docs/src/model.md ("Odometry").

use crate::config::WheelConfig;
use crate::driver::EncoderSample;
use kinematics::{rk4_step, Geometry, Pose, WheelSpeeds};
use nalgebra::Vector3;

/// Pose and wheel speeds from encoder estimates, sans-IO.
#[derive(Debug, Clone)]
pub struct Odometry {
    geometry: Geometry,
    pose: Vector3<f64>,
    /// The estimates (right, left) the last step used.
    used: [Option<EncoderSample>; 2],
    wheels: WheelSpeeds,
}

impl Odometry {
    pub fn new(geometry: Geometry, start: Pose) -> Self {
        Self { geometry, pose: start.to_vector(), used: [None, None], wheels: WheelSpeeds::ZERO }
    }

    /// A pair of estimates (right, left). Returns `false`, changing nothing, unless both
    /// are new. Otherwise integrates model (2) over the wheel angles turned since the
    /// previous pair (from the encoder *positions*) and takes the wheel speeds.
    ///
    /// Over an interval of constant wheel speeds the pose change depends only on the
    /// angles turned, not on how long it took: model (2) is linear in the wheel speeds,
    /// so RK4 over a unit interval with the angle increments as "speeds" is RK4 over
    /// the true interval with the true speeds. The arrival times of the frames, which
    /// carry bus and scheduling jitter, do not enter; and the positions see a set-point
    /// change inside the interval, which the velocity estimate at either end does not.
    pub fn update(&mut self, wheels: [&WheelConfig; 2], samples: [EncoderSample; 2]) -> bool {
        if self.used.iter().zip(&samples).any(|(u, s)| u.is_some_and(|u| u.count == s.count)) {
            return false;
        }
        if let [Some(r), Some(l)] = self.used {
            let per_unit = WheelSpeeds {
                right_rad_s: wheels[0].wheel_rad(samples[0].pos_turns - r.pos_turns),
                left_rad_s: wheels[1].wheel_rad(samples[1].pos_turns - l.pos_turns),
            };
            let g = self.geometry;
            self.pose = rk4_step(&self.pose, 0.0, 1.0, |_, p| g.pose_rate_from_wheels(p, per_unit));
        }
        self.used = samples.map(Some);
        self.wheels = WheelSpeeds {
            right_rad_s: wheels[0].wheel_rad_s(samples[0].vel_turns_s),
            left_rad_s: wheels[1].wheel_rad_s(samples[1].vel_turns_s),
        };
        true
    }

    pub fn pose(&self) -> Pose {
        Pose::from_vector(self.pose)
    }

    /// The wheel speeds of the last estimates, rad/s.
    pub fn wheel_speeds(&self) -> WheelSpeeds {
        self.wheels
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wheel(direction: f64) -> WheelConfig {
        WheelConfig {
            interface: "vcan0".into(),
            drive: crate::config::DriveKind::Odrive,
            node_id: 0,
            channel: 0,
            counts_per_turn: 1.0,
            velocity_unit: crate::cia402_driver::VelocityUnit::CountsPerS,
            actual_velocity_unit: crate::cia402_driver::VelocityUnit::CountsPerS,
            heartbeat_consumer: true,
            gear_ratio: 2.0,
            direction,
            max_wheel_speed_rad_s: 10.0,
            max_wheel_accel_rad_s2: 10.0,
        }
    }

    fn sample(pos_turns: f64, count: u64) -> EncoderSample {
        EncoderSample { pos_turns, vel_turns_s: 0.0, at_ns: 0, count }
    }

    #[test]
    fn equal_turns_move_p_straight_ahead_by_the_arc_length() {
        let g = Geometry { wheel_radius_m: 0.1, half_track_m: 0.3, p_offset_m: 0.0 };
        let mut odo = Odometry::new(g, Pose::new(0.0, 0.0, 0.0));
        let (r, l) = (wheel(1.0), wheel(-1.0));
        assert!(odo.update([&r, &l], [sample(0.0, 1), sample(0.0, 1)]));
        assert!(!odo.update([&r, &l], [sample(2.0, 2), sample(-2.0, 1)]), "the left estimate is not new");
        // Two motor turns through a 2:1 gear are one wheel turn: 2π·0.1 m, mirrored left.
        assert!(odo.update([&r, &l], [sample(2.0, 2), sample(-2.0, 2)]));
        let p = odo.pose();
        assert!((p.x_m - std::f64::consts::TAU * 0.1).abs() < 1e-12, "{p:?}");
        assert!(p.y_m.abs() < 1e-12 && p.theta_rad.abs() < 1e-12, "{p:?}");
    }
}
