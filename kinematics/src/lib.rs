//! Kinematics of a differential-drive robot, written for the point P that lies on the
//! robot's axis at distance `d` behind the wheel axle (docs/src/model.md, "Notation").
//!
//! Pure functions, no I/O. Used by three parties that must agree bit for bit:
//! the controller's reference robot, the plant simulator and (later) odometry.
//!
//! Order of use: build a [`Geometry`], convert wheel speeds to a body twist with
//! [`Geometry::twist_from_wheels`] (eq. 3 inverted), integrate the pose with
//! [`rk4_step`] over the model [`pose_rate`] (eq. 4 as corrected by docs/src/model.md).

pub mod delay;

use nalgebra::{Matrix3x2, Vector2, Vector3};

use std::f64::consts::PI;

/// Pose of point P in the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_rad: f64,
}

impl Pose {
    pub const fn new(x_m: f64, y_m: f64, theta_rad: f64) -> Self {
        Self { x_m, y_m, theta_rad }
    }

    pub fn to_vector(self) -> Vector3<f64> {
        Vector3::new(self.x_m, self.y_m, self.theta_rad)
    }

    pub fn from_vector(v: Vector3<f64>) -> Self {
        Self::new(v[0], v[1], v[2])
    }

    pub fn is_finite(&self) -> bool {
        self.x_m.is_finite() && self.y_m.is_finite() && self.theta_rad.is_finite()
    }
}

/// Body twist: heading linear speed `v` and angular speed `ω` (eq. 3).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    pub v_m_s: f64,
    pub omega_rad_s: f64,
}

/// Wheel angular speeds, ω1 = right, ω2 = left (docs/src/model.md, "Notation").
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelSpeeds {
    pub right_rad_s: f64,
    pub left_rad_s: f64,
}

impl WheelSpeeds {
    pub const ZERO: Self = Self { right_rad_s: 0.0, left_rad_s: 0.0 };

    pub fn is_finite(&self) -> bool {
        self.right_rad_s.is_finite() && self.left_rad_s.is_finite()
    }
}

/// Robot geometry: wheel radius r, half track width R (track = 2R), offset d of P
/// behind the axle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    pub wheel_radius_m: f64,
    pub half_track_m: f64,
    pub p_offset_m: f64,
}

impl Geometry {
    /// v = r(ω1+ω2)/2, ω = r(ω1−ω2)/(2R): eq. (3) inverted.
    pub fn twist_from_wheels(&self, w: WheelSpeeds) -> Twist {
        let r = self.wheel_radius_m;
        Twist {
            v_m_s: r * (w.right_rad_s + w.left_rad_s) / 2.0,
            omega_rad_s: r * (w.right_rad_s - w.left_rad_s) / (2.0 * self.half_track_m),
        }
    }

    /// ω1 = v/r + Rω/r, ω2 = v/r − Rω/r: eq. (3).
    pub fn wheels_from_twist(&self, t: Twist) -> WheelSpeeds {
        let r = self.wheel_radius_m;
        let big_r = self.half_track_m;
        WheelSpeeds {
            right_rad_s: t.v_m_s / r + big_r * t.omega_rad_s / r,
            left_rad_s: t.v_m_s / r - big_r * t.omega_rad_s / r,
        }
    }

    /// The 3×2 input matrix of eq. (2), mapping (ω1, ω2) to (ẋ, ẏ, θ̇) at heading θ.
    pub fn wheel_jacobian(&self, theta_rad: f64) -> Matrix3x2<f64> {
        let (s, c) = theta_rad.sin_cos();
        let r = self.wheel_radius_m;
        let k = r / (2.0 * self.half_track_m);
        let d = self.p_offset_m;
        Matrix3x2::new(
            r / 2.0 * c + k * d * s,
            r / 2.0 * c - k * d * s,
            r / 2.0 * s - k * d * c,
            r / 2.0 * s + k * d * c,
            k,
            -k,
        )
    }

    /// Pose rate of P under constant wheel speeds: eq. (2).
    pub fn pose_rate_from_wheels(&self, pose: &Vector3<f64>, w: WheelSpeeds) -> Vector3<f64> {
        self.wheel_jacobian(pose[2]) * Vector2::new(w.right_rad_s, w.left_rad_s)
    }
}

/// Pose rate of P: eq. (4) with docs/src/model.md's corrected second row,
/// ẋ = v cosθ + d ω sinθ, ẏ = v sinθ − d ω cosθ, θ̇ = ω.
pub fn pose_rate(p_offset_m: f64, pose: &Vector3<f64>, twist: Twist) -> Vector3<f64> {
    let (s, c) = pose[2].sin_cos();
    let d = p_offset_m;
    Vector3::new(
        twist.v_m_s * c + d * twist.omega_rad_s * s,
        twist.v_m_s * s - d * twist.omega_rad_s * c,
        twist.omega_rad_s,
    )
}

/// One classical fourth-order Runge–Kutta step of ẋ = f(t, x) from `t_s` over `dt_s`.
/// A zero-order hold is an `f` that ignores `t`.
pub fn rk4_step<const N: usize>(
    state: &nalgebra::SVector<f64, N>,
    t_s: f64,
    dt_s: f64,
    f: impl Fn(f64, &nalgebra::SVector<f64, N>) -> nalgebra::SVector<f64, N>,
) -> nalgebra::SVector<f64, N> {
    let half = dt_s / 2.0;
    let k1 = f(t_s, state);
    let k2 = f(t_s + half, &(state + k1 * half));
    let k3 = f(t_s + half, &(state + k2 * half));
    let k4 = f(t_s + dt_s, &(state + k3 * dt_s));
    state + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt_s / 6.0)
}

/// Wraps an angle into (−π, π] (docs/src/model.md, "Tracking error and switching functions").
pub fn wrap_angle(a_rad: f64) -> f64 {
    if a_rad > -PI && a_rad <= PI {
        return a_rad;
    }
    let w = (a_rad + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

impl From<proto::Pose> for Pose {
    fn from(p: proto::Pose) -> Self {
        Self::new(p.x_m, p.y_m, p.theta_rad)
    }
}

impl From<Pose> for proto::Pose {
    fn from(p: Pose) -> Self {
        Self { x_m: p.x_m, y_m: p.y_m, theta_rad: p.theta_rad }
    }
}

impl From<proto::WheelSpeeds> for WheelSpeeds {
    fn from(w: proto::WheelSpeeds) -> Self {
        Self { right_rad_s: w.right_rad_s, left_rad_s: w.left_rad_s }
    }
}

impl From<WheelSpeeds> for proto::WheelSpeeds {
    fn from(w: WheelSpeeds) -> Self {
        Self { right_rad_s: w.right_rad_s, left_rad_s: w.left_rad_s }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: Geometry = Geometry { wheel_radius_m: 0.15, half_track_m: 0.75, p_offset_m: 0.3 };

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b} (tol {tol})");
    }

    #[test]
    fn wrap_angle_lands_in_half_open_interval() {
        for (input, expected) in [
            (0.0, 0.0),
            (PI, PI),
            (-PI, PI),
            (3.0 * PI, PI),
            (2.0 * PI + 0.5, 0.5),
            (-2.0 * PI - 0.5, -0.5),
            (7.0, 7.0 - 2.0 * PI),
        ] {
            close(wrap_angle(input), expected, 1e-12);
        }
    }

    #[test]
    fn twist_and_wheels_are_inverse() {
        let t = Twist { v_m_s: 1.3, omega_rad_s: -0.7 };
        let back = PAPER.twist_from_wheels(PAPER.wheels_from_twist(t));
        close(back.v_m_s, t.v_m_s, 1e-12);
        close(back.omega_rad_s, t.omega_rad_s, 1e-12);
        // Hand value: v = 1, ω = 0 → both wheels 1/r = 6.667 rad/s.
        let w = PAPER.wheels_from_twist(Twist { v_m_s: 1.0, omega_rad_s: 0.0 });
        close(w.right_rad_s, 1.0 / 0.15, 1e-12);
        close(w.left_rad_s, 1.0 / 0.15, 1e-12);
    }

    #[test]
    fn model_2_equals_model_4_after_substituting_3() {
        // docs/src/model.md notes the corrected (4) is consistent with (2) and (3).
        for theta in [0.0, 0.4, 1.9, -2.6] {
            let pose = Vector3::new(0.2, -1.0, theta);
            let w = WheelSpeeds { right_rad_s: 9.0, left_rad_s: 4.0 };
            let via2 = PAPER.pose_rate_from_wheels(&pose, w);
            let via4 = pose_rate(PAPER.p_offset_m, &pose, PAPER.twist_from_wheels(w));
            for i in 0..3 {
                close(via2[i], via4[i], 1e-12);
            }
        }
    }

    #[test]
    fn model_satisfies_nonholonomic_constraint_1() {
        // (1): ẋ sinθ − ẏ cosθ − d θ̇ = 0.
        let pose = Vector3::new(0.0, 0.0, 0.8);
        let rate = pose_rate(0.3, &pose, Twist { v_m_s: 2.0, omega_rad_s: 1.5 });
        let (s, c) = 0.8f64.sin_cos();
        close(rate[0] * s - rate[1] * c - 0.3 * rate[2], 0.0, 1e-12);
    }

    #[test]
    fn rk4_integrates_a_circle_to_its_closed_form() {
        // With constant v, ω the heading is θ0 + ωt and, for d = 0, the position moves on
        // a circle of radius v/ω: x(t) = (v/ω) sin(ωt), y(t) = (v/ω)(1 − cos(ωt)).
        let twist = Twist { v_m_s: 2.0, omega_rad_s: 1.0 };
        let mut s = Vector3::zeros();
        let dt = 1e-3;
        for _ in 0..1000 {
            s = rk4_step(&s, 0.0, dt, |_, p| pose_rate(0.0, p, twist));
        }
        close(s[0], 2.0 * 1f64.sin(), 1e-10);
        close(s[1], 2.0 * (1.0 - 1f64.cos()), 1e-10);
        close(s[2], 1.0, 1e-12);
    }
}
