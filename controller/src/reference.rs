//! The reference trajectory: a *reference robot* obeying the same model (4) as the
//! tracked robot, driven by v_r(t), ω_r(t) (docs/src/model.md, "Reference trajectory"), and
//! integrated with RK4.

use kinematics::{pose_rate, rk4_step, Pose, Twist};
use nalgebra::Vector3;
use std::f64::consts::PI;

/// The speed profile of the reference robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Profile {
    /// Constant v_r, ω_r: a circle of radius ≈ v_r/ω_r (the paper's scenario).
    Circle { v_m_s: f64, omega_rad_s: f64 },
    /// Constant v_r, ω_r = 0.
    Line { v_m_s: f64 },
    /// The speeds that move the axle along a lemniscate of Gerono
    /// x = a sin(Ωt), y = (a/2) sin(2Ωt) with Ω = 2π/period: a figure eight.
    FigureEight { size_m: f64, period_s: f64 },
}

impl Profile {
    /// (v_r, ω_r, v̇_r) at time t.
    pub fn speeds(&self, t_s: f64) -> (f64, f64, f64) {
        match *self {
            Profile::Circle { v_m_s, omega_rad_s } => (v_m_s, omega_rad_s, 0.0),
            Profile::Line { v_m_s } => (v_m_s, 0.0, 0.0),
            Profile::FigureEight { size_m: a, period_s } => {
                let w = 2.0 * PI / period_s;
                let (s1, c1) = (w * t_s).sin_cos();
                let (s2, c2) = (2.0 * w * t_s).sin_cos();
                let (dx, dy) = (a * w * c1, a * w * c2);
                let (ddx, ddy) = (-a * w * w * s1, -2.0 * a * w * w * s2);
                let v = dx.hypot(dy); // > 0: cos(Ωt) and cos(2Ωt) never vanish together
                (v, (dx * ddy - dy * ddx) / (v * v), (dx * ddx + dy * ddy) / v)
            }
        }
    }
}

/// One sample of the reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefSample {
    pub t_s: f64,
    pub pose: Pose,
    pub v_m_s: f64,
    pub omega_rad_s: f64,
    pub v_dot_m_s2: f64,
}

/// Integrates the reference robot forward in time.
impl RefSample {
    /// The `Reference` message of this sample, answering state `state_seq`.
    pub fn message(&self, header: proto::Header, state_seq: u64) -> proto::Reference {
        proto::Reference {
            header,
            state_seq,
            t_s: self.t_s,
            pose: self.pose.into(),
            v_m_s: self.v_m_s,
            omega_rad_s: self.omega_rad_s,
            v_dot_m_s2: self.v_dot_m_s2,
        }
    }
}

#[derive(Debug, Clone)]
pub struct ReferenceGenerator {
    profile: Profile,
    p_offset_m: f64,
    max_substep_ns: u64,
    t_ns: u64,
    pose: Vector3<f64>,
}

fn ns_to_s(ns: u64) -> f64 {
    ns as f64 / 1e9
}

impl ReferenceGenerator {
    /// `max_substep_ns`: longest RK4 step (the control period).
    pub fn new(profile: Profile, start: Pose, p_offset_m: f64, max_substep_ns: u64) -> Self {
        Self { profile, p_offset_m, max_substep_ns: max_substep_ns.max(1), t_ns: 0, pose: start.to_vector() }
    }

    /// The sample at `t_ns`, integrating forward from the last sample. Times earlier
    /// than the last sample return the last sample (the reference never runs back).
    pub fn sample_at(&mut self, t_ns: u64) -> RefSample {
        while self.t_ns < t_ns {
            let step_ns = (t_ns - self.t_ns).min(self.max_substep_ns);
            let t0 = ns_to_s(self.t_ns);
            let h = ns_to_s(step_ns);
            let d = self.p_offset_m;
            let profile = self.profile;
            self.pose = rk4_step(&self.pose, t0, h, |t, p| {
                let (v, w, _) = profile.speeds(t);
                pose_rate(d, p, Twist { v_m_s: v, omega_rad_s: w })
            });
            self.t_ns += step_ns;
        }
        let t_s = ns_to_s(self.t_ns);
        let (v, w, v_dot) = self.profile.speeds(t_s);
        RefSample { t_s, pose: Pose::from_vector(self.pose), v_m_s: v, omega_rad_s: w, v_dot_m_s2: v_dot }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_reference_is_a_circle_of_the_model() {
        // For constant v, ω the point P moves on a circle of radius √(v² + d²ω²)/ω
        // about a fixed centre; its heading is θ0 + ωt.
        let start = Pose::new(2.0, 0.0, PI / 2.0);
        let mut g = ReferenceGenerator::new(Profile::Circle { v_m_s: 2.0, omega_rad_s: 1.0 }, start, 0.3, 1_000_000);
        let radius = (4.0f64 + 0.09).sqrt();
        // Centre: the axle point M = P + d(cosθ, sinθ) turns on radius v/ω about it.
        let m0 = (2.0 + 0.3 * (PI / 2.0).cos(), 0.0 + 0.3 * (PI / 2.0).sin());
        let centre = (m0.0 - 2.0 * (PI / 2.0).sin(), m0.1 + 2.0 * (PI / 2.0).cos());
        for k in [1u64, 1000, 2500, 5000] {
            let s = g.sample_at(k * 1_000_000);
            let dist = (s.pose.x_m - centre.0).hypot(s.pose.y_m - centre.1);
            assert!((dist - radius).abs() < 1e-9, "t={} dist={dist}", s.t_s);
            assert!((s.pose.theta_rad - (PI / 2.0 + s.t_s)).abs() < 1e-9);
            assert_eq!((s.v_m_s, s.omega_rad_s, s.v_dot_m_s2), (2.0, 1.0, 0.0));
        }
    }

    #[test]
    fn figure_eight_closes_after_one_period() {
        let start = Pose::new(0.0, 0.0, PI / 4.0);
        let mut g =
            ReferenceGenerator::new(Profile::FigureEight { size_m: 2.0, period_s: 20.0 }, start, 0.3, 1_000_000);
        let quarter = g.sample_at(5_000_000_000);
        assert!(quarter.pose.x_m > 1.5, "first lobe reaches x ≈ a: {:?}", quarter.pose);
        let end = g.sample_at(20_000_000_000);
        assert!(end.pose.x_m.hypot(end.pose.y_m) < 1e-6, "closed: {:?}", end.pose);
        assert!((end.pose.theta_rad - PI / 4.0).abs() < 1e-6);
        // ω_r changes sign between the two lobes.
        assert!(g.profile.speeds(5.0).1 * g.profile.speeds(15.0).1 < 0.0);
    }

    #[test]
    fn line_goes_straight() {
        let mut g = ReferenceGenerator::new(Profile::Line { v_m_s: 1.5 }, Pose::new(0.0, 1.0, 0.0), 0.3, 1_000_000);
        let s = g.sample_at(2_000_000_000);
        assert!((s.pose.x_m - 3.0).abs() < 1e-12 && (s.pose.y_m - 1.0).abs() < 1e-12);
    }
}
