//! The controller's part of a scenario file, in two stages: [`RawControllerFile`]
//! (serde, from TOML) and the checked [`ControllerConfig`].
//!
//! The controller reads the `[timing]`, `[reference]` and `[controller]` sections
//! only; the plant's true geometry (`[plant]`) is never read here.

use crate::fuzzy::{Centroid, FuzzyConfig, Mamdani};
use crate::law::{AdaptiveSmc, GainSchedule, Gains, Kanayama, KanayamaParams, Law, SmcParams};
use crate::limits::{Adaptation, Saturation, WheelLimits};
use crate::reference::{Profile, ReferenceGenerator};
use kinematics::Pose;
use params::scenario::{RawPose, RawTiming, Timing};
use params::{load_text, parse_toml, Checker, LoadError, ParamErrors};
use proto::ControllerKind;
use serde::Deserialize;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "profile", rename_all = "snake_case", deny_unknown_fields)]
pub enum RawProfile {
    Circle { v_m_s: f64, omega_rad_s: f64, start: RawPose },
    Line { v_m_s: f64, start: RawPose },
    FigureEight { size_m: f64, period_s: f64, start: RawPose },
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawConventional {
    pub k11: f64,
    pub k12: f64,
    pub k21: f64,
    pub k22: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFuzzy {
    /// Fuzzy system for |s1| → (k11, k12); path relative to the scenario file.
    pub s1: PathBuf,
    /// Fuzzy system for |s2| → (k21, k22).
    pub s2: PathBuf,
    /// Names of the two outputs that are k_i1 and k_i2.
    pub gain_outputs: [String; 2],
    /// Optional: the centroid engine, `exact` (the default) or scikit-fuzzy's
    /// `sampled` one.
    #[serde(default)]
    pub centroid: Centroid,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawKanayama {
    pub k_x_per_s: f64,
    pub k_y_per_m2: f64,
    pub k_theta_per_m: f64,
    pub nominal_wheel_radius_m: f64,
    pub nominal_half_track_m: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawController {
    pub p_offset_m: f64,
    pub delta: [f64; 2],
    pub alpha: [f64; 2],
    pub gamma: [f64; 2],
    pub lambda: f64,
    pub g_min: f64,
    pub beta_hat_init: [f64; 2],
    /// Longest gap between two states that the adaptive law integrates over.
    pub max_step_s: f64,
    pub conventional: RawConventional,
    pub fuzzy: RawFuzzy,
    pub kanayama: RawKanayama,
    /// Delay compensation; absent = off.
    #[serde(default)]
    pub latency: Option<RawCompensation>,
    /// Wheel limits; absent = none (the paper's law as printed).
    #[serde(default)]
    pub limits: Option<RawLimits>,
    /// What a real-time plant that restarted mid-run (a new sender of states) gets:
    /// `"continue"` (the default) or `"restart"`; see [`PlantRestart`].
    #[serde(default)]
    pub on_plant_restart: Option<String>,
}

/// `[controller.limits]` (docs/src/model.md, "Wheel limits").
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawLimits {
    /// Largest |wheel speed| commanded, > 0 rad/s.
    pub wheel_speed_limit_rad_s: f64,
    /// Largest change of a wheel's command per second; absent or `inf` for none.
    #[serde(default = "infinity")]
    pub wheel_accel_limit_rad_s2: f64,
    /// `"clip"` (each wheel on its own) or `"scale"` (both by one factor).
    pub saturation: String,
    /// `"applied"` (the default: adapt from the limited command) or `"conditional"`
    /// (no update while limited).
    #[serde(default)]
    pub adaptation: Option<String>,
}

fn infinity() -> f64 {
    f64::INFINITY
}

/// The controller's policy when a real-time plant restarts mid-run (its states come
/// from a new sender, stamped on the monotonic clock). A lockstep plant's time is its
/// own step count, so its restart always starts the controller afresh at t = 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlantRestart {
    /// The reference goes on in time (the gap measured on the controller's clock) and
    /// the law keeps its adaptive estimates: the robot is where it is, the plan is
    /// where it would be by now.
    #[default]
    Continue,
    /// Back to t = 0 and the initial estimates, as at start-up.
    Restart,
}

/// `[controller.latency]`: predict the state over the delay to the wheels.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case", deny_unknown_fields)]
pub enum RawCompensation {
    Off,
    /// Predict over a fixed horizon.
    Fixed {
        horizon_s: f64,
    },
    /// Predict over the loop delay the plant side measures: a percentile (50, 90 or
    /// 99) of its latest window; `horizon_s` until the first measurement.
    Measured {
        percentile: f64,
        #[serde(default)]
        horizon_s: f64,
    },
}

/// Which percentile of the plant side's loop delay window a measured horizon follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DelayPercentile {
    P50,
    P90,
    P99,
}

/// The sections of a scenario file the controller reads (the others are checked to
/// be scenario sections, [`params::scenario::SECTIONS`]).
#[derive(Debug, Clone, Deserialize)]
pub struct RawControllerFile {
    pub timing: RawTiming,
    pub reference: RawProfile,
    pub controller: RawController,
}

/// Checked controller configuration for one kind of law.
#[derive(Debug, Clone)]
pub struct ControllerConfig {
    pub timing: Timing,
    pub profile: Profile,
    pub reference_start: Pose,
    pub p_offset_m: f64,
    pub max_step_ns: u64,
    pub law: Law,
    /// Prediction horizon of the delay compensation (the initial one when measured);
    /// `None` when off.
    pub prediction_horizon_ns: Option<u64>,
    /// With `mode = "measured"`: the percentile of the measured loop delay the horizon
    /// follows.
    pub measured_percentile: Option<DelayPercentile>,
    /// `controller.on_plant_restart`.
    pub on_plant_restart: PlantRestart,
    /// `[controller.limits]`; `None` without the section.
    pub limits: Option<WheelLimits>,
}

fn pair(c: &mut Checker, key: &str, v: [f64; 2], check: impl Fn(&mut Checker, &str, f64) -> f64) -> [f64; 2] {
    [check(c, &format!("{key}[0]"), v[0]), check(c, &format!("{key}[1]"), v[1])]
}

/// Checks the fuzzy system `text`, read from `file` (named in errors).
pub fn fuzzy_from_text(file: &Path, text: &str) -> Result<Mamdani, LoadError> {
    load_text(file, text, |raw: &FuzzyConfig| Mamdani::try_from(raw))
}

/// Where the texts of a scenario's fuzzy systems come from: given the path the
/// scenario names a system by, its text and the file to name in errors (the files
/// next to the scenario, or a recording's copies).
pub type FuzzySource<'a> = dyn Fn(&Path) -> Result<(PathBuf, String), LoadError> + 'a;

impl ControllerConfig {
    /// The controller of `kind` from the scenario `text` of `file` (named in errors);
    /// for the fuzzy controller, its two systems' texts come from `fuzzy`.
    pub fn from_texts(
        file: &Path,
        text: &str,
        kind: ControllerKind,
        fuzzy: &FuzzySource<'_>,
    ) -> Result<Self, LoadError> {
        params::scenario::check_sections(file, text)?;
        let raw: RawControllerFile = parse_toml(file, text)?;
        let schedule = match kind {
            ControllerKind::Fuzzy => {
                let load = |rel: &Path| -> Result<Mamdani, LoadError> {
                    let (name, text) = fuzzy(rel)?;
                    Ok(fuzzy_from_text(&name, &text)?.with_centroid(raw.controller.fuzzy.centroid))
                };
                Some((load(&raw.controller.fuzzy.s1)?, load(&raw.controller.fuzzy.s2)?))
            }
            _ => None,
        };
        Self::check(&raw, kind, schedule).map_err(|e| LoadError::Invalid(e.in_file(file)))
    }

    /// Stage two. `fuzzy` holds the two loaded systems when `kind` is fuzzy.
    pub fn check(
        raw: &RawControllerFile,
        kind: ControllerKind,
        fuzzy: Option<(Mamdani, Mamdani)>,
    ) -> Result<Self, ParamErrors> {
        let mut c = Checker::new();
        let timing = Timing::check(&raw.timing, &mut c);
        let (profile, start) = check_profile(&mut c, &raw.reference);
        let r = &raw.controller;
        let params = check_smc(&mut c, r);
        let max_step_s = c.range("controller.max_step_s", r.max_step_s, timing.control_period_s().min(1.0), 10.0);
        let law = match kind {
            ControllerKind::Conventional => Some(conventional_law(&mut c, &r.conventional, params)),
            ControllerKind::Fuzzy => {
                let (s1, s2) = fuzzy.expect("fuzzy systems are loaded for the fuzzy kind");
                fuzzy_law(&mut c, &r.fuzzy, params, s1, s2)
            }
            ControllerKind::Kanayama => Some(kanayama_law(&mut c, &r.kanayama)),
        };
        let max_step_ns = (max_step_s * 1e9) as u64;
        let mut horizon = |h: f64| Some((c.range("controller.latency.horizon_s", h, 0.0, 10.0) * 1e9).round() as u64);
        let (prediction_horizon_ns, measured_percentile) = match &r.latency {
            None | Some(RawCompensation::Off) => (None, None),
            Some(RawCompensation::Fixed { horizon_s }) => (horizon(*horizon_s), None),
            Some(RawCompensation::Measured { percentile, horizon_s }) => {
                let h = horizon(*horizon_s);
                let p = match *percentile {
                    50.0 => Some(DelayPercentile::P50),
                    90.0 => Some(DelayPercentile::P90),
                    99.0 => Some(DelayPercentile::P99),
                    _ => None,
                };
                c.require(p.is_some(), "controller.latency.percentile", percentile, "50, 90 or 99");
                (h, p)
            }
        };
        let on_plant_restart = match r.on_plant_restart.as_deref() {
            None | Some("continue") => PlantRestart::Continue,
            Some("restart") => PlantRestart::Restart,
            Some(other) => {
                c.require(false, "controller.on_plant_restart", other, "\"continue\" or \"restart\"");
                PlantRestart::Continue
            }
        };
        let limits = r.limits.as_ref().map(|l| check_limits(&mut c, l));
        c.finish(())?;
        Ok(ControllerConfig {
            timing,
            profile,
            reference_start: start,
            p_offset_m: params.p_offset_m,
            max_step_ns,
            law: law.expect("a law exists when no check failed"),
            prediction_horizon_ns,
            measured_percentile,
            on_plant_restart,
            limits,
        })
    }

    /// The reference generator of this configuration.
    pub fn reference(&self) -> ReferenceGenerator {
        ReferenceGenerator::new(self.profile, self.reference_start, self.p_offset_m, self.timing.control_period_ns)
    }
}

fn check_limits(c: &mut Checker, l: &RawLimits) -> WheelLimits {
    let key = |n: &str| format!("controller.limits.{n}");
    let speed = c.range(&key("wheel_speed_limit_rad_s"), l.wheel_speed_limit_rad_s, 1e-3, 1e5);
    let accel = c.limit(&key("wheel_accel_limit_rad_s2"), l.wheel_accel_limit_rad_s2);
    let saturation = match l.saturation.as_str() {
        "clip" => Saturation::Clip,
        "scale" => Saturation::Scale,
        other => {
            c.require(false, &key("saturation"), format!("{other:?}"), "\"clip\" or \"scale\"");
            Saturation::Clip
        }
    };
    let adaptation = match l.adaptation.as_deref() {
        None | Some("applied") => Adaptation::Applied,
        Some("conditional") => Adaptation::Conditional,
        Some(other) => {
            c.require(false, &key("adaptation"), format!("{other:?}"), "\"applied\" or \"conditional\"");
            Adaptation::Applied
        }
    };
    WheelLimits { wheel_speed_limit_rad_s: speed, wheel_accel_limit_rad_s2: accel, saturation, adaptation }
}

fn check_profile(c: &mut Checker, raw: &RawProfile) -> (Profile, Pose) {
    match raw {
        RawProfile::Circle { v_m_s, omega_rad_s, start } => (
            Profile::Circle {
                v_m_s: c.range("reference.v_m_s", *v_m_s, -100.0, 100.0),
                omega_rad_s: c.range("reference.omega_rad_s", *omega_rad_s, -100.0, 100.0),
            },
            start.check(c, "reference.start"),
        ),
        RawProfile::Line { v_m_s, start } => (
            Profile::Line { v_m_s: c.range("reference.v_m_s", *v_m_s, -100.0, 100.0) },
            start.check(c, "reference.start"),
        ),
        RawProfile::FigureEight { size_m, period_s, start } => (
            Profile::FigureEight {
                size_m: c.range("reference.size_m", *size_m, 0.01, 1000.0),
                period_s: c.range("reference.period_s", *period_s, 0.1, 1e5),
            },
            start.check(c, "reference.start"),
        ),
    }
}

fn check_smc(c: &mut Checker, r: &RawController) -> SmcParams {
    SmcParams {
        p_offset_m: c.range("controller.p_offset_m", r.p_offset_m, 0.0, 10.0),
        delta: pair(c, "controller.delta", r.delta, |c, k, v| c.range(k, v, 1e-6, 10.0)),
        // Eq. (10) requires 0 < α < 1.
        alpha: pair(c, "controller.alpha", r.alpha, |c, k, v| c.open_range(k, v, 0.0, 1.0)),
        gamma: pair(c, "controller.gamma", r.gamma, |c, k, v| c.range(k, v, 1e-6, 1e4)),
        // 0 < λ ≤ β2 (eq. 18); β2 is unknown, so only the sign and a sane bound.
        lambda: c.range("controller.lambda", r.lambda, 1e-6, 1e3),
        g_min: c.range("controller.g_min", r.g_min, 1e-6, 1.0),
        beta_hat_init: pair(c, "controller.beta_hat_init", r.beta_hat_init, |c, k, v| c.range(k, v, 0.0, 1e4)),
    }
}

fn conventional_law(c: &mut Checker, g: &RawConventional, params: SmcParams) -> Law {
    let mut gain = |k: &str, v: f64| c.range(&format!("controller.conventional.{k}"), v, 0.0, 1e4);
    let gains =
        Gains { k11: gain("k11", g.k11), k12: gain("k12", g.k12), k21: gain("k21", g.k21), k22: gain("k22", g.k22) };
    Law::Smc { kind: ControllerKind::Conventional, smc: AdaptiveSmc::new(params, GainSchedule::Fixed(gains)) }
}

/// The positions of the two gain outputs in `sys` (the `which` system), if it has
/// them and exactly one input.
fn gain_output_indices(c: &mut Checker, f: &RawFuzzy, sys: &Mamdani, which: &str) -> Option<[usize; 2]> {
    let names = &f.gain_outputs;
    let found = [sys.output_index(&names[0]), sys.output_index(&names[1])];
    let one_input = sys.input_names().count() == 1;
    c.require(one_input, &format!("controller.fuzzy.{which}"), "its inputs", "a system with exactly one input, |s|");
    match found {
        [Some(a), Some(b)] if one_input => Some([a, b]),
        _ => {
            let avail: Vec<&str> = sys.output_names().collect();
            c.require(
                false,
                "controller.fuzzy.gain_outputs",
                format!("{names:?}"),
                &format!("two outputs of the {which} system ({})", avail.join(", ")),
            );
            None
        }
    }
}

fn fuzzy_law(c: &mut Checker, f: &RawFuzzy, params: SmcParams, s1: Mamdani, s2: Mamdani) -> Option<Law> {
    let i1 = gain_output_indices(c, f, &s1, "s1");
    let i2 = gain_output_indices(c, f, &s2, "s2");
    match (i1, i2) {
        (Some(a), Some(b)) if a == b => {
            let schedule = GainSchedule::Fuzzy { s1: Box::new(s1), s2: Box::new(s2), outputs: a };
            Some(Law::Smc { kind: ControllerKind::Fuzzy, smc: AdaptiveSmc::new(params, schedule) })
        }
        (Some(_), Some(_)) => {
            let why = "two systems with the gain outputs at the same positions";
            c.require(false, "controller.fuzzy", "s1, s2", why);
            None
        }
        _ => None,
    }
}

fn kanayama_law(c: &mut Checker, k: &RawKanayama) -> Law {
    let key = |n: &str| format!("controller.kanayama.{n}");
    Law::Kanayama(Kanayama::new(KanayamaParams {
        k_x_per_s: c.range(&key("k_x_per_s"), k.k_x_per_s, 0.0, 1e4),
        k_y_per_m2: c.range(&key("k_y_per_m2"), k.k_y_per_m2, 0.0, 1e4),
        k_theta_per_m: c.range(&key("k_theta_per_m"), k.k_theta_per_m, 0.0, 1e4),
        nominal_wheel_radius_m: c.range(&key("nominal_wheel_radius_m"), k.nominal_wheel_radius_m, 1e-3, 10.0),
        nominal_half_track_m: c.range(&key("nominal_half_track_m"), k.nominal_half_track_m, 1e-3, 10.0),
    }))
}
