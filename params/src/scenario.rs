//! Sections shared by every process that reads a scenario file.

use crate::shortest;
use crate::{Checker, LoadError};
use kinematics::Pose;
use serde::Deserialize;
use std::path::Path;

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPose {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_rad: f64,
}

impl RawPose {
    pub fn check(&self, c: &mut Checker, key: &str) -> Pose {
        Pose::new(
            c.finite(&format!("{key}.x_m"), self.x_m),
            c.finite(&format!("{key}.y_m"), self.y_m),
            c.finite(&format!("{key}.theta_rad"), self.theta_rad),
        )
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTiming {
    pub control_period_s: f64,
    pub duration_s: f64,
}

/// Checked `[timing]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    pub control_period_ns: u64,
    pub steps: u64,
}

/// The most steps a run may have (duration / period): every per-step buffer of the
/// processes (trace rows, a lockstep record) stays below a few GiB.
pub const MAX_STEPS: u64 = 10_000_000;

impl Timing {
    pub fn check(raw: &RawTiming, c: &mut Checker) -> Self {
        let period = c.range("timing.control_period_s", raw.control_period_s, 1e-5, 1.0);
        let duration = c.range("timing.duration_s", raw.duration_s, 1e-3, 86_400.0);
        let control_period_ns = (period * 1e9).round().max(1.0) as u64;
        let steps = (duration * 1e9 / control_period_ns as f64).round() as u64;
        // Counted from the values as written (a period the range check rejected, a
        // zero one among them, is reported there, not here).
        let period_ok = period.is_finite() && (1e-5..=1.0).contains(&period);
        let written = duration / period;
        c.require(
            !period_ok || steps <= MAX_STEPS,
            "timing.duration_s",
            format!("{} ({} steps of {} s)", shortest(duration), shortest(written.round()), shortest(period)),
            &format!("at most {MAX_STEPS} steps (duration_s / control_period_s)"),
        );
        Timing { control_period_ns, steps: steps.min(MAX_STEPS) }
    }

    pub fn control_period_s(&self) -> f64 {
        self.control_period_ns as f64 / 1e9
    }
}

/// `[safety]` of a scenario (optional; absent = [`Safety::DEFAULT`]): the bounds past
/// which a run is `diverged` (docs/src/model.md, "Verdict").
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSafety {
    pub max_position_error_m: f64,
    pub max_wheel_speed_rad_s: f64,
}

/// `[verdict]` of a scenario (optional; absent = judged by `[safety]` alone): what
/// "tracked" means. From `settle_time_s` on, every state's position error must be
/// within `position_tolerance_m` and its heading error within
/// `heading_tolerance_rad`; a run that stays within `[safety]` but misses them is
/// `off_track` (docs/src/model.md, "Verdict").
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTracking {
    pub settle_time_s: f64,
    pub position_tolerance_m: f64,
    pub heading_tolerance_rad: f64,
}

/// The sections of a scenario file the verdict reads. Other sections are ignored.
#[derive(Debug, Clone, Deserialize)]
pub struct RawSafetyFile {
    pub safety: Option<RawSafety>,
    pub verdict: Option<RawTracking>,
}

/// Checked `[verdict]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracking {
    pub settle_time_s: f64,
    pub position_tolerance_m: f64,
    pub heading_tolerance_rad: f64,
}

/// Checked `[safety]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Safety {
    /// Largest |(x_e, y_e)| of a run that tracked.
    pub max_position_error_m: f64,
    /// Largest |ω1|, |ω2| commanded in a run that tracked.
    pub max_wheel_speed_rad_s: f64,
    /// `[verdict]`: the tracking a run must achieve to be `tracked` (none: bounded is
    /// enough).
    pub tracking: Option<Tracking>,
}

impl Safety {
    /// Without a `[safety]` section: five times the paper's initial error, and three
    /// times the largest wheel command of the paper's fuzzy transient at 50 Hz
    /// (337 rad/s).
    pub const DEFAULT: Safety = Safety { max_position_error_m: 5.0, max_wheel_speed_rad_s: 1000.0, tracking: None };

    /// The checked `[safety]` of the scenario `text`, read from `file` (named in errors).
    pub fn from_text(file: &std::path::Path, text: &str) -> Result<Self, crate::LoadError> {
        crate::load_text(file, text, |raw: &RawSafetyFile| {
            let mut c = Checker::new();
            let mut s = match &raw.safety {
                None => Self::DEFAULT,
                Some(s) => Safety {
                    max_position_error_m: c.range("safety.max_position_error_m", s.max_position_error_m, 1e-3, 1e3),
                    max_wheel_speed_rad_s: c.range("safety.max_wheel_speed_rad_s", s.max_wheel_speed_rad_s, 1e-3, 1e5),
                    tracking: None,
                },
            };
            s.tracking = raw.verdict.map(|v| Tracking {
                settle_time_s: c.range("verdict.settle_time_s", v.settle_time_s, 0.0, 1e6),
                position_tolerance_m: c.range("verdict.position_tolerance_m", v.position_tolerance_m, 1e-6, 1e3),
                heading_tolerance_rad: c.range(
                    "verdict.heading_tolerance_rad",
                    v.heading_tolerance_rad,
                    1e-6,
                    std::f64::consts::PI,
                ),
            });
            c.finish(s)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn safety_is_optional_and_checked() {
        let file = Path::new("s.toml");
        assert_eq!(Safety::from_text(file, "[timing]\nx = 1\n").unwrap(), Safety::DEFAULT);
        let s = Safety::from_text(file, "[safety]\nmax_position_error_m = 0.5\nmax_wheel_speed_rad_s = 60\n").unwrap();
        assert_eq!(s, Safety { max_position_error_m: 0.5, max_wheel_speed_rad_s: 60.0, tracking: None });
        let v = "[verdict]\nsettle_time_s = 1\nposition_tolerance_m = 0.06\nheading_tolerance_rad = 0.025\n";
        let t = Safety::from_text(file, v).unwrap().tracking.unwrap();
        assert_eq!((t.settle_time_s, t.position_tolerance_m, t.heading_tolerance_rad), (1.0, 0.06, 0.025));
        let bad = Safety::from_text(file, &v.replace("0.025", "4")).unwrap_err().to_string();
        assert!(bad.contains("`verdict.heading_tolerance_rad` = 4: must be in"), "{bad}");
        let err = Safety::from_text(file, "[safety]\nmax_position_error_m = -1\nmax_wheel_speed_rad_s = inf\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("s.toml"), "{err}");
        assert!(err.contains("`safety.max_position_error_m` = -1: must be in [0.001, 1000]"), "{err}");
        assert!(err.contains("`safety.max_wheel_speed_rad_s` = inf: must be in [0.001, 100000]"), "{err}");
        let typo = Safety::from_text(file, "[safety]\nmax_position_error = 1\nmax_wheel_speed_rad_s = 1\n");
        assert!(typo.unwrap_err().to_string().contains("max_position_error"));
    }
}

/// The sections a scenario file may have; each process reads some of them.
pub const SECTIONS: [&str; 6] = ["timing", "reference", "plant", "controller", "safety", "verdict"];

/// Refuses a scenario text with a top-level key that is none of [`SECTIONS`] (a
/// misspelt optional section would otherwise be ignored).
pub fn check_sections(file: &Path, text: &str) -> Result<(), LoadError> {
    let table: toml::Table = crate::parse_toml(file, text)?;
    match table.keys().find(|k| !SECTIONS.contains(&k.as_str())) {
        Some(key) => {
            Err(LoadError::UnknownKey { file: file.to_owned(), key: key.clone(), allowed: SECTIONS.join(", ") })
        }
        None => Ok(()),
    }
}

#[cfg(test)]
mod section_tests {
    use super::*;

    #[test]
    fn an_unknown_section_is_named_with_the_file_and_the_allowed_ones() {
        let file = Path::new("s.toml");
        assert!(check_sections(file, "[timing]\nx = 1\n[safety]\n").is_ok());
        let err = check_sections(file, "[timing]\n[saftey]\nmax_position_error_m = 1.0\n").unwrap_err().to_string();
        assert!(err.contains("s.toml") && err.contains("saftey") && err.contains("timing, reference"), "{err}");
    }

    #[test]
    fn a_run_of_more_than_ten_million_steps_is_refused() {
        let mut c = Checker::new();
        Timing::check(&RawTiming { control_period_s: 1e-5, duration_s: 86_400.0 }, &mut c);
        let err = c.finish(()).unwrap_err().to_string();
        assert!(err.contains("timing.duration_s") && err.contains("at most 10000000 steps"), "{err}");
        let mut ok = Checker::new();
        let t = Timing::check(&RawTiming { control_period_s: 1e-3, duration_s: 5.0 }, &mut ok);
        assert!(ok.finish(()).is_ok());
        assert_eq!(t.steps, 5000);
    }
}
