//! The plant: a differential-drive robot obeying model (2) with its *true* r, R and d,
//! integrated with classical RK4 while each wheel command is held for the step
//! (zero-order hold), with optional wheel-speed limits, first-order motor lag and
//! measurement noise and actuation delay ([`latency`]; all off in the paper scenario).
//!
//! Sans-IO. [`Plant`] is the physics; [`Lockstep`] and [`RealTime`] are the two
//! clocks of the simulator node, fed with commands and (for real time) the current
//! time, and returning the states to publish. The binary `src/main.rs` only moves
//! their messages over Zenoh.
//!
//! Order of use (lockstep): [`PlantConfig::from_text`], [`Lockstep::new`], then repeat
//! [`Lockstep::state`] → publish → [`Lockstep::handle_command`] until
//! [`Lockstep::finished`].

mod clocks;
mod config;
pub mod latency;
mod noise;

pub use clocks::{CommandOutcome, Counters, Lockstep, RealTime};
pub use config::{parse_histogram, NoiseParams, PlantConfig, PlantParams, RawLatency, RawPlant, RawPlantFile};
pub use latency::{DelayLine, LatencyParams};

use kinematics::{rk4_step, Geometry, Pose, WheelSpeeds};
use nalgebra::{SVector, Vector3};
use noise::Gaussian;

/// Why a command was not applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CommandRejected {
    #[error("wheel command is not finite")]
    NonFinite,
}

/// The simulated robot.
#[derive(Debug, Clone)]
pub struct Plant {
    params: PlantParams,
    pose: Vector3<f64>,
    /// Actual wheel speeds (equal to the held command without motor lag).
    wheels: WheelSpeeds,
    held: WheelSpeeds,
    noise: Gaussian,
}

impl Plant {
    pub fn new(params: PlantParams) -> Self {
        Self {
            pose: params.start.to_vector(),
            wheels: WheelSpeeds::ZERO,
            held: WheelSpeeds::ZERO,
            noise: Gaussian::new(params.noise.seed),
            params,
        }
    }

    pub fn params(&self) -> &PlantParams {
        &self.params
    }

    /// Holds a new wheel command, clamped to the wheel-speed limit. A non-finite
    /// command is rejected and the previous one stays held.
    pub fn apply_command(&mut self, cmd: WheelSpeeds) -> Result<(), CommandRejected> {
        if !cmd.is_finite() {
            return Err(CommandRejected::NonFinite);
        }
        let lim = self.params.wheel_speed_limit_rad_s;
        self.held =
            WheelSpeeds { right_rad_s: cmd.right_rad_s.clamp(-lim, lim), left_rad_s: cmd.left_rad_s.clamp(-lim, lim) };
        Ok(())
    }

    pub fn held_command(&self) -> WheelSpeeds {
        self.held
    }

    /// Integrates model (2) over `dt_s` with the held command (zero-order hold).
    pub fn step(&mut self, dt_s: f64) {
        let g: Geometry = self.params.geometry;
        let held = self.held;
        let tau = self.params.motor_time_constant_s;
        if tau == 0.0 {
            self.pose = rk4_step(&self.pose, 0.0, dt_s, |_, p| g.pose_rate_from_wheels(p, held));
            self.wheels = held;
        } else {
            // Augmented state (x, y, θ, ω1, ω2) with ω̇_i = (u_i − ω_i)/τ.
            let s = SVector::<f64, 5>::new(
                self.pose[0],
                self.pose[1],
                self.pose[2],
                self.wheels.right_rad_s,
                self.wheels.left_rad_s,
            );
            let next = rk4_step(&s, 0.0, dt_s, |_, s| {
                let w = WheelSpeeds { right_rad_s: s[3], left_rad_s: s[4] };
                let p = g.pose_rate_from_wheels(&Vector3::new(s[0], s[1], s[2]), w);
                SVector::<f64, 5>::new(
                    p[0],
                    p[1],
                    p[2],
                    (held.right_rad_s - s[3]) / tau,
                    (held.left_rad_s - s[4]) / tau,
                )
            });
            self.pose = Vector3::new(next[0], next[1], next[2]);
            self.wheels = WheelSpeeds { right_rad_s: next[3], left_rad_s: next[4] };
        }
    }

    /// The true pose and wheel speeds.
    pub fn truth(&self) -> (Pose, WheelSpeeds) {
        (Pose::from_vector(self.pose), self.wheels)
    }

    /// What a sensor would report: the truth plus the configured noise.
    pub fn measure(&mut self) -> (Pose, WheelSpeeds) {
        let (mut pose, mut wheels) = self.truth();
        let n = self.params.noise;
        if n.is_off() {
            return (pose, wheels);
        }
        pose.x_m += n.position_std_m * self.noise.sample();
        pose.y_m += n.position_std_m * self.noise.sample();
        pose.theta_rad += n.heading_std_rad * self.noise.sample();
        wheels.right_rad_s += n.wheel_speed_std_rad_s * self.noise.sample();
        wheels.left_rad_s += n.wheel_speed_std_rad_s * self.noise.sample();
        (pose, wheels)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> PlantParams {
        PlantParams {
            geometry: Geometry { wheel_radius_m: 0.15, half_track_m: 0.75, p_offset_m: 0.3 },
            start: Pose::new(2.0, -1.0, std::f64::consts::FRAC_PI_2),
            wheel_speed_limit_rad_s: f64::INFINITY,
            motor_time_constant_s: 0.0,
            noise: NoiseParams::OFF,
            latency: None,
        }
    }

    #[test]
    fn straight_drive_moves_r_times_omega() {
        let mut p = Plant::new(PlantParams { start: Pose::new(0.0, 0.0, 0.0), ..params() });
        p.apply_command(WheelSpeeds { right_rad_s: 10.0, left_rad_s: 10.0 }).unwrap();
        for _ in 0..1000 {
            p.step(1e-3);
        }
        let (pose, _) = p.truth();
        // v = r ω = 1.5 m/s for 1 s.
        assert!((pose.x_m - 1.5).abs() < 1e-12 && pose.y_m.abs() < 1e-12 && pose.theta_rad.abs() < 1e-12, "{pose:?}");
    }

    #[test]
    fn spin_in_place_moves_p_on_a_circle_of_radius_d() {
        // ω1 = −ω2: v = 0, ω = rω1/R; P (d behind the axle) circles the axle centre.
        let mut p = Plant::new(PlantParams { start: Pose::new(-0.3, 0.0, 0.0), ..params() });
        p.apply_command(WheelSpeeds { right_rad_s: 5.0, left_rad_s: -5.0 }).unwrap();
        for _ in 0..777 {
            p.step(1e-3);
            let (pose, _) = p.truth();
            assert!((pose.x_m.hypot(pose.y_m) - 0.3).abs() < 1e-9, "{pose:?}");
        }
        let (pose, _) = p.truth();
        assert!((pose.theta_rad - 0.15 * 5.0 / 0.75 * 0.777).abs() < 1e-12);
    }

    #[test]
    fn non_finite_commands_are_never_applied() {
        let mut p = Plant::new(params());
        p.apply_command(WheelSpeeds { right_rad_s: 1.0, left_rad_s: 2.0 }).unwrap();
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(
                p.apply_command(WheelSpeeds { right_rad_s: bad, left_rad_s: 0.0 }),
                Err(CommandRejected::NonFinite)
            );
            assert_eq!(p.held_command(), WheelSpeeds { right_rad_s: 1.0, left_rad_s: 2.0 });
        }
    }

    #[test]
    fn speed_limit_and_motor_lag() {
        let mut p = Plant::new(PlantParams { wheel_speed_limit_rad_s: 4.0, motor_time_constant_s: 0.05, ..params() });
        p.apply_command(WheelSpeeds { right_rad_s: 10.0, left_rad_s: -1.0 }).unwrap();
        assert_eq!(p.held_command(), WheelSpeeds { right_rad_s: 4.0, left_rad_s: -1.0 });
        for _ in 0..50 {
            p.step(1e-3);
        }
        // After one time constant a first-order lag reaches 1 − 1/e of the step.
        let (_, w) = p.truth();
        let expected = 4.0 * (1.0 - (-1.0f64).exp());
        assert!((w.right_rad_s - expected).abs() < 1e-6, "{} vs {expected}", w.right_rad_s);
    }

    #[test]
    fn noise_is_seeded_and_has_its_standard_deviation() {
        let noisy = PlantParams {
            noise: NoiseParams { position_std_m: 0.01, heading_std_rad: 0.0, wheel_speed_std_rad_s: 0.0, seed: 7 },
            ..params()
        };
        let mut a = Plant::new(noisy.clone());
        let mut b = Plant::new(noisy);
        let xs: Vec<f64> = (0..20_000).map(|_| a.measure().0.x_m - 2.0).collect();
        assert_eq!(xs[..10], (0..10).map(|_| b.measure().0.x_m - 2.0).collect::<Vec<_>>()[..]);
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
        assert!(mean.abs() < 3e-4 && (std - 0.01).abs() < 3e-4, "mean {mean} std {std}");
    }
}
