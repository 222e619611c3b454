//! Equation-level tests of the adaptive sliding-mode law against values derived by
//! hand from docs/src/model.md's equations (worked out in the comments), not produced by the
//! code under test.

use controller::law::{reaching_law, AdaptiveSmc, GainSchedule, Gains, SmcParams, TrackingError};
use controller::reference::RefSample;
use kinematics::Pose;
use proto::guard;

const K5: Gains = Gains { k11: 5.0, k12: 5.0, k21: 5.0, k22: 5.0 };

fn params(beta_hat_init: [f64; 2]) -> SmcParams {
    SmcParams {
        p_offset_m: 0.3,
        delta: [0.05; 2],
        alpha: [0.5; 2],
        gamma: [6.0; 2],
        lambda: 1.0,
        g_min: 0.1,
        beta_hat_init,
    }
}

/// A reference at the origin heading +x, and a robot pose giving the error p_e.
fn setup(p_e: (f64, f64, f64), v_dot: f64) -> (Pose, RefSample) {
    let reference =
        RefSample { t_s: 0.0, pose: Pose::new(0.0, 0.0, 0.0), v_m_s: 2.0, omega_rad_s: 1.0, v_dot_m_s2: v_dot };
    // With the robot heading −θ_e at (−x_e', −y_e') rotated: choose the robot pose so
    // that eq. (5) gives exactly p_e: robot at θ = −θ_e, position = −Rot(θ) p_e.
    let th = -p_e.2;
    let (s, c) = th.sin_cos();
    let pose = Pose::new(-(c * p_e.0 - s * p_e.1), -(s * p_e.0 + c * p_e.1), th);
    (pose, reference)
}

fn close(what: &str, got: f64, want: f64) {
    assert!((got - want).abs() <= 1e-12 * want.abs().max(1.0), "{what}: got {got}, want {want}");
}

#[test]
fn tracking_error_eq5_at_the_paper_start() {
    // Robot (2, −1, π/2), reference (2, 0, π/2): Δ = (0, 1); x_e = sin(π/2)·1 = 1.
    let e = TrackingError::between(
        &Pose::new(2.0, -1.0, std::f64::consts::FRAC_PI_2),
        &Pose::new(2.0, 0.0, std::f64::consts::FRAC_PI_2),
    );
    close("x_e", e.x_e_m, 1.0);
    close("y_e", e.y_e_m, 0.0);
    close("θ_e", e.theta_e_rad, 0.0);
    // θ_e wraps: θ_r − θ = 3 − (−3) = 6 → 6 − 2π.
    let e = TrackingError::between(&Pose::new(0.0, 0.0, -3.0), &Pose::new(0.0, 0.0, 3.0));
    close("wrapped θ_e", e.theta_e_rad, 6.0 - 2.0 * std::f64::consts::PI);
}

#[test]
fn reaching_law_eq11() {
    // ρ(1) = 5·1·1/1.05 + 5 = 9.761904…; odd in s; ρ(0) = 0.
    close("ρ(1)", reaching_law(1.0, 5.0, 5.0, 0.5, 0.05), 5.0 / 1.05 + 5.0);
    close("ρ(−1)", reaching_law(-1.0, 5.0, 5.0, 0.5, 0.05), -(5.0 / 1.05 + 5.0));
    // ρ(0.25) = 5·0.5·0.25/0.3 + 1.25 = 2.0833… + 1.25.
    close("ρ(0.25)", reaching_law(0.25, 5.0, 5.0, 0.5, 0.05), 5.0 * 0.5 * 0.25 / 0.3 + 1.25);
    assert_eq!(reaching_law(0.0, 5.0, 5.0, 0.5, 0.05), 0.0);
}

#[test]
fn control_law_eq13_and_adaptation_eq18_at_the_paper_start() {
    // p_e = (1, 0, 0), v_r = 2, ω_r = 1, v̇_r = 0, β̂ = (0, 0):
    // ξ = 0, ξ_v = 0, ξ_y = 2; s = (1, 0); ρ1 = 9.7619…, ρ2 = 0;
    // g = 1 + 2(1 − 0.3) = 2.4; ω = (1 + 2(0 − 0.3)) / 2.4 = 1/6;
    // v = 0 + 2 + 0 + ρ1 = 11.7619…; wheels = 0 (β̂ = 0).
    let (pose, r) = setup((1.0, 0.0, 0.0), 0.0);
    let mut smc = AdaptiveSmc::new(params([0.0, 0.0]), GainSchedule::Fixed(K5));
    let out = smc.step(&pose, &r, 0.0);
    close("s1", out.s1, 1.0);
    close("s2", out.s2, 0.0);
    close("ω", out.omega_rad_s, 1.0 / 6.0);
    let v = 2.0 + 5.0 / 1.05 + 5.0;
    close("v", out.v_m_s, v);
    assert_eq!((out.wheels.right_rad_s, out.wheels.left_rad_s), (0.0, 0.0));
    assert_eq!(out.guards & guard::PROJECTION_ACTIVE, guard::PROJECTION_ACTIVE, "β̂2 = 0 ≤ λ");
    // (18): β̂1' = γ1 s1 v = 6v; f0 = 6(−s1 y_e ω + s2 ω g) = 0; β̂2 = 0 ≤ λ = 1 so
    // f = (1 − 0)(0 − 1)² = 1. Euler over 1 ms happens at the next step.
    let next = smc.step(&pose, &r, 0.001);
    close("β̂1(1)", next.beta_hat[0], 0.001 * 6.0 * v);
    close("β̂2(1)", next.beta_hat[1], 0.001);
    // Now (14): ω1 = β̂1 v + β̂2 ω, ω2 = β̂1 v − β̂2 ω with this step's v, ω.
    close("ω1", next.wheels.right_rad_s, next.beta_hat[0] * next.v_m_s + next.beta_hat[1] * next.omega_rad_s);
    close("ω2", next.wheels.left_rad_s, next.beta_hat[0] * next.v_m_s - next.beta_hat[1] * next.omega_rad_s);
}

#[test]
fn control_law_eq13_general_state() {
    // p_e = (0.1, −0.2, 0.3), v_r = 2, ω_r = 1, v̇_r = 0.5, β̂ = (2, 3) (> λ: no
    // projection). Values from docs/src/model.md's formulas evaluated separately:
    // ξ = atan(−0.4), s2 = 0.3 + ξ = −0.08050637711236491,
    // g = 1 + (2/1.16)(0.1 − 0.3) = 0.6551724137931034,
    // ω = 0.24574361128039734, v = 3.504272871382994,
    // ω1 = 7.74577657660718, ω2 = 6.271314908924796,
    // β̂1' = 6·0.1·v = 2.102563722829797, β̂2' = f0 = −0.0482820692003911.
    let (pose, r) = setup((0.1, -0.2, 0.3), 0.5);
    let mut smc = AdaptiveSmc::new(params([2.0, 3.0]), GainSchedule::Fixed(K5));
    let out = smc.step(&pose, &r, 0.0);
    close("x_e", out.error.x_e_m, 0.1);
    close("y_e", out.error.y_e_m, -0.2);
    close("s2", out.s2, -0.08050637711236491);
    close("ω", out.omega_rad_s, 0.24574361128039734);
    close("v", out.v_m_s, 3.504272871382994);
    close("ω1", out.wheels.right_rad_s, 7.74577657660718);
    close("ω2", out.wheels.left_rad_s, 6.271314908924796);
    assert_eq!(out.guards, 0, "no guard fires here");
    let next = smc.step(&pose, &r, 0.01);
    close("β̂1", next.beta_hat[0], 2.0 + 0.01 * 2.102563722829797);
    close("β̂2", next.beta_hat[1], 3.0 - 0.01 * 0.0482820692003911);
}

#[test]
fn singular_denominator_is_guarded_with_its_sign() {
    // p_e = (−0.22, 0, 0): g = 1 + 2(−0.22 − 0.3) = −0.04, |g| < g_min = 0.1, so the
    // law divides by −0.1: ω = (1 + 2(0 − 0.3) + 0)/(−0.1) = −4;
    // v = 2 + ρ1(−0.22) = 2 − 3.0109101243725083.
    let (pose, r) = setup((-0.22, 0.0, 0.0), 0.0);
    let mut smc = AdaptiveSmc::new(params([1.0, 2.0]), GainSchedule::Fixed(K5));
    let out = smc.step(&pose, &r, 0.0);
    assert_ne!(out.guards & guard::DENOMINATOR_CLAMPED, 0);
    close("ω", out.omega_rad_s, -4.0);
    close("v", out.v_m_s, 2.0 - 3.0109101243725083);
    // And docs/src/model.md's example: v_r = 2, d = 0.3 makes g = 0 at x_e = −0.2; the
    // command stays finite.
    let (pose, r) = setup((-0.2, 0.0, 0.0), 0.0);
    let out = smc.step(&pose, &r, 0.0);
    assert_ne!(out.guards & guard::DENOMINATOR_CLAMPED, 0);
    assert!(out.wheels.is_finite());
}

#[test]
fn non_finite_input_never_becomes_a_command() {
    let (mut pose, r) = setup((1.0, 0.0, 0.0), 0.0);
    pose.x_m = f64::NAN;
    let mut smc = AdaptiveSmc::new(params([1.0, 2.0]), GainSchedule::Fixed(K5));
    let out = smc.step(&pose, &r, 0.001);
    assert_ne!(out.guards & guard::NON_FINITE_OUTPUT, 0);
    assert_eq!((out.wheels.right_rad_s, out.wheels.left_rad_s), (0.0, 0.0));
    assert_eq!(smc.beta_hat(), [1.0, 2.0], "estimates untouched by a bad step");
}
