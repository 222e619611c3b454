//! The run directory a run writes: DIR/run.mcap (every message, with the run's
//! metadata), DIR/trace.csv and DIR/summary.json.

use crate::record::McapSink;
use crate::summary::{self, RunInfo, Summary};
use crate::trace::{self, Recorder};
use anyhow::{bail, Context};
use plant_sim::PlantConfig;
use proto::ControllerKind;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What a run's summary says about it besides its rows.
pub struct RunFacts<'a> {
    pub kind: ControllerKind,
    pub scenario: &'a Path,
    /// "lockstep" or "realtime".
    pub clock: &'a str,
    /// `zenoh`, `in-process` or `can:<interface>`.
    pub transport: &'a str,
    /// The plant's true geometry (for the true β).
    pub plant: &'a PlantConfig,
    pub controller_binary: PathBuf,
    /// Every step must be there (lockstep).
    pub complete: bool,
}

/// A run directory being written.
pub struct RunDir {
    out: PathBuf,
    sink: McapSink,
    started: Instant,
}

impl RunDir {
    /// Creates `out` and DIR/run.mcap with the run's metadata (`extra` besides the
    /// scenario's texts and the controller); messages are written when the run ends.
    pub fn create(out: &Path, facts: &RunFacts<'_>, extra: &[(&str, String)]) -> anyhow::Result<Self> {
        let started = Instant::now();
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        let mut all = vec![("clock", facts.clock.to_owned()), ("transport", facts.transport.to_owned())];
        all.extend(extra.iter().cloned());
        let meta = run_metadata(facts.scenario, facts.kind.name(), &all)?;
        let sink = McapSink::create_deferred(&out.join("run.mcap"), meta)?;
        Ok(Self { out: out.to_owned(), sink, started })
    }

    pub fn sink(&mut self) -> &mut McapSink {
        &mut self.sink
    }

    /// Finishes DIR/run.mcap and writes DIR/trace.csv and DIR/summary.json.
    pub fn finish(self, rec: &Recorder, facts: &RunFacts<'_>) -> anyhow::Result<Summary> {
        let Self { out, sink, started } = self;
        sink.finish()?;
        let wall_time_s = started.elapsed().as_secs_f64();
        let (rows, gaps) = rec.rows();
        if rows.is_empty() {
            bail!("the run recorded no complete step");
        }
        let steps = facts.plant.timing.steps;
        if facts.complete && (gaps.unanswered_states > 0 || rows.len() as u64 != steps) {
            bail!("lockstep run is incomplete: {} of {steps} steps recorded ({gaps:?})", rows.len());
        }
        write(&out.join("trace.csv"), trace::to_csv(&rows))?;
        let g = facts.plant.plant.geometry;
        let info = RunInfo {
            controller: facts.kind.name(),
            scenario: &facts.scenario.display().to_string(),
            clock: facts.clock,
            transport: facts.transport,
            beta_true: [1.0 / g.wheel_radius_m, g.half_track_m / g.wheel_radius_m],
            wall_time_s,
            status: rec.status,
            gaps,
            controller_binary: Some(facts.controller_binary.display().to_string()),
        };
        let summary = summary::summarize(&rows, info);
        write(&out.join("summary.json"), serde_json::to_string_pretty(&summary)? + "\n")?;
        Ok(summary)
    }
}

fn write(path: &Path, text: String) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// The metadata of a run: its scenario (and the fuzzy files it names) as text, so a
/// recording replays without the files it came from.
pub fn run_metadata(scenario: &Path, kind: &str, extra: &[(&str, String)]) -> anyhow::Result<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(scenario).with_context(|| format!("reading {}", scenario.display()))?;
    let mut m = BTreeMap::new();
    m.insert("controller".to_owned(), kind.to_owned());
    m.insert("scenario_path".to_owned(), scenario.display().to_string());
    let value: toml::Value = toml::from_str(&text).with_context(|| format!("parsing {}", scenario.display()))?;
    let base = scenario.parent().unwrap_or(Path::new("."));
    for which in ["s1", "s2"] {
        if let Some(rel) =
            value.get("controller").and_then(|c| c.get("fuzzy")).and_then(|f| f.get(which)).and_then(|v| v.as_str())
        {
            if let Ok(t) = std::fs::read_to_string(base.join(rel)) {
                m.insert(format!("file:{rel}"), t);
            }
        }
    }
    m.insert("scenario".to_owned(), text);
    for (k, v) in extra {
        m.insert((*k).to_owned(), v.clone());
    }
    Ok(m)
}
