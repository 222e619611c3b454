//! Sections shared by every process that reads a scenario file.

use crate::Checker;
use kinematics::Pose;
use serde::Deserialize;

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

impl Timing {
    pub fn check(raw: &RawTiming, c: &mut Checker) -> Self {
        let period = c.range("timing.control_period_s", raw.control_period_s, 1e-5, 1.0);
        let duration = c.range("timing.duration_s", raw.duration_s, 1e-3, 86_400.0);
        let control_period_ns = (period * 1e9).round().max(1.0) as u64;
        Timing { control_period_ns, steps: (duration * 1e9 / control_period_ns as f64).round() as u64 }
    }

    pub fn control_period_s(&self) -> f64 {
        self.control_period_ns as f64 / 1e9
    }
}
