//! The tracking laws: the paper's adaptive sliding-mode controller (with fixed or
//! fuzzy-scheduled gains) and the Kanayama et al. (1990) baseline.
//!
//! Every step takes the measured pose, the reference sample and the time since the
//! previous step, and cannot fail: it guards the singular denominator of (13),
//! projects the estimate of (18), and reports which guard fired.

use crate::fuzzy::Mamdani;
use crate::limits::{applied_twist, Adaptation, Limited};
use crate::reference::RefSample;
use kinematics::{wrap_angle, Pose, WheelSpeeds};
use proto::guard;

/// Tracking error of eq. (5) in the robot frame, θ_e wrapped into (−π, π].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrackingError {
    pub x_e_m: f64,
    pub y_e_m: f64,
    pub theta_e_rad: f64,
}

impl TrackingError {
    /// Eq. (5): p_e = Rot(θ)ᵀ (q_r − q).
    pub fn between(pose: &Pose, reference: &Pose) -> Self {
        let (s, c) = pose.theta_rad.sin_cos();
        let dx = reference.x_m - pose.x_m;
        let dy = reference.y_m - pose.y_m;
        Self {
            x_e_m: c * dx + s * dy,
            y_e_m: -s * dx + c * dy,
            theta_e_rad: wrap_angle(reference.theta_rad - pose.theta_rad),
        }
    }

    pub fn position_m(&self) -> f64 {
        self.x_e_m.hypot(self.y_e_m)
    }
}

/// Reaching-law gains k_i1, k_i2 of eq. (11).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Gains {
    pub k11: f64,
    pub k12: f64,
    pub k21: f64,
    pub k22: f64,
}

/// The fixed parameters of the adaptive sliding-mode law (docs/src/model.md).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmcParams {
    /// d, the distance of P behind the axle: the only geometry the controller knows.
    pub p_offset_m: f64,
    pub delta: [f64; 2],
    pub alpha: [f64; 2],
    pub gamma: [f64; 2],
    /// λ of the projection in (18), 0 < λ ≤ β2.
    pub lambda: f64,
    /// Smallest |g| used in the denominator of (13).
    pub g_min: f64,
    pub beta_hat_init: [f64; 2],
}

/// Where the reaching-law gains come from.
#[derive(Debug, Clone)]
pub enum GainSchedule {
    /// "Conventional": fixed gains.
    Fixed(Gains),
    /// Table 1: one Mamdani system per switching function, input |s_i|, outputs
    /// (k_i1, k_i2) at output indices `outputs`.
    Fuzzy { s1: Box<Mamdani>, s2: Box<Mamdani>, outputs: [usize; 2] },
}

impl GainSchedule {
    fn gains(&mut self, s1: f64, s2: f64) -> (Gains, bool) {
        match self {
            GainSchedule::Fixed(g) => (*g, false),
            GainSchedule::Fuzzy { s1: f1, s2: f2, outputs } => {
                // The output indices were looked up by name when the systems loaded.
                let [a, b] = *outputs;
                let (e1, out1) = f1.evaluate_in_place(&[s1.abs()]);
                let (k11, k12) = (out1[a], out1[b]);
                let (e2, out2) = f2.evaluate_in_place(&[s2.abs()]);
                let (k21, k22) = (out2[a], out2[b]);
                (Gains { k11, k12, k21, k22 }, e1.input_clamped || e2.input_clamped)
            }
        }
    }
}

/// What one step computed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepOutput {
    pub error: TrackingError,
    pub s1: f64,
    pub s2: f64,
    pub gains: Gains,
    /// Estimates used for this step's wheel command.
    pub beta_hat: [f64; 2],
    pub v_m_s: f64,
    pub omega_rad_s: f64,
    pub wheels: WheelSpeeds,
    /// Bit set of [`proto::guard`] flags.
    pub guards: u8,
}

/// Eq. (11): ρ(s) = k1 |s|^α s/(|s|+δ) + k2 s, so that ṡ = −ρ(s).
pub fn reaching_law(s: f64, k1: f64, k2: f64, alpha: f64, delta: f64) -> f64 {
    k1 * s.abs().powf(alpha) * s / (s.abs() + delta) + k2 * s
}

/// The adaptive sliding-mode controller of sections 3.1–3.4, as corrected by docs/src/model.md.
#[derive(Debug, Clone)]
pub struct AdaptiveSmc {
    params: SmcParams,
    schedule: GainSchedule,
    beta_hat: [f64; 2],
    /// d/dt β̂ computed in the previous step, applied once the step's length is known.
    pending_rate: [f64; 2],
    /// What the previous step's adaptation was computed from, for [`ControlLaw::applied`].
    last: Option<AdaptInputs>,
}

/// The terms of the adaptive law (18) one step computed with, but v and ω.
#[derive(Debug, Clone, Copy, PartialEq)]
struct AdaptInputs {
    s: [f64; 2],
    y_e: f64,
    g: f64,
    v: f64,
    omega: f64,
    beta_hat: [f64; 2],
}

impl AdaptiveSmc {
    pub fn new(params: SmcParams, schedule: GainSchedule) -> Self {
        Self { beta_hat: params.beta_hat_init, params, schedule, pending_rate: [0.0; 2], last: None }
    }

    pub fn beta_hat(&self) -> [f64; 2] {
        self.beta_hat
    }

    /// One control step. `dt_s` is the time since the previous step (0 for the first);
    /// it completes the explicit-Euler update of β̂ begun in the previous step, so that
    /// β̂(k) = β̂(k−1) + dt·β̂̇(k−1).
    pub fn step(&mut self, pose: &Pose, r: &RefSample, dt_s: f64) -> StepOutput {
        let p = &self.params;
        for i in 0..2 {
            self.beta_hat[i] += dt_s * self.pending_rate[i];
        }
        let mut guards = 0u8;
        let e = TrackingError::between(pose, &r.pose);
        let (x_e, y_e, th_e) = (e.x_e_m, e.y_e_m, e.theta_e_rad);
        let d = p.p_offset_m;
        let v_r = r.v_m_s;
        let w_r = r.omega_rad_s;

        // ξ = atan(v_r y_e) and its partials (docs/src/model.md, "Control law").
        let xi = (v_r * y_e).atan();
        let den = 1.0 + (v_r * y_e).powi(2);
        let xi_v = y_e / den;
        let xi_y = v_r / den;

        // Switching functions, eq. (9).
        let s1 = x_e;
        let s2 = th_e + xi;

        let (gains, clamped) = self.schedule.gains(s1, s2);
        guards |= if clamped { guard::FUZZY_INPUT_CLAMPED } else { 0 };
        let rho1 = reaching_law(s1, gains.k11, gains.k12, p.alpha[0], p.delta[0]);
        let rho2 = reaching_law(s2, gains.k21, gains.k22, p.alpha[1], p.delta[1]);

        // Control law, eq. (13), with docs/src/model.md's corrections: "d ω_r cos θ" is
        // d ω_r cos θ_e; the denominator g = 1 + ξ_y (x_e − d) is guarded by g_min;
        // ω is computed first, then v (which uses ω).
        let g = 1.0 + xi_y * (x_e - d);
        let clamp_g = g.abs() < p.g_min;
        guards |= if clamp_g { guard::DENOMINATOR_CLAMPED } else { 0 };
        let g_used = match (clamp_g, g < 0.0) {
            (false, _) => g,
            (true, true) => -p.g_min,
            (true, false) => p.g_min,
        };
        let omega = (w_r + xi_v * r.v_dot_m_s2 + xi_y * (v_r * th_e.sin() - d * w_r * th_e.cos()) + rho2) / g_used;
        let v = y_e * omega + v_r * th_e.cos() + d * w_r * th_e.sin() + rho1;

        // Wheel commands, eq. (14): ω1 = β̂1 v + β̂2 ω, ω2 = β̂1 v − β̂2 ω.
        let [b1, b2] = self.beta_hat;
        let mut wheels = WheelSpeeds { right_rad_s: b1 * v + b2 * omega, left_rad_s: b1 * v - b2 * omega };

        let (rate1, rate2, projected) = adaptation_rates(p, [s1, s2], y_e, v, omega, g, b2);
        guards |= if projected { guard::PROJECTION_ACTIVE } else { 0 };

        if !(wheels.is_finite() && rate1.is_finite() && rate2.is_finite()) {
            // Never send a non-finite command; keep the estimates where they were.
            guards |= guard::NON_FINITE_OUTPUT;
            wheels = WheelSpeeds::ZERO;
            self.pending_rate = [0.0; 2];
            self.last = None;
        } else {
            self.pending_rate = [rate1, rate2];
            self.last = Some(AdaptInputs { s: [s1, s2], y_e, g, v, omega, beta_hat: [b1, b2] });
        }

        StepOutput { error: e, s1, s2, gains, beta_hat: [b1, b2], v_m_s: v, omega_rad_s: omega, wheels, guards }
    }

    /// The wheel limits changed this step's command (docs/src/model.md, "Wheel limits"):
    /// the estimates' next update, eq. (18), is computed from the body speeds the
    /// applied wheel speeds stand for ([`Adaptation::Applied`]), or is none at all
    /// ([`Adaptation::Conditional`]).
    pub fn applied(&mut self, limited: &Limited, adaptation: Adaptation) {
        let Some(a) = self.last else { return };
        if !limited.is_limited() {
            return;
        }
        self.pending_rate = match adaptation {
            Adaptation::Conditional => [0.0; 2],
            Adaptation::Applied => {
                let (v, omega) = applied_twist(a.v, a.omega, a.beta_hat, limited);
                let (rate1, rate2, _) = adaptation_rates(&self.params, a.s, a.y_e, v, omega, a.g, a.beta_hat[1]);
                match rate1.is_finite() && rate2.is_finite() {
                    true => [rate1, rate2],
                    false => [0.0; 2],
                }
            }
        };
    }
}

/// Adaptive law, eq. (18) as corrected in docs/src/model.md ("Adaptive law"): s1, not s2,
/// in the first term of β̂2's law; the unguarded g of (13); the projection f(β̂2).
/// The rates (dβ̂1/dt, dβ̂2/dt) and whether the projection was active.
fn adaptation_rates(p: &SmcParams, s: [f64; 2], y_e: f64, v: f64, omega: f64, g: f64, b2: f64) -> (f64, f64, bool) {
    let rate1 = p.gamma[0] * s[0] * v;
    let f0 = p.gamma[1] * (-s[0] * y_e * omega + s[1] * omega * g);
    // Written so that a NaN estimate projects, as `β̂2 > λ` is false for it.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    let projected = !(b2 > p.lambda);
    let f = if projected { (p.lambda - b2) * (f0 - p.lambda).powi(2) } else { 0.0 };
    (rate1, f0 + f, projected)
}

/// Gains and nominal geometry of the Kanayama et al. (1990) baseline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KanayamaParams {
    pub k_x_per_s: f64,
    pub k_y_per_m2: f64,
    pub k_theta_per_m: f64,
    /// Nominal r and R: Kanayama's law is not adaptive, so it needs them.
    pub nominal_wheel_radius_m: f64,
    pub nominal_half_track_m: f64,
}

/// Kanayama et al. (1990): v = v_r cos θ_e + K_x x_e, ω = ω_r + v_r (K_y y_e + K_θ sin θ_e),
/// mapped to wheels with the nominal r and R by eq. (3).
#[derive(Debug, Clone)]
pub struct Kanayama {
    params: KanayamaParams,
}

impl Kanayama {
    pub fn new(params: KanayamaParams) -> Self {
        Self { params }
    }

    pub fn params(&self) -> &KanayamaParams {
        &self.params
    }

    pub fn step(&mut self, pose: &Pose, r: &RefSample) -> StepOutput {
        let p = &self.params;
        let e = TrackingError::between(pose, &r.pose);
        let v = r.v_m_s * e.theta_e_rad.cos() + p.k_x_per_s * e.x_e_m;
        let omega = r.omega_rad_s + r.v_m_s * (p.k_y_per_m2 * e.y_e_m + p.k_theta_per_m * e.theta_e_rad.sin());
        let b = [1.0 / p.nominal_wheel_radius_m, p.nominal_half_track_m / p.nominal_wheel_radius_m];
        let mut wheels = WheelSpeeds { right_rad_s: b[0] * v + b[1] * omega, left_rad_s: b[0] * v - b[1] * omega };
        let mut guards = 0;
        if !wheels.is_finite() {
            guards |= guard::NON_FINITE_OUTPUT;
            wheels = WheelSpeeds::ZERO;
        }
        StepOutput {
            error: e,
            s1: 0.0,
            s2: 0.0,
            gains: Gains::default(),
            beta_hat: b,
            v_m_s: v,
            omega_rad_s: omega,
            wheels,
            guards,
        }
    }
}

/// A tracking law: the measured pose of P, the scenario's reference sample for its
/// time and the time since the previous step in; the wheel speeds, and what it
/// computed on the way, out. It cannot fail (a law guards its own singularities and
/// says so in [`StepOutput::guards`]). The built-in laws implement it; any law runs
/// as a controller node through `rig_node::law::run` on the sans-IO
/// [`crate::law_loop::LawLoop`] (docs/src/controller.md).
///
/// With `[controller.limits]` the loop running the law limits each command it returns
/// ([`crate::limits::Limiter`]) and tells it what was sent through
/// [`ControlLaw::applied`], so a law that learns can learn from the command the
/// wheels got.
pub trait ControlLaw: Send {
    fn step(&mut self, pose: &Pose, r: &RefSample, dt_s: f64) -> StepOutput;

    /// The command of the last [`ControlLaw::step`] as the wheel limits let it through
    /// (called after every step when the limits are on); `adaptation` is the
    /// scenario's choice of what to learn from then. Nothing, by default.
    fn applied(&mut self, limited: &Limited, adaptation: Adaptation) {
        let _ = (limited, adaptation);
    }
}

impl ControlLaw for AdaptiveSmc {
    fn step(&mut self, pose: &Pose, r: &RefSample, dt_s: f64) -> StepOutput {
        AdaptiveSmc::step(self, pose, r, dt_s)
    }

    fn applied(&mut self, limited: &Limited, adaptation: Adaptation) {
        AdaptiveSmc::applied(self, limited, adaptation)
    }
}

impl ControlLaw for Kanayama {
    fn step(&mut self, pose: &Pose, r: &RefSample, _dt_s: f64) -> StepOutput {
        Kanayama::step(self, pose, r)
    }
}

impl ControlLaw for Law {
    fn step(&mut self, pose: &Pose, r: &RefSample, dt_s: f64) -> StepOutput {
        Law::step(self, pose, r, dt_s)
    }

    fn applied(&mut self, limited: &Limited, adaptation: Adaptation) {
        if let Law::Smc { smc, .. } = self {
            smc.applied(limited, adaptation);
        }
    }
}

/// Any of the rig's tracking laws.
#[derive(Debug, Clone)]
pub enum Law {
    Smc { kind: proto::ControllerKind, smc: AdaptiveSmc },
    Kanayama(Kanayama),
}

impl Law {
    pub fn kind(&self) -> proto::ControllerKind {
        match self {
            Law::Smc { kind, .. } => *kind,
            Law::Kanayama(_) => proto::ControllerKind::Kanayama,
        }
    }

    pub fn step(&mut self, pose: &Pose, r: &RefSample, dt_s: f64) -> StepOutput {
        match self {
            Law::Smc { smc, .. } => ControlLaw::step(smc, pose, r, dt_s),
            Law::Kanayama(k) => ControlLaw::step(k, pose, r, dt_s),
        }
    }
}

#[cfg(test)]
mod gain_schedule_tests {
    use super::*;
    use crate::config::fuzzy_from_text;
    use std::path::Path;

    fn table1() -> String {
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/fuzzy/table1.toml")).unwrap()
    }

    /// Table 1's k1 block, repeated as outputs k1..k9 (each the same system).
    fn nine_outputs() -> String {
        let text = table1();
        let start = text.find("[[output]]").unwrap();
        let end = text[start + 1..].find("[[output]]").unwrap() + start + 1;
        let (head, k1, rules) = (&text[..start], &text[start..end], &text[text.find("[[rule]]").unwrap()..]);
        let outputs: String = (1..=9).map(|i| k1.replace("name = \"k1\"", &format!("name = \"k{i}\""))).collect();
        // Each rule concludes k8 and k9 as Table 1 concludes k1 and k2.
        format!("{head}{outputs}{}", rules.replace("\"k1\"", "\"k8\"").replace("\"k2\"", "\"k9\""))
    }

    #[test]
    fn a_fuzzy_system_with_nine_outputs_schedules_the_gains_of_its_named_outputs() {
        let nine = fuzzy_from_text(Path::new("nine.toml"), &nine_outputs()).unwrap();
        assert_eq!(nine.output_names().count(), 9);
        let (a, b) = (nine.output_index("k8").unwrap(), nine.output_index("k9").unwrap());
        let two = fuzzy_from_text(Path::new("table1.toml"), &table1()).unwrap();
        let mut wide = GainSchedule::Fuzzy { s1: Box::new(nine.clone()), s2: Box::new(nine), outputs: [a, b] };
        let mut paper = GainSchedule::Fuzzy { s1: Box::new(two.clone()), s2: Box::new(two), outputs: [0, 1] };
        for (s1, s2) in [(0.0, 0.0), (0.37, -1.2), (-2.5, 3.9), (7.0, 0.1)] {
            let (g, clamped) = wide.gains(s1, s2);
            assert_eq!((g, clamped), paper.gains(s1, s2), "at s = ({s1}, {s2})");
            assert!(g.k11 > 0.0 && g.k22 > 0.0, "{g:?}");
        }
    }
}
