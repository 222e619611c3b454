//! The plant's part of a scenario file: `[timing]` and `[plant]` (the true robot).

use kinematics::{Geometry, Pose};
use params::scenario::{RawPose, RawTiming, Timing};
use params::{load_text, Checker, LoadError, ParamErrors};
use serde::Deserialize;
use std::path::Path;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawNoise {
    pub position_std_m: f64,
    pub heading_std_rad: f64,
    pub wheel_speed_std_rad_s: f64,
    pub seed: u64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPlant {
    pub wheel_radius_m: f64,
    pub half_track_m: f64,
    pub p_offset_m: f64,
    /// `inf` for no limit.
    pub wheel_speed_limit_rad_s: f64,
    /// 0 for no motor lag.
    pub motor_time_constant_s: f64,
    pub start: RawPose,
    pub noise: RawNoise,
}

/// The sections of a scenario file the plant reads. Other sections are ignored.
#[derive(Debug, Clone, Deserialize)]
pub struct RawPlantFile {
    pub timing: RawTiming,
    pub plant: RawPlant,
}

/// Measurement noise, standard deviations of zero-mean Gaussians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseParams {
    pub position_std_m: f64,
    pub heading_std_rad: f64,
    pub wheel_speed_std_rad_s: f64,
    pub seed: u64,
}

impl NoiseParams {
    pub const OFF: Self = Self { position_std_m: 0.0, heading_std_rad: 0.0, wheel_speed_std_rad_s: 0.0, seed: 0 };

    pub fn is_off(&self) -> bool {
        self.position_std_m == 0.0 && self.heading_std_rad == 0.0 && self.wheel_speed_std_rad_s == 0.0
    }
}

/// The true robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantParams {
    pub geometry: Geometry,
    pub start: Pose,
    pub wheel_speed_limit_rad_s: f64,
    pub motor_time_constant_s: f64,
    pub noise: NoiseParams,
}

/// Checked plant configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantConfig {
    pub timing: Timing,
    pub plant: PlantParams,
}

impl PlantConfig {
    /// The checked plant part of the scenario `text`, read from `file` (named in
    /// errors).
    pub fn from_text(file: &Path, text: &str) -> Result<Self, LoadError> {
        load_text(file, text, Self::check)
    }

    pub fn check(raw: &RawPlantFile) -> Result<Self, ParamErrors> {
        let mut c = Checker::new();
        let timing = Timing::check(&raw.timing, &mut c);
        let p = &raw.plant;
        let geometry = Geometry {
            wheel_radius_m: c.range("plant.wheel_radius_m", p.wheel_radius_m, 1e-3, 10.0),
            half_track_m: c.range("plant.half_track_m", p.half_track_m, 1e-3, 10.0),
            p_offset_m: c.range("plant.p_offset_m", p.p_offset_m, 0.0, 10.0),
        };
        let n = &p.noise;
        let plant = PlantParams {
            geometry,
            start: p.start.check(&mut c, "plant.start"),
            wheel_speed_limit_rad_s: c.limit("plant.wheel_speed_limit_rad_s", p.wheel_speed_limit_rad_s),
            motor_time_constant_s: c.range("plant.motor_time_constant_s", p.motor_time_constant_s, 0.0, 10.0),
            noise: NoiseParams {
                position_std_m: c.range("plant.noise.position_std_m", n.position_std_m, 0.0, 10.0),
                heading_std_rad: c.range("plant.noise.heading_std_rad", n.heading_std_rad, 0.0, 10.0),
                wheel_speed_std_rad_s: c.range("plant.noise.wheel_speed_std_rad_s", n.wheel_speed_std_rad_s, 0.0, 1e3),
                seed: n.seed,
            },
        };
        c.finish(PlantConfig { timing, plant })
    }
}
