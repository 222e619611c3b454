//! The plant's part of a scenario file: `[timing]` and `[plant]` (the true robot).

use crate::latency::LatencyParams;
use kinematics::delay::DelayBin;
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
    /// Absent: commands act at once (no delay).
    #[serde(default)]
    pub latency: Option<RawLatency>,
    /// The physics of a MuJoCo plant (python/examples/mujoco_plant.py); plant-sim,
    /// kinematic, checks it and does not use it.
    #[serde(default)]
    pub mujoco: Option<RawMujoco>,
}

/// `[plant.mujoco]`: what a physics engine needs beyond the geometry above
/// (docs/src/plant.md, "MuJoCo as the plant").
/// A key left out takes its default: a robot of the paper's size (40 kg, 2 kg wheels,
/// 20 N·m motors, friction 0.8), the defaults python/examples/mujoco_plant.py also uses.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawMujoco {
    pub chassis_mass_kg: f64,
    pub wheel_mass_kg: f64,
    /// Each wheel motor's largest torque (its actuator's force range).
    pub torque_limit_n_m: f64,
    /// The wheel's velocity servo: torque per rad/s of speed error.
    pub velocity_gain_n_m_s: f64,
    /// Sliding friction of the tyres on the floor (Coulomb coefficient).
    pub friction: f64,
    /// MuJoCo's integration step: a whole fraction of the control period.
    pub timestep_s: f64,
}

impl Default for RawMujoco {
    fn default() -> Self {
        Self {
            chassis_mass_kg: 40.0,
            wheel_mass_kg: 2.0,
            torque_limit_n_m: 20.0,
            velocity_gain_n_m_s: 50.0,
            friction: 0.8,
            timestep_s: 0.00025,
        }
    }
}

/// Checked `[plant.mujoco]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MujocoParams {
    pub chassis_mass_kg: f64,
    pub wheel_mass_kg: f64,
    pub torque_limit_n_m: f64,
    pub velocity_gain_n_m_s: f64,
    pub friction: f64,
    pub timestep_s: f64,
    /// MuJoCo steps per control period (control period / timestep).
    pub substeps: u64,
}

/// `[plant.latency]`: the delay from the sample instant of a state to the instant the
/// command answering it takes effect.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawLatency {
    pub actuation_delay_s: f64,
    /// Upper end of a seeded uniform random part added to the delay.
    #[serde(default)]
    pub actuation_jitter_s: f64,
    #[serde(default)]
    pub seed: u64,
    /// Instead of the uniform part: a CSV file of delay bins (`lo_s,hi_s,count`, as a
    /// run's DIR/loop_delay.csv), relative to the scenario file.
    #[serde(default)]
    pub histogram: Option<std::path::PathBuf>,
}

/// The sections of a scenario file the plant reads (the others are checked to be
/// scenario sections, [`params::scenario::SECTIONS`]).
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
#[derive(Debug, Clone, PartialEq)]
pub struct PlantParams {
    pub geometry: Geometry,
    pub start: Pose,
    pub wheel_speed_limit_rad_s: f64,
    pub motor_time_constant_s: f64,
    pub noise: NoiseParams,
    /// Actuation delay; `None` for none.
    pub latency: Option<LatencyParams>,
}

/// Checked plant configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantConfig {
    pub timing: Timing,
    pub plant: PlantParams,
    /// `[plant.mujoco]`, if the scenario has one.
    pub mujoco: Option<MujocoParams>,
}

impl PlantConfig {
    /// The checked plant part of the scenario `text`, read from `file` (named in
    /// errors). A `[plant.latency] histogram` needs [`PlantConfig::from_texts`].
    pub fn from_text(file: &Path, text: &str) -> Result<Self, LoadError> {
        load_text(file, text, |raw| Self::check(raw, None))
    }

    /// As [`PlantConfig::from_text`], with `source` giving the text of a histogram
    /// file the scenario names (and the file to name in errors).
    pub fn from_texts(file: &Path, text: &str, source: &TextSource<'_>) -> Result<Self, LoadError> {
        params::scenario::check_sections(file, text)?;
        let raw: RawPlantFile = params::parse_toml(file, text)?;
        let bins = match raw.plant.latency.as_ref().and_then(|l| l.histogram.as_deref()) {
            None => None,
            Some(rel) => {
                let (path, text) = source(rel)?;
                Some(parse_histogram(&text).map_err(|e| LoadError::Invalid(e.in_file(&path)))?)
            }
        };
        Self::check(&raw, bins).map_err(|e| LoadError::Invalid(e.in_file(file)))
    }

    pub fn check(raw: &RawPlantFile, histogram: Option<Vec<DelayBin>>) -> Result<Self, ParamErrors> {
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
            latency: p.latency.as_ref().map(|l| {
                let jitter = c.range("plant.latency.actuation_jitter_s", l.actuation_jitter_s, 0.0, 10.0);
                let both = l.histogram.is_some() && jitter > 0.0;
                c.require(
                    !both,
                    "plant.latency.histogram",
                    "set",
                    "absent when actuation_jitter_s > 0 (one or the other)",
                );
                c.require(
                    l.histogram.is_none() || histogram.is_some(),
                    "plant.latency.histogram",
                    "named",
                    "read with the scenario's files (PlantConfig::from_texts)",
                );
                LatencyParams {
                    actuation_delay_ns: ns(c.range("plant.latency.actuation_delay_s", l.actuation_delay_s, 0.0, 10.0)),
                    actuation_jitter_ns: ns(jitter),
                    seed: l.seed,
                    histogram: histogram.map(Into::into),
                }
            }),
        };
        let mujoco = p.mujoco.as_ref().map(|m| check_mujoco(m, &timing, &mut c));
        c.finish(PlantConfig { timing, plant, mujoco })
    }
}

fn check_mujoco(m: &RawMujoco, timing: &Timing, c: &mut Checker) -> MujocoParams {
    let timestep_s = c.range("plant.mujoco.timestep_s", m.timestep_s, 1e-5, 0.01);
    let per_period = timing.control_period_ns as f64 / (timestep_s * 1e9);
    let substeps = per_period.round().max(1.0) as u64;
    c.require(
        // (A timestep out of its range is reported by the range check alone.)
        !(1e-5..=0.01).contains(&timestep_s) || (per_period - per_period.round()).abs() < 1e-6 && substeps <= 10_000,
        "plant.mujoco.timestep_s",
        timestep_s,
        "a whole fraction of timing.control_period_s, at most 10000 steps per period",
    );
    MujocoParams {
        chassis_mass_kg: c.range("plant.mujoco.chassis_mass_kg", m.chassis_mass_kg, 0.1, 1e4),
        wheel_mass_kg: c.range("plant.mujoco.wheel_mass_kg", m.wheel_mass_kg, 0.001, 1e3),
        torque_limit_n_m: c.range("plant.mujoco.torque_limit_n_m", m.torque_limit_n_m, 1e-3, 1e5),
        velocity_gain_n_m_s: c.range("plant.mujoco.velocity_gain_n_m_s", m.velocity_gain_n_m_s, 1e-3, 1e6),
        friction: c.range("plant.mujoco.friction", m.friction, 1e-3, 1000.0),
        timestep_s,
        substeps,
    }
}

fn ns(s: f64) -> u64 {
    (s * 1e9).round() as u64
}

/// Where the text of a file a scenario names comes from: given the path as written,
/// the text and the file to name in errors.
pub type TextSource<'a> = dyn Fn(&Path) -> Result<(std::path::PathBuf, String), LoadError> + 'a;

/// A delay histogram file: a header `lo_s,hi_s,count`, then one bin per line
/// (0 ≤ lo < hi ≤ 10 s, a whole count); at least one count above zero.
pub fn parse_histogram(text: &str) -> Result<Vec<DelayBin>, ParamErrors> {
    let mut c = Checker::new();
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header = lines.next().unwrap_or("").trim();
    c.require(header == "lo_s,hi_s,count", "header", header, "`lo_s,hi_s,count`");
    let mut bins = Vec::new();
    for (i, line) in lines.enumerate() {
        let key = format!("line {}", i + 2);
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let num = |s: Option<&&str>| s.and_then(|s| s.parse::<f64>().ok());
        match (num(f.first()), num(f.get(1)), f.get(2).and_then(|s| s.parse::<u64>().ok()), f.len()) {
            (Some(lo), Some(hi), Some(count), 3) if (0.0..hi).contains(&lo) && hi <= 10.0 => {
                bins.push(DelayBin { lo_ns: ns(lo), hi_ns: ns(hi), weight: count })
            }
            _ => c.require(false, &key, line, "`lo_s,hi_s,count` with 0 <= lo_s < hi_s <= 10 and a whole count"),
        }
    }
    let total: u64 = bins.iter().map(|b| b.weight).sum();
    c.require(total > 0, "count", total, "above zero in some bin");
    c.finish(bins)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> String {
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/scenarios/paper.toml")).unwrap()
    }

    #[test]
    fn a_latency_section_is_optional_and_checked() {
        let file = Path::new("s.toml");
        assert_eq!(PlantConfig::from_text(file, &paper()).unwrap().plant.latency, None);
        let text = paper() + "\n[plant.latency]\nactuation_delay_s = 0.02\n";
        let l = PlantConfig::from_text(file, &text).unwrap().plant.latency;
        assert_eq!(l, Some(LatencyParams::uniform(20_000_000, 0, 0)));
        let bad = paper() + "\n[plant.latency]\nactuation_delay_s = -1\nactuation_jitter_s = 11\n";
        let err = PlantConfig::from_text(file, &bad).unwrap_err().to_string();
        assert!(err.contains("`plant.latency.actuation_delay_s` = -1: must be in [0, 10]"), "{err}");
        assert!(err.contains("`plant.latency.actuation_jitter_s` = 11: must be in [0, 10]"), "{err}");
        let typo = paper() + "\n[plant.latency]\nactuation_delay = 0.02\n";
        assert!(PlantConfig::from_text(file, &typo).is_err(), "an unknown key is refused");
    }

    #[test]
    fn a_mujoco_section_is_optional_and_checked_with_its_substeps() {
        let file = Path::new("s.toml");
        assert_eq!(PlantConfig::from_text(file, &paper()).unwrap().mujoco, None);
        let section = |timestep: &str, mass: &str| {
            format!(
                "\n[plant.mujoco]\nchassis_mass_kg = {mass}\nwheel_mass_kg = 2.0\ntorque_limit_n_m = 20.0\n\
                 velocity_gain_n_m_s = 50.0\nfriction = 0.8\ntimestep_s = {timestep}\n"
            )
        };
        let m = PlantConfig::from_text(file, &(paper() + &section("0.00025", "40.0"))).unwrap().mujoco.unwrap();
        // The paper's 1 ms period in four steps of 0.25 ms.
        assert_eq!((m.substeps, m.chassis_mass_kg, m.friction), (4, 40.0, 0.8));
        let err = PlantConfig::from_text(file, &(paper() + &section("0.0003", "-1"))).unwrap_err().to_string();
        assert!(err.contains("s.toml"), "{err}");
        assert!(err.contains("`plant.mujoco.chassis_mass_kg` = -1: must be in [0.1, 10000]"), "{err}");
        assert!(err.contains("`plant.mujoco.timestep_s` = 0.0003: must be a whole fraction"), "{err}");
        let err = PlantConfig::from_text(file, &(paper() + &section("1", "40"))).unwrap_err().to_string();
        assert!(err.contains("`plant.mujoco.timestep_s` = 1: must be in [0.00001, 0.01]"), "{err}");
        assert!(!err.contains("whole fraction"), "one error for one bad value: {err}");
        let typo = paper() + &section("0.00025", "40").replace("friction", "fricton");
        assert!(PlantConfig::from_text(file, &typo).is_err(), "an unknown key is refused");
    }

    #[test]
    fn a_key_left_out_of_plant_mujoco_takes_the_mujoco_plants_own_default() {
        let file = Path::new("s.toml");
        let m =
            PlantConfig::from_text(file, &(paper() + "\n[plant.mujoco]\nfriction = 0.4\n")).unwrap().mujoco.unwrap();
        assert_eq!(m.friction, 0.4);
        // The Python plant's DEFAULTS, read from its source: the two must agree, or a
        // scenario would be checked here as one robot and simulated as another.
        let py = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../python/examples/mujoco_plant.py"))
            .unwrap();
        let block = py.split("DEFAULTS = {").nth(1).and_then(|b| b.split('}').next()).expect("DEFAULTS in the plant");
        let d = RawMujoco::default();
        let ours = [
            ("chassis_mass_kg", d.chassis_mass_kg),
            ("wheel_mass_kg", d.wheel_mass_kg),
            ("torque_limit_n_m", d.torque_limit_n_m),
            ("velocity_gain_n_m_s", d.velocity_gain_n_m_s),
            ("friction", d.friction),
            ("timestep_s", d.timestep_s),
        ];
        let theirs: Vec<(String, f64)> = block
            .lines()
            .filter_map(|l| l.trim().trim_end_matches(',').split_once(':'))
            .map(|(k, v)| (k.trim().trim_matches('"').to_owned(), v.trim().parse::<f64>().unwrap()))
            .collect();
        assert_eq!(theirs.len(), ours.len(), "{theirs:?}");
        for (k, v) in ours {
            assert!(theirs.contains(&(k.to_owned(), v)), "{k} = {v} here, not in mujoco_plant.py's {theirs:?}");
        }
        assert_eq!((m.chassis_mass_kg, m.torque_limit_n_m, m.substeps), (40.0, 20.0, 4));
    }

    #[test]
    fn a_histogram_file_replaces_the_uniform_jitter_and_is_checked() {
        let file = Path::new("s.toml");
        let text = paper() + "\n[plant.latency]\nactuation_delay_s = 0.001\nhistogram = \"h.csv\"\n";
        let source = |csv: &'static str| {
            move |rel: &Path| -> Result<(std::path::PathBuf, String), LoadError> {
                Ok((rel.to_owned(), csv.to_owned()))
            }
        };
        let good = source("lo_s,hi_s,count\n0.002,0.003,5\n0.01,0.011,1\n");
        let l = PlantConfig::from_texts(file, &text, &good).unwrap().plant.latency.unwrap();
        assert_eq!(l.actuation_delay_ns, 1_000_000);
        let bins = l.histogram.unwrap();
        assert_eq!(bins[1], DelayBin { lo_ns: 10_000_000, hi_ns: 11_000_000, weight: 1 });
        let bad = source("lo_s,hi_s,count\n0.003,0.002,5\n");
        let err = PlantConfig::from_texts(file, &text, &bad).unwrap_err().to_string();
        assert!(err.contains("h.csv") && err.contains("line 2"), "{err}");
        let err = PlantConfig::from_text(file, &text).unwrap_err().to_string();
        assert!(err.contains("plant.latency.histogram"), "{err}");
        let both = text.clone() + "actuation_jitter_s = 0.001\n";
        let err = PlantConfig::from_texts(file, &both, &good).unwrap_err().to_string();
        assert!(err.contains("one or the other"), "{err}");
    }
}
