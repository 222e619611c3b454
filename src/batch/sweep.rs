//! `rig sweep-delay`: the scenario's tracking against actuation delay, with and without
//! the controller's delay compensation, at several control rates — in process, in
//! lockstep (deterministic), as a markdown table (docs/src/timing.md, "Delay").

use crate::run;
use crate::run::trace::Row;
use crate::run::verdict::{self, Outcome, Verdict};
use anyhow::{anyhow, Context};
use proto::ControllerKind;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A scenario derived from `scenario`: its fuzzy system paths made absolute (so the
/// copy may live anywhere), then `edit` applied. Returns the TOML text.
pub fn derived_scenario(scenario: &Path, edit: impl FnOnce(&mut toml::Table)) -> anyhow::Result<String> {
    let text = rig_node::config::read(scenario)?;
    let mut t: toml::Table = text.parse().with_context(|| format!("parsing {}", scenario.display()))?;
    let base = scenario.parent().unwrap_or(Path::new(".")).to_owned();
    if let Some(fuzzy) = t.get_mut("controller").and_then(|c| c.get_mut("fuzzy")).and_then(|f| f.as_table_mut()) {
        for which in ["s1", "s2"] {
            if let Some(rel) = fuzzy.get(which).and_then(|v| v.as_str()).map(PathBuf::from) {
                let abs = std::path::absolute(base.join(&rel)).with_context(|| format!("{}", rel.display()))?;
                fuzzy.insert(which.into(), abs.display().to_string().into());
            }
        }
    }
    edit(&mut t);
    Ok(toml::to_string(&t)?)
}

/// Sets `[section] key = value` (section dotted, e.g. `plant.latency`).
pub fn set(t: &mut toml::Table, section: &str, key: &str, value: toml::Value) {
    let mut table = t;
    for part in section.split('.') {
        table = table
            .entry(part)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .expect("scenario sections are tables");
    }
    table.insert(key.into(), value);
}

/// One cell of the table: the largest distance of P from the reference over the
/// last second, and the verdict.
struct Cell {
    error_m: f64,
    outcome: Outcome,
}

impl Cell {
    fn text(&self) -> String {
        match self.outcome {
            Outcome::Tracked => format!("{:.2} cm", self.error_m * 100.0),
            other => other.name().to_owned(),
        }
    }
}

/// Runs the sweep; writes each run's scenario and the table (table.md) into `out`
/// and returns the table.
pub fn sweep(
    scenario: &Path,
    kind: ControllerKind,
    rates_hz: &[f64],
    delays_ms: &[f64],
    out: &Path,
) -> anyhow::Result<String> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let safety = rig_node::config::safety(scenario)?;
    let mut md = format!(
        "Largest distance of P from the reference over the last second, {kind} controller, `{}` \
         (lockstep; `diverged` past `[safety]`).\n\n| delay |",
        scenario.display()
    );
    for hz in rates_hz {
        write!(md, " {hz} Hz, off | {hz} Hz, compensated |")?;
    }
    md.push_str("\n|---|");
    md.push_str(&"---|---|".repeat(rates_hz.len()));
    md.push('\n');
    let mut rows: Vec<String> = delays_ms.iter().map(|d| format!("| {d} ms |")).collect();
    for &hz in rates_hz {
        let undelayed = run_one(scenario, kind, out, hz, None, None)?;
        for (i, &d_ms) in delays_ms.iter().enumerate() {
            for horizon in [None, Some(d_ms)] {
                let rows_run = run_one(scenario, kind, out, hz, Some(d_ms), horizon)?;
                let cell = judge(&rows_run, &undelayed, &safety);
                write!(rows[i], " {} |", cell.text())?;
            }
        }
    }
    for r in rows {
        md.push_str(&r);
        md.push('\n');
    }
    let table = out.join("table.md");
    std::fs::write(&table, &md).with_context(|| format!("writing {}", table.display()))?;
    Ok(md)
}

/// The scenario at `hz` with `delay_ms` of actuation delay and (if given) the fixed
/// compensation horizon `horizon_ms`, in process.
fn run_one(
    scenario: &Path,
    kind: ControllerKind,
    out: &Path,
    hz: f64,
    delay_ms: Option<f64>,
    horizon_ms: Option<f64>,
) -> anyhow::Result<Vec<Row>> {
    let text = derived_scenario(scenario, |t| {
        set(t, "timing", "control_period_s", (1.0 / hz).into());
        if let Some(d) = delay_ms {
            set(t, "plant.latency", "actuation_delay_s", (d / 1e3).into());
            set(t, "plant.latency", "actuation_jitter_s", 0.0.into());
        }
        if let Some(h) = horizon_ms {
            set(t, "controller.latency", "mode", "fixed".into());
            set(t, "controller.latency", "horizon_s", (h / 1e3).into());
        }
    })?;
    let name = match (delay_ms, horizon_ms) {
        (None, _) => format!("{hz}hz-undelayed.toml"),
        (Some(d), None) => format!("{hz}hz-{d}ms-off.toml"),
        (Some(d), Some(_)) => format!("{hz}hz-{d}ms-compensated.toml"),
    };
    let file = out.join(name);
    std::fs::write(&file, text).with_context(|| format!("writing {}", file.display()))?;
    let rec = run::in_process(&file, kind, None)?;
    let (rows, _) = rec.rows();
    if rows.is_empty() {
        return Err(anyhow!("{}: no step recorded", file.display()));
    }
    Ok(rows)
}

fn judge(rows: &[Row], undelayed: &[Row], safety: &params::scenario::Safety) -> Cell {
    let outcome = Verdict::judge(verdict::first_crossing(safety, rows), None).outcome;
    let end = rows.last().map_or(0.0, Row::t_s);
    let error_m = rows
        .iter()
        .zip(undelayed)
        .filter(|(r, _)| r.t_s() >= end - 1.0)
        .map(|(r, u)| {
            // The in-process built-in laws report their reference at every step.
            let q = u.reference.map_or(proto::Pose { x_m: f64::NAN, y_m: f64::NAN, theta_rad: f64::NAN }, |r| r.pose);
            (r.state.pose.x_m - q.x_m).hypot(r.state.pose.y_m - q.y_m)
        })
        .fold(0.0, f64::max);
    Cell { error_m, outcome }
}
