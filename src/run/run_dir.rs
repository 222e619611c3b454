//! The run directory a run writes: DIR/run.mcap (every message, with the run's
//! metadata), DIR/trace.csv and DIR/summary.json.

use crate::record::McapSink;
use crate::run::controller_proc::Controller;
use crate::run::summary::{self, RunInfo, Summary};
use crate::run::trace::{self, Gaps, Recorder, Row};
use crate::run::verdict::{NotTracked, Outcome};
use anyhow::Context;
use params::scenario::Safety;
use plant_sim::PlantConfig;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What a run's summary says about it besides its rows.
pub struct RunFacts<'a> {
    pub controller: &'a Controller,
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
    /// The scenario's `[safety]` bounds.
    pub safety: Safety,
    /// CANopen drives the bridge config says do not watch the bridge (no heartbeat
    /// consumer): their node ids.
    pub unwatched_drives: Vec<u8>,
    /// The plant program's command line (`--plant-cmd`), if plant-sim was not the plant.
    pub plant_program: Option<&'a str>,
}

/// The nodes a run starts, each logging to DIR/<node>.log (`plant`: a plant program).
pub const NODES: [&str; 5] = ["plant-sim", "controller", "can-bridge", "virtual-drive", "plant"];

/// A run directory being written.
pub struct RunDir {
    out: PathBuf,
    sink: McapSink,
    started: Instant,
}

impl RunDir {
    /// Creates `out` and DIR/run.mcap with the run's metadata (`extra` besides the
    /// scenario's texts and the controller); messages are written when the run ends.
    pub fn create(
        out: &Path,
        facts: &RunFacts<'_>,
        extra: &[(&str, String)],
        live: Option<&crate::record::live::LiveView>,
    ) -> anyhow::Result<Self> {
        let started = Instant::now();
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        // A summary or trace of an earlier run in this directory must not pass for
        // this run's, should this one end without writing its own.
        let logs = NODES.map(|n| format!("{n}.log"));
        for old in ["summary.json", "trace.csv", "loop_delay.csv"].into_iter().chain(logs.iter().map(String::as_str)) {
            match std::fs::remove_file(out.join(old)) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    return Err(e).with_context(|| format!("removing {}", out.join(old).display()))
                }
                _ => {}
            }
        }
        let mut all = vec![("clock", facts.clock.to_owned()), ("transport", facts.transport.to_owned())];
        all.extend(extra.iter().cloned());
        if let Controller::Program(line) = facts.controller {
            all.push(("controller_cmd", line.clone()));
            // Where it ran: a relative path in the line means something there only
            // (`rig replay` runs it there again).
            if let Ok(cwd) = std::env::current_dir() {
                all.push(("controller_cwd", cwd.display().to_string()));
            }
        }
        if let Some(line) = facts.plant_program {
            all.push(("plant_cmd", line.to_owned()));
        }
        let meta = run_metadata(facts.scenario, facts.controller.name(), &all)?;
        let mut sink = McapSink::create_with_live(&out.join("run.mcap"), meta, live)?;
        // The nodes' logs, as foxglove.Log, as they are written.
        for node in NODES {
            sink.follow_log(node, &out.join(format!("{node}.log")))?;
        }
        Ok(Self { out: out.to_owned(), sink, started })
    }

    pub fn sink(&mut self) -> &mut McapSink {
        &mut self.sink
    }

    /// Finishes DIR/run.mcap and writes DIR/trace.csv and DIR/summary.json; `cut_short`
    /// says what ended the run early, if anything.
    pub fn finish(self, rec: &Recorder, facts: &RunFacts<'_>, cut_short: Option<String>) -> anyhow::Result<Summary> {
        let Self { out, sink, started } = self;
        let recorded = sink.finish()?;
        let wall_time_s = started.elapsed().as_secs_f64();
        let (rows, gaps) = rec.rows();
        if rows.is_empty() {
            let why = cut_short.unwrap_or_else(|| "nothing recorded".to_owned());
            return Err(NotTracked { outcome: Outcome::Incomplete, what: "the run".into(), reason: why }.into());
        }
        // The rig's own judgment: the scenario's reference at each state's time, on the
        // timeline the controller was given (HIL lockstep counts periods).
        let hil_lockstep = facts.clock == "lockstep" && facts.transport.starts_with("can:");
        let time_base = crate::run::judge::time_base(hil_lockstep, facts.plant.timing.control_period_ns);
        let kind = facts.controller.reference_kind();
        let (judged, reference_mismatch) =
            crate::run::judge::judge_rows(facts.scenario, kind, time_base, rec.controllers_first_state(), &rows)?;
        let mut rows = rows;
        for (r, j) in rows.iter_mut().zip(&judged) {
            r.set_judged(j.t_s, j.reference, j.error);
        }
        let cut_short = cut_short.or_else(|| rec.untrusted()).or_else(|| missing_steps(&rows, gaps, facts));
        let trace_path = out.join("trace.csv");
        let written = std::fs::File::create(&trace_path).and_then(|f| {
            let mut w = std::io::BufWriter::new(f);
            trace::write_csv(&rows, &mut w)?;
            std::io::Write::flush(&mut w)
        });
        written.with_context(|| format!("writing {}", trace_path.display()))?;
        let g = facts.plant.plant.geometry;
        let info = RunInfo {
            controller: facts.controller.name(),
            scenario: &facts.scenario.display().to_string(),
            clock: facts.clock,
            transport: facts.transport,
            beta_true: [1.0 / g.wheel_radius_m, g.half_track_m / g.wheel_radius_m],
            wall_time_s,
            states_span_s: rec.states_span_s(),
            status: rec.status,
            loop_delay: rec.loop_delay.as_ref(),
            bus: rec.bus.as_ref(),
            gaps,
            plant_changes: rec.plant_changes.clone(),
            foreign_reports: rec.foreign_reports,
            recording_dropped: recorded.dropped,
            rejected_samples: rec.rejected.clone(),
            controller_binary: Some(facts.controller_binary.display().to_string()),
            plant_cmd: facts.plant_program.map(str::to_owned),
            safety: facts.safety,
            unwatched_drives: facts.unwatched_drives.clone(),
            early_commands: rec.early_commands(),
            duplicate_commands: rec.duplicate_commands,
            unapplied: rec.unapplied(),
            estop_engaged: rec.estop_engaged(),
            judged: &judged,
            reference_mismatch,
            cut_short,
        };
        let summary = summary::summarize(&rows, info);
        if let Some(d) = &summary.loop_delay {
            write(&out.join("loop_delay.csv"), d.histogram_csv())?;
        }
        write(&out.join("summary.json"), serde_json::to_string_pretty(&summary)? + "\n")?;
        Ok(summary)
    }
}

/// What is missing from a run that was not cut short: in lockstep any step, in real
/// time the end of the scenario.
fn missing_steps(rows: &[Row], gaps: Gaps, facts: &RunFacts<'_>) -> Option<String> {
    let timing = facts.plant.timing;
    let steps = timing.steps;
    if facts.complete && (gaps.unanswered_states > 0 || rows.len() as u64 != steps) {
        return Some(format!("{} of {steps} steps recorded: {gaps}", rows.len()));
    }
    let times: Vec<f64> = rows.iter().map(Row::t_s).collect();
    short_of_the_end(&times, steps, timing.control_period_s())
}

/// Real time: a state may go unanswered (counted as missing commands), but the answered
/// ones (at `times_s`) must reach the end of `steps` steps of `period_s`, and must not
/// leave a hole (a loop that stalled), each to within ten periods or 2 % of the run.
fn short_of_the_end(times_s: &[f64], steps: u64, period_s: f64) -> Option<String> {
    let end_s = steps.saturating_sub(1) as f64 * period_s;
    let slack_s = (10.0 * period_s).max(0.02 * end_s);
    let last_s = times_s.last().copied().unwrap_or(0.0);
    if last_s < end_s - slack_s {
        return Some(format!("the record ends at t = {last_s} s of {end_s} s"));
    }
    let hole = times_s.windows(2).map(|w| (w[0], w[1] - w[0])).max_by(|a, b| a.1.total_cmp(&b.1));
    match hole {
        Some((from_s, gap_s)) if gap_s > slack_s => {
            Some(format!("no step recorded for {gap_s:.3} s after t = {from_s} s (at most {slack_s:.3} s)"))
        }
        _ => None,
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

#[cfg(test)]
mod tests {
    use super::short_of_the_end;

    #[test]
    fn the_gaps_of_a_run_are_told_in_words_not_as_rust_debug_text() {
        let g = crate::run::trace::Gaps { unanswered_states: 1, orphan_outputs: 3 };
        let said = format!("4999 of 5000 steps recorded: {g}");
        assert_eq!(
            said,
            "4999 of 5000 steps recorded: 1 state left unanswered by the controller, 3 outputs for states not recorded"
        );
        assert!(!said.contains('{') && !said.contains("unanswered_states"), "{said}");
    }

    fn every(period_s: f64, from_s: f64, to_s: f64) -> Vec<f64> {
        (0..).map(|k| from_s + k as f64 * period_s).take_while(|t| *t <= to_s + 1e-9).collect()
    }

    #[test]
    fn a_real_time_record_reaching_the_end_without_holes_is_whole() {
        // 250 steps of 20 ms end at 4.98 s; the slack is 0.2 s.
        assert_eq!(short_of_the_end(&every(0.02, 0.0, 4.98), 250, 0.02), None);
        assert_eq!(short_of_the_end(&every(0.02, 0.0, 4.80), 250, 0.02), None, "within the slack of the end");
        let mut jittered = every(0.02, 0.0, 4.98);
        jittered.retain(|t| !(1.0..1.15).contains(t));
        assert_eq!(short_of_the_end(&jittered, 250, 0.02), None, "a 0.18 s hole is within the slack");
    }

    #[test]
    fn a_real_time_record_that_ends_early_or_has_a_hole_is_short() {
        let early = short_of_the_end(&every(0.02, 0.0, 3.16), 250, 0.02).unwrap();
        assert!(early.contains("ends at t = 3.16"), "{early}");
        // States to 3.15 s, then none until 5.29 s: the scenario's time passed, its steps did not.
        let mut holed = every(0.02, 0.0, 3.16);
        holed.extend(every(0.02, 5.29, 5.30));
        let hole = short_of_the_end(&holed, 250, 0.02).unwrap();
        assert!(hole.contains("no step recorded for 2.130 s after t = 3.16"), "{hole}");
        assert!(short_of_the_end(&[], 250, 0.02).is_some(), "nothing recorded");
    }
}
