//! `rig sweep FILE --out DIR`: the robustness matrix. A sweep file names a base
//! scenario and axes (plant errors, delay, noise, limits, reference profile,
//! controller, compensation, seeds); every combination is one cell, run in process in
//! lockstep — the same cores and code as `rig sim --in-process` — on every core. Each
//! cell's scenario is written to DIR/cells/NNNNN.toml, so any cell can be run again
//! alone; DIR/results.csv has one row per cell, DIR/summary.md and the heatmaps
//! (DIR/verdict.{png,svg}, DIR/rms.{png,svg}) what they add up to. A sweep that was
//! stopped resumes: cells already in DIR/results.csv are not run again.
//! The file format is in docs/src/sweeps.md.

use crate::batch::heatmap::{Grid, Square};
use crate::batch::sweep::{derived_scenario, set};
use crate::run;
use crate::run::summary::{self, RunInfo, Summary};
use crate::run::verdict::Outcome;
use anyhow::{anyhow, bail, Context};
use proto::ControllerKind;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// A numeric axis: its name in the sweep file, the allowed range, and what it sets.
pub struct NumericAxis {
    pub name: &'static str,
    pub lo: f64,
    pub hi: f64,
    /// Scale (true) or set (false) `section.key` of the scenario.
    pub scale: bool,
    pub section: &'static str,
    pub key: &'static str,
}

/// How many numeric axes there are.
pub const N_NUMERIC: usize = 10;

/// The first `N_CORE` numeric axes are results.csv's columns after `profile`; the rest
/// (MuJoCo's, `[plant.mujoco]`) are its last columns, after `saturation`.
const N_CORE: usize = 8;

/// The numeric axes, in the order of results.csv's columns.
pub const NUMERIC_AXES: [NumericAxis; N_NUMERIC] = [
    NumericAxis {
        name: "wheel_radius_scale",
        lo: 0.01,
        hi: 100.0,
        scale: true,
        section: "plant",
        key: "wheel_radius_m",
    },
    NumericAxis { name: "half_track_scale", lo: 0.01, hi: 100.0, scale: true, section: "plant", key: "half_track_m" },
    NumericAxis {
        name: "actuation_delay_s",
        lo: 0.0,
        hi: 10.0,
        scale: false,
        section: "plant.latency",
        key: "actuation_delay_s",
    },
    NumericAxis {
        name: "position_noise_std_m",
        lo: 0.0,
        hi: 10.0,
        scale: false,
        section: "plant.noise",
        key: "position_std_m",
    },
    NumericAxis {
        name: "heading_noise_std_rad",
        lo: 0.0,
        hi: 10.0,
        scale: false,
        section: "plant.noise",
        key: "heading_std_rad",
    },
    NumericAxis {
        name: "wheel_speed_noise_std_rad_s",
        lo: 0.0,
        hi: 1e3,
        scale: false,
        section: "plant.noise",
        key: "wheel_speed_std_rad_s",
    },
    NumericAxis {
        name: "wheel_speed_limit_rad_s",
        lo: 1e-3,
        hi: f64::INFINITY,
        scale: false,
        section: "plant",
        key: "wheel_speed_limit_rad_s",
    },
    NumericAxis {
        name: "motor_time_constant_s",
        lo: 0.0,
        hi: 10.0,
        scale: false,
        section: "plant",
        key: "motor_time_constant_s",
    },
    // A plant program's own sections: only a sweep with `plant_cmd` may sweep them.
    NumericAxis {
        name: "mujoco_friction",
        lo: 1e-3,
        hi: 1000.0,
        scale: false,
        section: "plant.mujoco",
        key: "friction",
    },
    NumericAxis {
        name: "mujoco_torque_limit_n_m",
        lo: 1e-3,
        hi: 1e5,
        scale: false,
        section: "plant.mujoco",
        key: "torque_limit_n_m",
    },
];

/// The other axes. `limit_rad_s` sets the wheel speed limit of the plant and the
/// controller (`[controller.limits]`) to one number, `none` for no limit in either;
/// `saturation` (`clip` or `scale`) is the controller's.
pub const CHOICE_AXES: [&str; 6] = ["controller", "compensation", "profile", "seed", "limit_rad_s", "saturation"];

/// Columns of DIR/results.csv (an interface: add columns at the end only).
pub const RESULTS_HEADER: &str = "cell,controller,compensation,profile,wheel_radius_scale,half_track_scale,\
actuation_delay_s,position_noise_std_m,heading_noise_std_rad,wheel_speed_noise_std_rad_s,wheel_speed_limit_rad_s,\
motor_time_constant_s,seed,verdict,rms_position_error_m,final_position_error_m,settle_time_2cm_s,\
max_abs_wheel_command_rad_s,limit_rad_s,saturation,mujoco_friction,mujoco_torque_limit_n_m";

/// Latency compensation of a cell: none, or predicting over the cell's actuation delay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Compensation {
    Off,
    /// `[controller.latency] mode = "fixed"`, `horizon_s` = the cell's actuation delay.
    Delay,
}

impl Compensation {
    pub const fn name(self) -> &'static str {
        match self {
            Compensation::Off => "off",
            Compensation::Delay => "delay",
        }
    }
}

/// A checked sweep file.
#[derive(Debug, Clone)]
pub struct Sweep {
    /// The file it was read from, and its text.
    pub file: PathBuf,
    pub text: String,
    /// The base scenario (absolute).
    pub scenario: PathBuf,
    pub controllers: Vec<ControllerKind>,
    pub compensations: Vec<Compensation>,
    /// Profile names and the scenario tables each merges in (empty: the base's).
    pub profiles: Vec<(String, toml::Table)>,
    /// Values of each numeric axis (empty: the base's value).
    pub numeric: [Vec<f64>; N_NUMERIC],
    pub seeds: Vec<u64>,
    /// Wheel speed limits of plant and controller (`None`: no limit).
    pub limits: Vec<Option<f64>>,
    /// `clip` or `scale`.
    pub saturations: Vec<&'static str>,
    /// The heatmaps' x and y axes.
    pub heatmap: [String; 2],
    /// A plant program in plant-sim's place (`plant_cmd`, or `rig sweep --plant-cmd`):
    /// each cell is then a lockstep `rig sim --plant-cmd` run, and the directory the
    /// program is started in (the sweep file's for the file's key, the current one for
    /// the option's).
    pub plant_cmd: Option<(String, PathBuf)>,
}

/// One cell: an index into the product of the axes, and its values.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    pub index: usize,
    pub controller: ControllerKind,
    pub compensation: Compensation,
    /// Index into [`Sweep::profiles`] (None: the base scenario's reference).
    pub profile: Option<usize>,
    /// None: the base scenario's value.
    pub numeric: [Option<f64>; N_NUMERIC],
    pub seed: Option<u64>,
    /// None: the base scenario's limits; Some(None): no limit.
    pub limit: Option<Option<f64>>,
    pub saturation: Option<&'static str>,
}

/// What a cell came to (one row of results.csv).
#[derive(Debug, Clone, PartialEq)]
pub struct CellResult {
    pub index: usize,
    /// The cell's parameter columns, as written.
    pub params: String,
    /// Its `limit_rad_s,saturation` and MuJoCo columns (at the end of the row).
    pub limit_params: String,
    pub outcome: Outcome,
    pub rms_position_error_m: f64,
    pub final_position_error_m: f64,
    pub settle_time_2cm_s: Option<f64>,
    pub max_abs_wheel_command_rad_s: f64,
}

fn bad(file: &Path, key: &str, value: impl std::fmt::Display, allowed: &str) -> anyhow::Error {
    anyhow!("invalid sweep file {}:\n  `{key}` = {value}: must be {allowed}", file.display())
}

impl Sweep {
    /// Reads and checks a sweep file; errors name the file, the key and what is allowed.
    pub fn load(file: &Path) -> anyhow::Result<Self> {
        Self::load_with(file, None)
    }

    /// [`Sweep::load`], every cell run through the plant program `plant_cmd` (started
    /// in the current directory) when given: `rig sweep --plant-cmd`, which overrides
    /// the file's `plant_cmd`.
    pub fn load_with(file: &Path, plant_cmd: Option<&str>) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
        let t: toml::Table = text.parse().with_context(|| format!("parsing {}", file.display()))?;
        for key in t.keys() {
            if !["scenario", "axes", "profile", "heatmap", "plant_cmd"].contains(&key.as_str()) {
                return Err(bad(file, key, "…", "one of scenario, axes, profile, heatmap, plant_cmd"));
            }
        }
        let base = file.parent().unwrap_or(Path::new("."));
        let plant_cmd = match t.get("plant_cmd") {
            _ if plant_cmd.is_some() => {
                let dir = std::env::current_dir().context("the current directory")?;
                plant_cmd.map(|line| (line.to_owned(), dir))
            }
            None => None,
            Some(toml::Value::String(s)) if !s.trim().is_empty() => {
                let dir = std::fs::canonicalize(if base.as_os_str().is_empty() { Path::new(".") } else { base })
                    .with_context(|| format!("{}: its directory", file.display()))?;
                Some((s.clone(), dir))
            }
            Some(v) => {
                let what = "a command line (run with sh -c in the sweep file's directory, as `rig sim --plant-cmd`)";
                return Err(bad(file, "plant_cmd", v, what));
            }
        };
        let scenario = match t.get("scenario") {
            Some(toml::Value::String(s)) => {
                let p = base.join(s);
                std::fs::canonicalize(&p).with_context(|| format!("{}: `scenario` = {s:?}", file.display()))?
            }
            Some(v) => return Err(bad(file, "scenario", v, "a path to a scenario, relative to the sweep file")),
            None => return Err(bad(file, "scenario", "(missing)", "a path to a scenario, relative to the sweep file")),
        };
        let empty = toml::Table::new();
        let axes = match t.get("axes") {
            Some(toml::Value::Table(a)) => a,
            None => &empty,
            Some(v) => return Err(bad(file, "axes", v, "a table of axis = [values]")),
        };
        let profiles_table = match t.get("profile") {
            Some(toml::Value::Table(p)) => p.clone(),
            None => toml::Table::new(),
            Some(v) => return Err(bad(file, "profile", v, "tables [profile.NAME] of scenario sections")),
        };
        let names: Vec<&str> = NUMERIC_AXES.iter().map(|a| a.name).chain(CHOICE_AXES).collect();
        for key in axes.keys() {
            if !names.contains(&key.as_str()) {
                return Err(bad(file, &format!("axes.{key}"), "…", &format!("one of {}", names.join(", "))));
            }
        }
        let list = |name: &str| -> anyhow::Result<Vec<toml::Value>> {
            match axes.get(name) {
                None => Ok(vec![]),
                Some(toml::Value::Array(a)) if !a.is_empty() => Ok(a.clone()),
                Some(v) => Err(bad(file, &format!("axes.{name}"), v, "a non-empty list of values")),
            }
        };
        let strings = |name: &str, allowed: &[&str]| -> anyhow::Result<Vec<String>> {
            list(name)?
                .into_iter()
                .map(|v| match v.as_str() {
                    Some(s) if allowed.contains(&s) => Ok(s.to_owned()),
                    _ => Err(bad(file, &format!("axes.{name}"), &v, &format!("one of {}", allowed.join(", ")))),
                })
                .collect()
        };
        let mut controllers: Vec<ControllerKind> = strings("controller", &["conventional", "fuzzy", "kanayama"])?
            .iter()
            .map(|s| s.parse().expect("a checked name"))
            .collect();
        if controllers.is_empty() {
            controllers.push(ControllerKind::Fuzzy);
        }
        let mut compensations: Vec<Compensation> = strings("compensation", &["off", "delay"])?
            .iter()
            .map(|s| if s == "off" { Compensation::Off } else { Compensation::Delay })
            .collect();
        if compensations.is_empty() {
            compensations.push(Compensation::Off);
        }
        let profile_names: Vec<&str> = profiles_table.keys().map(String::as_str).collect();
        let mut profiles = Vec::new();
        for name in strings("profile", &profile_names)? {
            match &profiles_table[&name] {
                toml::Value::Table(overlay) => profiles.push((name, overlay.clone())),
                v => return Err(bad(file, &format!("profile.{name}"), v, "a table of scenario sections")),
            }
        }
        let mut numeric: [Vec<f64>; N_NUMERIC] = Default::default();
        for (axis, values) in NUMERIC_AXES.iter().zip(numeric.iter_mut()) {
            for v in list(axis.name)? {
                let x = v.as_float().or_else(|| v.as_integer().map(|i| i as f64));
                match x {
                    Some(x) if x >= axis.lo && x <= axis.hi => values.push(x),
                    _ => {
                        let range = format!("numbers in [{}, {}]", axis.lo, axis.hi);
                        return Err(bad(file, &format!("axes.{}", axis.name), v, &range));
                    }
                }
            }
        }
        let seeds = list("seed")?
            .into_iter()
            .map(|v| match v.as_integer() {
                Some(i) if i >= 0 => Ok(i as u64),
                _ => Err(bad(file, "axes.seed", &v, "non-negative integers")),
            })
            .collect::<anyhow::Result<Vec<u64>>>()?;
        let limits = list("limit_rad_s")?
            .into_iter()
            .map(|v| match (v.as_str(), v.as_float().or_else(|| v.as_integer().map(|i| i as f64))) {
                (Some("none"), _) => Ok(None),
                (_, Some(x)) if x > 0.0 && x.is_finite() => Ok(Some(x)),
                _ => Err(bad(file, "axes.limit_rad_s", &v, "numbers > 0 [rad/s], or \"none\" for no limit")),
            })
            .collect::<anyhow::Result<Vec<Option<f64>>>>()?;
        let saturations: Vec<&'static str> = strings("saturation", &["clip", "scale"])?
            .iter()
            .map(|s| if s == "clip" { "clip" } else { "scale" })
            .collect();
        if !limits.is_empty() && axes.contains_key("wheel_speed_limit_rad_s") {
            let why = "swept without limit_rad_s (which sets the plant's limit too)";
            return Err(bad(file, "axes.wheel_speed_limit_rad_s", "…", why));
        }
        let swept: Vec<&str> = names.iter().copied().filter(|n| axes.contains_key(*n)).collect();
        let heatmap = match t.get("heatmap") {
            None => default_heatmap(&swept),
            Some(toml::Value::Table(h)) => {
                let pick = |k: &str| match h.get(k).and_then(|v| v.as_str()) {
                    Some(n) if swept.contains(&n) && n != "controller" && n != "compensation" => Ok(n.to_owned()),
                    other => Err(bad(
                        file,
                        &format!("heatmap.{k}"),
                        other.map_or("(missing)".to_owned(), str::to_owned),
                        &format!("a swept axis other than controller and compensation ({})", swept.join(", ")),
                    )),
                };
                [pick("x")?, pick("y")?]
            }
            Some(v) => return Err(bad(file, "heatmap", v, "a table with x and y")),
        };
        let sweep = Sweep {
            file: file.to_owned(),
            text,
            scenario,
            controllers,
            compensations,
            profiles,
            numeric,
            seeds,
            limits,
            saturations,
            heatmap,
            plant_cmd,
        };
        sweep.check_program_axes()?;
        // The base scenario must load as every swept law reads it, so that a bad one is
        // named as the user's file, not as the generated cells/00000.toml.
        rig_node::config::plant(&sweep.scenario)?;
        rig_node::config::safety(&sweep.scenario)?;
        for kind in &sweep.controllers {
            rig_node::config::controller(&sweep.scenario, *kind)?;
        }
        Ok(sweep)
    }

    /// A plant program's own axes (`[plant.mujoco]`) need a plant program: plant-sim
    /// has no tyres or motors.
    fn check_program_axes(&self) -> anyhow::Result<()> {
        if self.plant_cmd.is_some() {
            return Ok(());
        }
        for (axis, values) in NUMERIC_AXES.iter().zip(&self.numeric).skip(N_CORE) {
            if !values.is_empty() {
                let why = "swept only with a plant program that reads it (`plant_cmd`, or --plant-cmd): plant-sim has \
                           no [plant.mujoco]";
                return Err(bad(&self.file, &format!("axes.{}", axis.name), "…", why));
            }
        }
        Ok(())
    }

    /// Every cell, in a fixed order (controller slowest, then compensation, profile,
    /// limit, saturation, the numeric axes in [`NUMERIC_AXES`] order, seed fastest).
    pub fn cells(&self) -> Vec<Cell> {
        fn opt<T: Clone>(v: &[T]) -> Vec<Option<T>> {
            if v.is_empty() {
                vec![None]
            } else {
                v.iter().cloned().map(Some).collect()
            }
        }
        let mut numeric_combos: Vec<[Option<f64>; N_NUMERIC]> = vec![[None; N_NUMERIC]];
        for (i, values) in self.numeric.iter().enumerate() {
            numeric_combos = numeric_combos
                .into_iter()
                .flat_map(|combo| {
                    opt(values).into_iter().map(move |v| {
                        let mut c = combo;
                        c[i] = v;
                        c
                    })
                })
                .collect();
        }
        let profiles: Vec<Option<usize>> =
            if self.profiles.is_empty() { vec![None] } else { (0..self.profiles.len()).map(Some).collect() };
        let mut cells = Vec::new();
        for &controller in &self.controllers {
            for &compensation in &self.compensations {
                for &profile in &profiles {
                    for limit in opt(&self.limits) {
                        for saturation in opt(&self.saturations) {
                            for numeric in &numeric_combos {
                                for seed in opt(&self.seeds) {
                                    let index = cells.len();
                                    let numeric = *numeric;
                                    cells.push(Cell {
                                        index,
                                        controller,
                                        compensation,
                                        profile,
                                        numeric,
                                        seed,
                                        limit,
                                        saturation,
                                    });
                                }
                            }
                        }
                    }
                }
            }
        }
        cells
    }

    /// The scenario text of `cell`.
    pub fn cell_scenario(&self, cell: &Cell) -> anyhow::Result<String> {
        let base: toml::Table = rig_node::config::read(&self.scenario)?.parse()?;
        let get = |section: &str, key: &str| -> Option<f64> {
            lookup(&base, section, key).and_then(|x| x.as_float().or_else(|| x.as_integer().map(|i| i as f64)))
        };
        let mut failed = None;
        let text = derived_scenario(&self.scenario, |t| {
            if let Some(p) = cell.profile {
                merge_profile(t, &self.profiles[p].1);
            }
            for (axis, value) in NUMERIC_AXES.iter().zip(cell.numeric) {
                let Some(v) = value else { continue };
                let v = if axis.scale {
                    match get(axis.section, axis.key) {
                        Some(b) => b * v,
                        None => {
                            failed = Some(format!("{}.{} to scale", axis.section, axis.key));
                            continue;
                        }
                    }
                } else {
                    v
                };
                if axis.section == "plant.latency" && t.get("plant").is_none_or(|p| p.get("latency").is_none()) {
                    set(t, "plant.latency", "actuation_jitter_s", 0.0.into());
                    set(t, "plant.latency", "seed", 1.into());
                }
                set(t, axis.section, axis.key, v.into());
            }
            if let Some(seed) = cell.seed {
                let seed = toml::Value::Integer(seed as i64);
                set(t, "plant.noise", "seed", seed.clone());
                if t.get("plant").is_some_and(|p| p.get("latency").is_some()) {
                    set(t, "plant.latency", "seed", seed);
                }
            }
            match cell.limit {
                None => {}
                Some(None) => {
                    set(t, "plant", "wheel_speed_limit_rad_s", f64::INFINITY.into());
                    if let Some(toml::Value::Table(c)) = t.get_mut("controller") {
                        c.remove("limits");
                    }
                }
                Some(Some(lim)) => {
                    set(t, "plant", "wheel_speed_limit_rad_s", lim.into());
                    set(t, "controller.limits", "wheel_speed_limit_rad_s", lim.into());
                    if lookup(t, "controller.limits", "saturation").is_none() {
                        set(t, "controller.limits", "saturation", "scale".into());
                    }
                }
            }
            if let Some(sat) = cell.saturation {
                if lookup(t, "controller.limits", "wheel_speed_limit_rad_s").is_some() {
                    set(t, "controller.limits", "saturation", sat.into());
                }
            }
            match cell.compensation {
                Compensation::Off => set(t, "controller.latency", "mode", "off".into()),
                Compensation::Delay => {
                    let delay =
                        lookup(t, "plant.latency", "actuation_delay_s").and_then(|d| d.as_float()).unwrap_or(0.0);
                    set(t, "controller.latency", "mode", "fixed".into());
                    set(t, "controller.latency", "horizon_s", delay.into());
                }
            }
        })?;
        if let Some(what) = failed {
            bail!("{}: the base scenario has no {what}", self.scenario.display());
        }
        Ok(text)
    }

    /// The parameter columns of `cell` in results.csv: every axis, swept or not (the
    /// base scenario's value when not).
    pub fn params(&self, cell: &Cell, scenario_text: &str) -> String {
        let t: toml::Table = scenario_text.parse().unwrap_or_default();
        let value = |section: &str, key: &str| -> String {
            match lookup(&t, section, key).cloned() {
                Some(toml::Value::Float(f)) => fmt_f64(f),
                Some(toml::Value::Integer(i)) => i.to_string(),
                _ => "0".into(),
            }
        };
        let profile = cell.profile.map_or("base", |p| self.profiles[p].0.as_str());
        let mut s = format!("{},{},{profile}", cell.controller.name(), cell.compensation.name());
        for (axis, v) in NUMERIC_AXES.iter().zip(cell.numeric).take(N_CORE) {
            let text = match (axis.scale, v) {
                (true, v) => fmt_f64(v.unwrap_or(1.0)),
                (false, _) => value(axis.section, axis.key),
            };
            s.push(',');
            s.push_str(&text);
        }
        s.push(',');
        s.push_str(&value("plant.noise", "seed"));
        s
    }

    /// The `limit_rad_s,saturation` columns of `cell` in results.csv: the controller's
    /// wheel limits in the cell's scenario, `none,none` without them. (A cell of
    /// `limit_rad_s = "none"` keeps its swept saturation, which then changes nothing.)
    pub fn limit_params(&self, cell: &Cell, scenario_text: &str) -> String {
        let t: toml::Table = scenario_text.parse().unwrap_or_default();
        let limit = lookup(&t, "controller.limits", "wheel_speed_limit_rad_s")
            .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)));
        let saturation = lookup(&t, "controller.limits", "saturation").and_then(|v| v.as_str());
        let mut s = match (limit, cell.saturation) {
            (Some(l), _) => format!("{},{}", fmt_f64(l), saturation.unwrap_or("none")),
            (None, Some(sat)) => format!("none,{sat}"),
            (None, None) => "none,none".to_owned(),
        };
        // The MuJoCo columns: the cell's `[plant.mujoco]` value, `default` where the
        // scenario leaves it to the plant's default.
        for axis in &NUMERIC_AXES[N_CORE..] {
            s.push(',');
            match lookup(&t, axis.section, axis.key) {
                Some(toml::Value::Float(f)) => s.push_str(&fmt_f64(*f)),
                Some(toml::Value::Integer(i)) => s.push_str(&i.to_string()),
                _ => s.push_str("default"),
            }
        }
        s
    }
}

/// `section.key` of a scenario table (`section` dotted, e.g. `plant.latency`).
fn lookup<'a>(t: &'a toml::Table, section: &str, key: &str) -> Option<&'a toml::Value> {
    let mut v = t.get(section.split('.').next()?)?;
    for part in section.split('.').skip(1) {
        v = v.get(part)?;
    }
    v.get(key)
}

fn default_heatmap(swept: &[&str]) -> [String; 2] {
    let mut numeric = swept.iter().filter(|n| !["controller", "compensation"].contains(n));
    let x = numeric.next().copied().unwrap_or("controller");
    let y = numeric.next().copied().unwrap_or(x);
    [x.to_owned(), y.to_owned()]
}

/// Merges a profile's `overlay` into the scenario `t`: its `[reference]` replaces the
/// scenario's whole (the profiles have different keys), other tables are merged key by
/// key.
fn merge_profile(t: &mut toml::Table, overlay: &toml::Table) {
    for (k, v) in overlay {
        match (k.as_str(), t.get_mut(k), v) {
            ("reference", _, _) => {
                t.insert(k.clone(), v.clone());
            }
            (_, Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            _ => {
                t.insert(k.clone(), v.clone());
            }
        }
    }
}

/// Merges `overlay` into `t`, table by table (values replace).
fn merge(t: &mut toml::Table, overlay: &toml::Table) {
    for (k, v) in overlay {
        match (t.get_mut(k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            _ => {
                t.insert(k.clone(), v.clone());
            }
        }
    }
}

/// f64 for a CSV: shortest round trip (exponent form when long), `inf` for infinity.
fn fmt_f64(v: f64) -> String {
    rig_node::shortest(v)
}

/// Runs one cell in process: writes its scenario to `cells/`, and (if `traces`) its
/// trace next to it as `NNNNN.trace.csv`, byte for byte what `rig sim --in-process`
/// writes for that scenario.
pub fn run_cell(sweep: &Sweep, cell: &Cell, cells_dir: &Path, traces: bool) -> anyhow::Result<CellResult> {
    let text = sweep.cell_scenario(cell)?;
    let file = cells_dir.join(format!("{:05}.toml", cell.index));
    std::fs::write(&file, &text).with_context(|| format!("writing {}", file.display()))?;
    if let Some((line, dir)) = &sweep.plant_cmd {
        return run_cell_program(sweep, cell, &text, &file, line, dir, traces);
    }
    let rec = run::in_process(&file, cell.controller, None).with_context(|| format!("cell {}", cell.index))?;
    let (rows, gaps) = rec.rows();
    if rows.is_empty() {
        bail!("cell {}: no step recorded", cell.index);
    }
    if traces {
        let path = cells_dir.join(format!("{:05}.trace.csv", cell.index));
        std::fs::write(&path, crate::run::trace::to_csv(&rows))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let plant = rig_node::config::plant(&file)?;
    let g = plant.plant.geometry;
    let (judged, reference_mismatch) =
        crate::run::judge::judge_rows(&file, cell.controller, controller::TimeBase::Stamp, None, &rows)?;
    let s: Summary = summary::summarize(
        &rows,
        RunInfo {
            controller: cell.controller.name(),
            scenario: &file.display().to_string(),
            clock: "lockstep",
            transport: "in-process",
            beta_true: [1.0 / g.wheel_radius_m, g.half_track_m / g.wheel_radius_m],
            wall_time_s: 0.0,
            states_span_s: None,
            status: rec.status,
            loop_delay: rec.loop_delay.as_ref(),
            bus: rec.bus.as_ref(),
            gaps,
            plant_changes: vec![],
            foreign_reports: 0,
            recording_dropped: 0,
            rejected_samples: Default::default(),
            controller_binary: None,
            plant_cmd: None,
            safety: rig_node::config::safety(&file)?,
            unwatched_drives: Vec::new(),
            early_commands: 0,
            duplicate_commands: 0,
            unapplied: None,
            estop_engaged: None,
            judged: &judged,
            reference_mismatch,
            cut_short: (rows.len() as u64 != plant.timing.steps)
                .then(|| format!("{} of {} steps", rows.len(), plant.timing.steps)),
        },
    );
    Ok(CellResult::of_run(sweep, cell, &text, &s))
}

/// Runs one cell through a plant program: `rig sim --plant-cmd LINE` in lockstep, the
/// run in DIR/cells/NNNNN.run (its trace copied to NNNNN.trace.csv if `traces`), and
/// the cell's result from the run's summary.json, judged by the rig as every run is.
fn run_cell_program(
    sweep: &Sweep,
    cell: &Cell,
    text: &str,
    file: &Path,
    line: &str,
    dir: &Path,
    traces: bool,
) -> anyhow::Result<CellResult> {
    let file = std::fs::canonicalize(file).with_context(|| format!("{}", file.display()))?;
    let run_dir = file.with_extension("run");
    let _ = std::fs::remove_dir_all(&run_dir);
    let exe = std::env::current_exe().context("the rig binary")?;
    // A robot name of its own: cells run side by side, and beside other runs.
    let robot = format!("sweep-{}-{:05}", std::process::id(), cell.index);
    let out = std::process::Command::new(exe)
        .args(["sim", "--controller", cell.controller.name(), "--robot", &robot, "--scenario"])
        .arg(&file)
        .arg("--out")
        .arg(&run_dir)
        .args(["--plant-cmd", line])
        .current_dir(dir)
        .stdin(std::process::Stdio::null())
        .output()
        .with_context(|| format!("cell {}: starting rig sim", cell.index))?;
    let summary_path = run_dir.join("summary.json");
    let s: Summary = match std::fs::read_to_string(&summary_path) {
        Ok(t) => {
            serde_json::from_str(&t).with_context(|| format!("cell {}: {}", cell.index, summary_path.display()))?
        }
        Err(_) => {
            let err = String::from_utf8_lossy(&out.stderr);
            let tail: Vec<&str> = err.lines().rev().take(8).collect();
            let tail: Vec<&str> = tail.into_iter().rev().collect();
            bail!("cell {}: rig sim wrote no summary ({}):\n{}", cell.index, out.status, tail.join("\n"));
        }
    };
    if traces {
        let path = file.with_extension("trace.csv");
        std::fs::copy(run_dir.join("trace.csv"), &path).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(CellResult::of_run(sweep, cell, text, &s))
}

impl CellResult {
    /// The result of `cell` (scenario `text`) from its run's summary, however it ran.
    fn of_run(sweep: &Sweep, cell: &Cell, text: &str, s: &Summary) -> Self {
        CellResult {
            index: cell.index,
            params: sweep.params(cell, text),
            limit_params: sweep.limit_params(cell, text),
            outcome: s.verdict.outcome,
            rms_position_error_m: s.rms_position_error_m,
            final_position_error_m: s.final_error.x_e_m.hypot(s.final_error.y_e_m),
            settle_time_2cm_s: s.settle_time_2cm_s,
            max_abs_wheel_command_rad_s: s.max_abs_wheel_command_rad_s,
        }
    }

    pub fn csv_row(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{}",
            self.index,
            self.params,
            self.outcome.name(),
            fmt_f64(self.rms_position_error_m),
            fmt_f64(self.final_position_error_m),
            self.settle_time_2cm_s.map_or(String::new(), fmt_f64),
            fmt_f64(self.max_abs_wheel_command_rad_s),
            self.limit_params,
        )
    }

    fn parse(line: &str) -> Option<Self> {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != RESULTS_HEADER.split(',').count() {
            return None;
        }
        let num = |s: &str| -> Option<f64> {
            match s {
                "inf" => Some(f64::INFINITY),
                "NaN" => Some(f64::NAN),
                _ => s.parse().ok(),
            }
        };
        let outcome = match f[13] {
            "tracked" => Outcome::Tracked,
            "diverged" => Outcome::Diverged,
            "incomplete" => Outcome::Incomplete,
            "off_track" => Outcome::OffTrack,
            _ => return None,
        };
        Some(CellResult {
            index: f[0].parse().ok()?,
            params: f[1..13].join(","),
            limit_params: f[18..].join(","),
            outcome,
            rms_position_error_m: num(f[14])?,
            final_position_error_m: num(f[15])?,
            settle_time_2cm_s: if f[16].is_empty() { None } else { Some(num(f[16])?) },
            max_abs_wheel_command_rad_s: num(f[17])?,
        })
    }
}

/// How to run a sweep.
pub struct Options<'a> {
    pub out: &'a Path,
    /// Worker threads (0: one per core).
    pub jobs: usize,
    /// Keep each cell's trace (DIR/cells/NNNNN.trace.csv).
    pub traces: bool,
    /// Discard the results of an earlier sweep in `out`.
    pub restart: bool,
    /// Run only this shard's cells ([`Shard`]).
    pub shard: Option<Shard>,
    /// Called with (cells done, cells in all) as cells finish.
    pub progress: &'a (dyn Fn(usize, usize) + Sync),
}

/// Shard K of N (`--shard K/N`, 0 ≤ K < N): the cells whose index is K modulo N. The
/// split depends on the sweep file alone, not on the machine or the threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub k: usize,
    pub n: usize,
}

impl Shard {
    pub fn holds(&self, cell: usize) -> bool {
        cell % self.n == self.k
    }
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("{s:?}: must be K/N with integers 0 ≤ K < N (N ≤ 100000), e.g. 0/4");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        // Digits only: no sign (`+1/2` is no shard name a user means).
        let digits = |t: &str| !t.is_empty() && t.bytes().all(|b| b.is_ascii_digit());
        if !digits(k) || !digits(n) {
            return Err(bad());
        }
        let (k, n): (usize, usize) = (k.parse().map_err(|_| bad())?, n.parse().map_err(|_| bad())?);
        if n == 0 || n > 100_000 || k >= n {
            return Err(bad());
        }
        Ok(Self { k, n })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.k, self.n)
    }
}

/// DIR/shard.toml of a shard's run: what `rig sweep merge` checks the shards by.
fn shard_toml(sweep: &Sweep, shard: Shard) -> String {
    use sha2::Digest;
    let digest = format!("{:x}", sha2::Sha256::digest(sweep.text.as_bytes()));
    let file = std::fs::canonicalize(&sweep.file).unwrap_or_else(|_| sweep.file.clone());
    let mut t = toml::Table::new();
    t.insert("sweep".into(), file.display().to_string().into());
    t.insert("sweep_sha256".into(), digest.into());
    t.insert("shard".into(), shard.to_string().into());
    toml::to_string(&t).unwrap_or_default()
}

/// What [`run_sweep`] did.
pub struct SweepRun {
    pub results: Vec<CellResult>,
    /// Cells found done in DIR/results.csv and not run again.
    pub resumed: usize,
    pub wall_time_s: f64,
}

/// Runs every cell of `sweep` not yet in DIR/results.csv, in parallel, appending each
/// result as it finishes; then rewrites results.csv in cell order and writes
/// summary.md and the heatmaps.
pub fn run_sweep(sweep: &Sweep, opts: &Options<'_>) -> anyhow::Result<SweepRun> {
    use rayon::prelude::*;
    let started = std::time::Instant::now();
    let out = opts.out;
    let cells_dir = out.join("cells");
    std::fs::create_dir_all(&cells_dir).with_context(|| format!("creating {}", cells_dir.display()))?;
    let cells = sweep.cells();
    let results_path = out.join("results.csv");
    let copy_path = out.join("sweep.toml");
    let shard_path = out.join("shard.toml");
    let mine = |c: &Cell| opts.shard.is_none_or(|s| s.holds(c.index));
    let mut done: BTreeMap<usize, CellResult> = BTreeMap::new();
    if opts.restart {
        let _ = std::fs::remove_file(&results_path);
    } else if results_path.exists() {
        let earlier = std::fs::read_to_string(&copy_path).unwrap_or_default();
        if earlier != sweep.text {
            bail!(
                "{} holds the results of another sweep (its sweep.toml differs from {}): pass --restart to discard \
                 them, or another --out",
                out.display(),
                sweep.file.display()
            );
        }
        let earlier_shard = std::fs::read_to_string(&shard_path).ok();
        if earlier_shard != opts.shard.map(|s| shard_toml(sweep, s)) {
            let what = opts.shard.map_or("the whole sweep".to_owned(), |s| format!("shard {s}"));
            bail!(
                "{} holds the results of another shard of this sweep (its shard.toml is not {what}'s): pass \
                 --restart to discard them, or another --out",
                out.display()
            );
        }
        done = read_results(&results_path, &cells, sweep, "pass --restart to discard them")?;
        done.retain(|i, _| mine(&cells[*i]));
    }
    std::fs::write(&copy_path, &sweep.text).with_context(|| format!("writing {}", copy_path.display()))?;
    match opts.shard {
        Some(s) => std::fs::write(&shard_path, shard_toml(sweep, s))
            .with_context(|| format!("writing {}", shard_path.display()))?,
        None => {
            let _ = std::fs::remove_file(&shard_path);
        }
    }
    let resumed = done.len();
    // Rewrite what is kept (drops a row cut by a kill), then append as cells finish.
    let mut kept = format!("{RESULTS_HEADER}\n");
    for r in done.values() {
        kept.push_str(&r.csv_row());
        kept.push('\n');
    }
    std::fs::write(&results_path, kept).with_context(|| format!("writing {}", results_path.display()))?;
    let file = std::sync::Mutex::new(
        std::fs::OpenOptions::new()
            .append(true)
            .open(&results_path)
            .with_context(|| format!("opening {}", results_path.display()))?,
    );
    let todo: Vec<&Cell> = cells.iter().filter(|c| mine(c) && !done.contains_key(&c.index)).collect();
    let total = cells.iter().filter(|c| mine(c)).count();
    let finished = std::sync::atomic::AtomicUsize::new(resumed);
    (opts.progress)(resumed, total);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(opts.jobs).build()?;
    let new: Vec<CellResult> = pool.install(|| {
        todo.par_iter()
            .map(|cell| {
                let r = run_cell(sweep, cell, &cells_dir, opts.traces)?;
                let mut f = file.lock().map_err(|_| anyhow!("a worker panicked"))?;
                writeln!(f, "{}", r.csv_row()).with_context(|| format!("writing {}", results_path.display()))?;
                drop(f);
                let n = finished.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                (opts.progress)(n, total);
                Ok(r)
            })
            .collect::<anyhow::Result<Vec<_>>>()
    })?;
    for r in new {
        done.insert(r.index, r);
    }
    let results: Vec<CellResult> = done.into_values().collect();
    let wall_time_s = started.elapsed().as_secs_f64();
    let made = format!("{} run now, {resumed} from an earlier run, {wall_time_s:.1} s", results.len() - resumed);
    write_outputs(sweep, &cells, &results, out, &made)?;
    Ok(SweepRun { results, resumed, wall_time_s })
}

/// DIR/results.csv (in cell order), summary.md and the heatmaps of `results`.
fn write_outputs(sweep: &Sweep, cells: &[Cell], results: &[CellResult], out: &Path, made: &str) -> anyhow::Result<()> {
    let results_path = out.join("results.csv");
    let mut csv = format!("{RESULTS_HEADER}\n");
    for r in results {
        csv.push_str(&r.csv_row());
        csv.push('\n');
    }
    let tmp = out.join("results.csv.tmp");
    std::fs::write(&tmp, csv).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &results_path).with_context(|| format!("writing {}", results_path.display()))?;
    let md = summary_md(sweep, cells, results, made);
    let md_path = out.join("summary.md");
    std::fs::write(&md_path, md).with_context(|| format!("writing {}", md_path.display()))?;
    crate::batch::heatmap::draw(&grid(sweep, cells, results), out)
}

/// `rig sweep merge OUT DIR…`: the shards of one sweep (`--shard K/N` runs into the
/// DIRs) as the whole sweep's results in OUT. The shards must be of the same sweep file
/// (its text's SHA-256), and together complete and disjoint: every K of 0..N once, each
/// with all its cells. OUT/results.csv is then the bytes an unsharded run writes.
pub fn merge_shards(out: &Path, dirs: &[PathBuf]) -> anyhow::Result<Vec<CellResult>> {
    if dirs.is_empty() {
        bail!("rig sweep merge: no shard directories given");
    }
    // OUT must be none of the shards: its results.csv would be written over one of the
    // inputs (and every later merge of the same shards would fail).
    if let Ok(out_real) = std::fs::canonicalize(out) {
        for d in dirs {
            if std::fs::canonicalize(d).is_ok_and(|d| d == out_real) {
                bail!(
                    "rig sweep merge: OUT {} is one of the shards it merges ({}); merge into a directory of its own",
                    out.display(),
                    d.display()
                );
            }
        }
    }
    let mut shards: Vec<(PathBuf, toml::Table)> = Vec::new();
    for d in dirs {
        let path = d.join("shard.toml");
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!("{}: no shard of a sweep (`rig sweep FILE --shard K/N --out DIR`)", path.display())
        })?;
        let t: toml::Table = text.parse().with_context(|| format!("parsing {}", path.display()))?;
        shards.push((d.clone(), t));
    }
    let field = |t: &toml::Table, k: &str, d: &Path| -> anyhow::Result<String> {
        t.get(k)
            .and_then(|v| v.as_str())
            .map(str::to_owned)
            .ok_or_else(|| anyhow!("{}/shard.toml: no `{k}`", d.display()))
    };
    let (first_dir, first) = &shards[0];
    let (file, digest) = (field(first, "sweep", first_dir)?, field(first, "sweep_sha256", first_dir)?);
    let mut by_k: BTreeMap<usize, PathBuf> = BTreeMap::new();
    let mut n_all = None;
    for (d, t) in &shards {
        if field(t, "sweep_sha256", d)? != digest {
            bail!(
                "{} is a shard of another sweep than {} ({} there, {} here): merge the shards of one sweep file",
                d.display(),
                first_dir.display(),
                field(t, "sweep", d)?,
                file
            );
        }
        let shard: Shard =
            field(t, "shard", d)?.parse().map_err(|e| anyhow!("{}/shard.toml: `shard` = {e}", d.display()))?;
        if *n_all.get_or_insert(shard.n) != shard.n {
            bail!("{} is shard {shard}, but {} is of {} shards", d.display(), first_dir.display(), n_all.unwrap_or(0));
        }
        if let Some(other) = by_k.insert(shard.k, d.clone()) {
            bail!("{} and {} are both shard {shard}: the shards overlap", other.display(), d.display());
        }
    }
    let n = n_all.unwrap_or(1);
    let missing: Vec<String> = (0..n).filter(|k| !by_k.contains_key(k)).map(|k| format!("{k}/{n}")).collect();
    if !missing.is_empty() {
        bail!("shard {} of the sweep {file} missing: run it and merge it with the others", missing.join(", "));
    }
    let sweep = Sweep::load(Path::new(&file)).with_context(|| format!("the sweep file of the shards, {file}"))?;
    if sweep.text != std::fs::read_to_string(first_dir.join("sweep.toml")).unwrap_or_default() {
        bail!("{file} changed since the shards were run (its text is not {}/sweep.toml)", first_dir.display());
    }
    let cells = sweep.cells();
    let mut all: BTreeMap<usize, CellResult> = BTreeMap::new();
    for (k, d) in &by_k {
        let shard = Shard { k: *k, n };
        let done = read_results(&d.join("results.csv"), &cells, &sweep, "it is no shard of this sweep: leave it out")?;
        let want = cells.iter().filter(|c| shard.holds(c.index)).count();
        if let Some(i) = done.keys().find(|i| !shard.holds(**i)) {
            bail!("{}: cell {i} is not shard {shard}'s", d.display());
        }
        if done.len() != want {
            bail!(
                "{}: shard {shard} has {} of its {want} cells: run it again (it resumes) before merging",
                d.display(),
                done.len()
            );
        }
        all.extend(done);
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(out.join("sweep.toml"), &sweep.text).with_context(|| format!("writing {}", out.display()))?;
    let results: Vec<CellResult> = all.into_values().collect();
    write_outputs(&sweep, &cells, &results, out, &format!("merged from {n} shards"))?;
    Ok(results)
}

/// The rows of an earlier run of the same sweep; a row whose parameters are not its
/// cell's (the base scenario changed) is an error, a cut last row is dropped.
/// `hint` says what to do about results that are not this sweep's.
fn read_results(path: &Path, cells: &[Cell], sweep: &Sweep, hint: &str) -> anyhow::Result<BTreeMap<usize, CellResult>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    if lines.next() != Some(RESULTS_HEADER) {
        bail!("{}: not the results of `rig sweep` (its header differs): {hint}", path.display());
    }
    let mut done = BTreeMap::new();
    for line in lines {
        let Some(r) = CellResult::parse(line) else { continue };
        let Some(cell) = cells.get(r.index) else { continue };
        let text = sweep.cell_scenario(cell)?;
        let want = format!("{},{}", sweep.params(cell, &text), sweep.limit_params(cell, &text));
        let had = format!("{},{}", r.params, r.limit_params);
        if had != want {
            bail!(
                "{}: cell {} was run with {} but is now {} (the base scenario changed?): {hint}",
                path.display(),
                r.index,
                had,
                want
            );
        }
        done.insert(r.index, r);
    }
    Ok(done)
}

/// The label of a cell's panel: controller, plus the compensation and the saturation
/// when they are swept.
pub fn panel_name(sweep: &Sweep, cell: &Cell) -> String {
    let mut name = cell.controller.name().to_owned();
    if sweep.compensations.len() > 1 {
        name += &format!(", compensation {}", cell.compensation.name());
    }
    if let (true, Some(sat)) = (sweep.saturations.len() > 1, cell.saturation) {
        name += &format!(", {sat}");
    }
    // Limits swept off the heatmap's axes: a panel each, not a square over both.
    if let (true, Some(limit)) =
        (sweep.limits.len() > 1 && !sweep.heatmap.iter().any(|a| a == "limit_rad_s"), cell.limit)
    {
        name += &limit.map_or(", no limit".to_owned(), |l| format!(", limit {} rad/s", fmt_f64(l)));
    }
    name
}

/// The value of axis `name` of a cell, as text.
pub fn axis_value(sweep: &Sweep, cell: &Cell, name: &str) -> String {
    if let Some(i) = NUMERIC_AXES.iter().position(|a| a.name == name) {
        return cell.numeric[i].map_or("base".into(), fmt_f64);
    }
    match name {
        "profile" => cell.profile.map_or("base".into(), |p| sweep.profiles[p].0.clone()),
        "seed" => cell.seed.map_or("base".into(), |s| s.to_string()),
        "controller" => cell.controller.name().into(),
        "limit_rad_s" => cell.limit.map_or("base".into(), |l| l.map_or("none".into(), fmt_f64)),
        "saturation" => cell.saturation.unwrap_or("base").into(),
        _ => cell.compensation.name().into(),
    }
}

/// The values of axis `name`, in order.
pub fn axis_values(sweep: &Sweep, name: &str) -> Vec<String> {
    if let Some(i) = NUMERIC_AXES.iter().position(|a| a.name == name) {
        return sweep.numeric[i].iter().map(|v| fmt_f64(*v)).collect();
    }
    match name {
        "profile" => sweep.profiles.iter().map(|p| p.0.clone()).collect(),
        "seed" => sweep.seeds.iter().map(|s| s.to_string()).collect(),
        "controller" => sweep.controllers.iter().map(|c| c.name().to_owned()).collect(),
        "limit_rad_s" => sweep.limits.iter().map(|l| l.map_or("none".into(), fmt_f64)).collect(),
        "saturation" => sweep.saturations.iter().map(|s| s.to_string()).collect(),
        _ => sweep.compensations.iter().map(|c| c.name().to_owned()).collect(),
    }
}

/// The heatmaps' data: per panel, per (x, y) value, the cells there (over every other
/// axis).
pub fn grid(sweep: &Sweep, cells: &[Cell], results: &[CellResult]) -> Grid {
    let [xa, ya] = &sweep.heatmap;
    let xs = axis_values(sweep, xa);
    let ys = if ya == xa { vec!["—".to_owned()] } else { axis_values(sweep, ya) };
    let xs = if xs.is_empty() { vec!["base".to_owned()] } else { xs };
    let ys = if ys.is_empty() { vec!["base".to_owned()] } else { ys };
    let mut panels: Vec<String> = Vec::new();
    for c in cells {
        let p = panel_name(sweep, c);
        if !panels.contains(&p) {
            panels.push(p);
        }
    }
    let mut grid = vec![vec![vec![Square::default(); xs.len()]; ys.len()]; panels.len()];
    for r in results {
        let cell = &cells[r.index];
        let p = panels.iter().position(|n| *n == panel_name(sweep, cell)).expect("a panel per cell");
        let x = xs.iter().position(|v| *v == axis_value(sweep, cell, xa)).unwrap_or(0);
        let y = if ya == xa { 0 } else { ys.iter().position(|v| *v == axis_value(sweep, cell, ya)).unwrap_or(0) };
        let slot = &mut grid[p][y][x];
        match r.outcome {
            Outcome::Tracked => {
                slot.tracked += 1;
                slot.worst_rms_m = slot.worst_rms_m.max(r.rms_position_error_m);
            }
            Outcome::OffTrack => slot.off_track += 1,
            Outcome::Diverged => slot.diverged += 1,
            Outcome::Incomplete => slot.incomplete += 1,
        }
    }
    let axes = [axis_label(xa), if ya == xa { String::new() } else { axis_label(ya) }];
    Grid { axes, panels, xs, ys, cells: grid }
}

/// An axis's name as a person reads it, with its unit.
pub fn axis_label(name: &str) -> String {
    match name {
        "wheel_radius_scale" => "true wheel radius / the controller's r",
        "half_track_scale" => "true half track / the controller's R",
        "actuation_delay_s" => "actuation delay (s)",
        "position_noise_std_m" => "position noise, standard deviation (m)",
        "heading_noise_std_rad" => "heading noise, standard deviation (rad)",
        "wheel_speed_noise_std_rad_s" => "wheel speed noise, standard deviation (rad/s)",
        "wheel_speed_limit_rad_s" => "the plant's wheel speed limit (rad/s)",
        "motor_time_constant_s" => "motor time constant (s)",
        "profile" => "reference profile",
        "controller" => "controller",
        "compensation" => "delay compensation",
        "seed" => "noise seed",
        "limit_rad_s" => "wheel speed limit, plant and controller (rad/s)",
        "saturation" => "the controller's saturation",
        "mujoco_friction" => "tyre friction (MuJoCo)",
        "mujoco_torque_limit_n_m" => "motor torque limit (MuJoCo, N·m)",
        other => other,
    }
    .to_owned()
}

/// The sweep's summary; `made` says how its results came to be ("5 run now, 0 from an
/// earlier run, 1.2 s", "merged from 3 shards").
fn summary_md(sweep: &Sweep, cells: &[Cell], results: &[CellResult], made: &str) -> String {
    let grid = grid(sweep, cells, results);
    let [xa, ya] = &sweep.heatmap;
    let mut md = format!(
        "# Robustness sweep `{}`\n\nBase scenario `{}`; {} cells ({made}).\n\n",
        sweep.file.display(),
        sweep.scenario.display(),
        results.len(),
    );
    if let Some((line, _)) = &sweep.plant_cmd {
        let _ = write!(md, "Plant: the program `{line}` (each cell a lockstep `rig sim --plant-cmd`).\n\n");
    }
    md.push_str(
        "| panel | tracked | off track | diverged | incomplete | worst RMS error of the tracked |\n\
         |---|---|---|---|---|---|\n",
    );
    for (p, name) in grid.panels.iter().enumerate() {
        let all = grid.cells[p].iter().flatten().fold(Square::default(), |a, c| Square {
            tracked: a.tracked + c.tracked,
            off_track: a.off_track + c.off_track,
            diverged: a.diverged + c.diverged,
            incomplete: a.incomplete + c.incomplete,
            worst_rms_m: a.worst_rms_m.max(c.worst_rms_m),
        });
        let _ = writeln!(
            md,
            "| {name} | {} of {} | {} | {} | {} | {:.2} cm |",
            all.tracked,
            all.cells(),
            all.off_track,
            all.diverged,
            all.incomplete,
            all.worst_rms_m * 100.0
        );
    }
    let _ = write!(
        md,
        "\nWhere each stops tracking: tracked cells of all at each `{ya}` (rows) and `{xa}` (columns), over every \
         other axis; the worst RMS position error of the tracked ones.\n"
    );
    for (p, name) in grid.panels.iter().enumerate() {
        let _ = write!(md, "\n### {name}\n\n| {ya} \\ {xa} |");
        for x in &grid.xs {
            let _ = write!(md, " {x} |");
        }
        md.push_str("\n|---|");
        md.push_str(&"---|".repeat(grid.xs.len()));
        md.push('\n');
        for (y, yv) in grid.ys.iter().enumerate() {
            let _ = write!(md, "| {yv} |");
            for s in &grid.cells[p][y] {
                let (t, n, worst) = (s.tracked, s.cells(), s.worst_rms_m);
                let text = match (t, n) {
                    (_, 0) => "–".to_owned(),
                    (t, n) if t == n => format!("✓ {:.1} cm", worst * 100.0),
                    (0, _) if s.diverged > 0 => format!("✗ {} diverged", s.diverged),
                    (0, _) if s.incomplete > 0 => format!("✗ {} incomplete", s.incomplete),
                    (0, _) => "✗ off track".to_owned(),
                    (t, n) => format!("{t}/{n}"),
                };
                let _ = write!(md, " {text} |");
            }
            md.push('\n');
        }
    }
    md
}
