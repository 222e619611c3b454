//! The figures of merit of a run, written as DIR/summary.json and printed, and read
//! back by `rig report`.

use crate::record::sample::Rejected;
use crate::run::trace::{Gaps, PlantChange, Row};
use crate::run::verdict::{self, Verdict};
use params::scenario::Safety;
use proto::{guard, BusState, BusStatus, ClockKind, LatencySummary, LoopDelay, Role, SimStatus};
use serde::{Deserialize, Serialize};

/// Position error band for "settled" (the paper's claims are about convergence;
/// docs/src/model.md, "Scenario").
pub const SETTLE_BAND_M: f64 = 0.02;

/// JSON has no NaN or infinity: serde_json writes them as null (a diverged run has
/// them); they are read back as NaN.
fn reported() -> bool {
    true
}

fn null_is_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn nulls_are_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    Ok(<[Option<f64>; 2]>::deserialize(d)?.map(|v| v.unwrap_or(f64::NAN)))
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FinalError {
    #[serde(deserialize_with = "null_is_nan")]
    pub x_e_m: f64,
    #[serde(deserialize_with = "null_is_nan")]
    pub y_e_m: f64,
    #[serde(deserialize_with = "null_is_nan")]
    pub theta_e_rad: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Latency {
    pub samples: u64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

impl From<LatencySummary> for Latency {
    fn from(l: LatencySummary) -> Self {
        let us = |ns: u64| ns as f64 / 1e3;
        Self {
            samples: l.samples,
            p50_us: us(l.p50_ns),
            p90_us: us(l.p90_ns),
            p99_us: us(l.p99_ns),
            max_us: us(l.max_ns),
        }
    }
}

/// One bin of the loop delay histogram, [lo, hi).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DelayBin {
    pub lo_us: f64,
    /// null for the last, open bin.
    pub hi_us: Option<f64>,
    pub count: u64,
}

impl DelayBin {
    /// The upper edge; for the open last bin, one bin width above its lower edge.
    pub fn hi_or_one_bin_us(&self) -> f64 {
        self.hi_us.unwrap_or(self.lo_us * 10f64.powf(1.0 / f64::from(proto::delay::BINS_PER_DECADE)))
    }
}

/// The plant side's loop delay over the run (docs/src/model.md, "Loop delay"):
/// percentiles to the histogram's resolution (bins 7.5 % wide), the maximum exact.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LoopDelaySummary {
    /// `sim` (plant-sim in lockstep: the simulated delay) or `monotonic` (measured).
    pub clock: String,
    /// Who measured it: `plant_sim` or `can_bridge`.
    pub measured_by: String,
    pub samples: u64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    /// The non-empty bins.
    pub histogram: Vec<DelayBin>,
}

impl LoopDelaySummary {
    pub fn of(d: &LoopDelay) -> Self {
        let us = |ns: u64| ns as f64 / 1e3;
        let pct = |p: f64| d.histogram.percentile_ns(p).map_or(0.0, |ns| us(ns.min(d.max_ns)));
        LoopDelaySummary {
            clock: match d.header.clock {
                ClockKind::Sim => "sim".into(),
                ClockKind::Monotonic => "monotonic".into(),
            },
            measured_by: match d.header.sender.role {
                Role::PlantSim => "plant_sim".into(),
                Role::CanBridge => "can_bridge".into(),
                other => format!("{other:?}"),
            },
            samples: d.samples,
            p50_us: pct(0.5),
            p90_us: pct(0.9),
            p99_us: pct(0.99),
            max_us: us(d.max_ns),
            histogram: d
                .histogram
                .bins()
                .map(|(lo, hi, count)| DelayBin { lo_us: us(lo), hi_us: (hi != u64::MAX).then(|| us(hi)), count })
                .collect(),
        }
    }

    /// The histogram as CSV (`lo_s,hi_s,count`), the form `[plant.latency] histogram`
    /// reads; the open last bin is written one bin wide.
    pub fn histogram_csv(&self) -> String {
        let mut out = String::from("lo_s,hi_s,count\n");
        for b in &self.histogram {
            let hi_us = b.hi_or_one_bin_us();
            out.push_str(&format!("{},{},{}\n", b.lo_us / 1e6, hi_us / 1e6, b.count));
        }
        out
    }
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct GuardCounts {
    pub denominator_clamped: u64,
    pub projection_active: u64,
    pub fuzzy_input_clamped: u64,
    pub non_finite_output: u64,
    pub non_finite_input: u64,
    pub dt_clamped: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    /// How the run ended: tracked, diverged or incomplete.
    pub verdict: Verdict,
    pub controller: String,
    pub scenario: String,
    /// "lockstep" or "realtime".
    pub clock: String,
    /// "zenoh" (separate processes) or "in-process".
    pub transport: String,
    /// Steps with a state and the command that answered it (the trace's rows).
    pub steps: u64,
    /// Steps the plant integrated, by its final status (a real-time plant goes on
    /// when commands stop: `missing_commands` counts those steps); absent when it
    /// reported none.
    #[serde(default)]
    pub plant_steps: Option<u64>,
    #[serde(deserialize_with = "null_is_nan")]
    pub position_error_at_0_2_s_m: f64,
    /// First time after which the position error stays within [`SETTLE_BAND_M`];
    /// null if it never does.
    pub settle_time_2cm_s: Option<f64>,
    #[serde(deserialize_with = "null_is_nan")]
    pub rms_position_error_m: f64,
    #[serde(deserialize_with = "null_is_nan")]
    pub max_position_error_after_1_s_m: f64,
    pub final_error: FinalError,
    #[serde(deserialize_with = "null_is_nan")]
    pub max_abs_wheel_command_rad_s: f64,
    /// The controller's last estimates; NaN (null) when it reports none.
    #[serde(deserialize_with = "nulls_are_nan")]
    pub beta_hat_final: [f64; 2],
    /// Whether the controller published its telemetry (estimates, gains, s1, s2): a
    /// program of the user's own may not.
    #[serde(default = "reported")]
    pub controller_telemetry: bool,
    pub beta_true: [f64; 2],
    pub guard_steps: GuardCounts,
    pub wall_time_s: f64,
    pub steps_per_second: f64,
    pub command_round_trip: Option<Latency>,
    /// The plant side's loop delay (absent if it reported none).
    pub loop_delay: Option<LoopDelaySummary>,
    pub late_commands: u64,
    pub missing_commands: u64,
    pub rejected_commands: u64,
    pub malformed_messages: u64,
    pub recorder_gaps: Gaps,
    /// States from another plant than the one before them (the controller started
    /// afresh at each): such a run is never `tracked`.
    #[serde(default)]
    pub plant_changes: Vec<PlantChange>,
    /// Who computed the tracking figures and the verdict's errors: always "rig" (the
    /// scenario's reference at each recorded state, docs/src/model.md "Verdict"), never the
    /// controller's telemetry.
    #[serde(default)]
    pub judged_by: String,
    /// Steps whose reference, as the controller reported it, is not the scenario's:
    /// the figures above do not use it.
    #[serde(default)]
    pub reference_mismatch: Option<crate::run::judge::ReferenceMismatch>,
    /// Status and loop-delay reports from another sender than the plant (not taken).
    #[serde(default)]
    pub foreign_reports: u64,
    /// Samples left out of run.mcap: oversized payloads, junk past the per-key cap.
    #[serde(default)]
    pub recording_dropped: u64,
    /// What the recorder received that was no message of the protocol, on any key of
    /// the robot (unknown keys, malformed payloads by key).
    #[serde(default)]
    pub rejected_samples: Rejected,
    /// The controller executable that ran (the same file for `rig sim` and `rig hil`).
    pub controller_binary: Option<String>,
    /// The plant program's command line (`--plant-cmd`); absent when plant-sim (or the
    /// CAN path) was the plant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plant_cmd: Option<String>,
    /// The CAN bus as the bridge saw it (CAN runs; absent in simulation): error
    /// states, restarts and failed writes. A bus-off makes the run incomplete.
    #[serde(default)]
    pub can_bus: Option<CanBusSummary>,
    /// CANopen drives that do not watch the bridge (`heartbeat_consumer = false` in
    /// the bridge config): if can-bridge dies, nothing stops them. Named in the
    /// verdict's reason.
    #[serde(default)]
    pub unwatched_drives: Vec<u8>,
    /// Commands of the controller that came before the state they answer (the plant
    /// ignored them; lockstep simulation), and second commands for a state already
    /// answered: left out of the trace, which holds what the plant applied, and named
    /// in the verdict's reason.
    #[serde(default)]
    pub early_commands: u64,
    #[serde(default)]
    pub duplicate_commands: u64,
    /// Who engaged the e-stop during the run (the rig's guard, an operator), if anyone.
    #[serde(default)]
    pub estop_engaged: Option<String>,
}

/// The CAN bus over a run, from the bridge's last [`BusStatus`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CanBusSummary {
    /// At the end: error_active, error_warning, error_passive or bus_off.
    pub state: String,
    pub error_frames: u64,
    pub error_warnings: u64,
    pub error_passive: u64,
    pub bus_off: u64,
    pub restarts: u64,
    pub tx_failures: u64,
    pub tx_timeouts: u64,
    pub overflows: u64,
}

impl CanBusSummary {
    pub fn of(b: &BusStatus) -> Self {
        let state = match b.state {
            BusState::ErrorActive => "error_active",
            BusState::ErrorWarning => "error_warning",
            BusState::ErrorPassive => "error_passive",
            BusState::BusOff => "bus_off",
        };
        Self {
            state: state.to_owned(),
            error_frames: b.error_frames,
            error_warnings: b.error_warnings,
            error_passive: b.error_passive,
            bus_off: b.bus_off,
            restarts: b.restarts,
            tx_failures: b.tx_failures,
            tx_timeouts: b.tx_timeouts,
            overflows: b.overflows,
        }
    }

    /// What went wrong on the bus, for the verdict's reason (`None` if nothing did).
    pub fn trouble(&self) -> Option<String> {
        let parts: Vec<String> = [
            (self.bus_off, "bus-off"),
            (self.restarts, "controller restart"),
            (self.error_passive, "error passive"),
            (self.tx_failures, "failed write"),
            (self.tx_timeouts, "TX timeout"),
            (self.overflows, "overflow"),
        ]
        .iter()
        .filter(|(n, _)| *n > 0)
        .map(|(n, what)| format!("{n} × {what}"))
        .collect();
        (!parts.is_empty() || self.state != "error_active")
            .then(|| format!("the CAN bus: {} (ended {})", parts.join(", "), self.state))
    }
}

/// Everything about a run that is not in its rows.
pub struct RunInfo<'a> {
    pub controller: &'a str,
    pub scenario: &'a str,
    pub clock: &'a str,
    pub transport: &'a str,
    pub beta_true: [f64; 2],
    pub wall_time_s: f64,
    /// From the first state to the last (the rate of the steps), if known.
    pub states_span_s: Option<f64>,
    pub status: Option<SimStatus>,
    pub loop_delay: Option<&'a LoopDelay>,
    /// The CAN bridge's last bus report (CAN runs).
    pub bus: Option<&'a BusStatus>,
    pub gaps: Gaps,
    pub plant_changes: Vec<PlantChange>,
    pub foreign_reports: u64,
    pub recording_dropped: u64,
    pub rejected_samples: Rejected,
    pub controller_binary: Option<String>,
    pub plant_cmd: Option<String>,
    /// The bounds of the verdict.
    pub safety: Safety,
    /// CANopen drives that do not watch the bridge (RunFacts::unwatched_drives).
    pub unwatched_drives: Vec<u8>,
    /// The controller's commands the plant did not apply: before their state, a
    /// second one for a state; and the recorder's words for them.
    pub early_commands: u64,
    pub duplicate_commands: u64,
    pub unapplied: Option<String>,
    /// Who engaged the e-stop during the run, in words (the recorder's).
    pub estop_engaged: Option<String>,
    /// The rig's own judgment of each row (the scenario's reference at the state's
    /// time, the error against it): the verdict and the tracking figures come from it.
    pub judged: &'a [crate::run::judge::Judged],
    /// Where the controller's reported reference left the scenario's.
    pub reference_mismatch: Option<crate::run::judge::ReferenceMismatch>,
    /// What cut the run short, if anything.
    pub cut_short: Option<String>,
}

/// Computes the summary. `rows` must not be empty.
pub fn summarize(rows: &[Row], info: RunInfo<'_>) -> Summary {
    let last = rows.last().expect("a run has rows");
    let judged = info.judged;
    assert_eq!(judged.len(), rows.len(), "one judgment per row");
    let error_at = |t: f64| {
        judged.iter().min_by(|a, b| (a.t_s - t).abs().total_cmp(&(b.t_s - t).abs())).expect("rows").error.position_m()
    };
    // The last row outside the band (a non-finite error is outside); settled from the
    // row after it.
    let settle_time_2cm_s =
        match judged.iter().rposition(|j| !j.error.position_m().is_finite() || j.error.position_m() >= SETTLE_BAND_M) {
            None => Some(judged[0].t_s),
            Some(i) if i + 1 < judged.len() => Some(judged[i + 1].t_s),
            Some(_) => None,
        };
    let rms = (judged.iter().map(|j| j.error.position_m().powi(2)).sum::<f64>() / judged.len() as f64).sqrt();
    let final_error = judged.last().expect("rows").error;
    let mut guards = GuardCounts::default();
    for r in rows.iter().filter_map(|r| r.telemetry) {
        let g = r.guards;
        let count = |bit: u8, c: &mut u64| *c += u64::from(g & bit != 0);
        count(guard::DENOMINATOR_CLAMPED, &mut guards.denominator_clamped);
        count(guard::PROJECTION_ACTIVE, &mut guards.projection_active);
        count(guard::FUZZY_INPUT_CLAMPED, &mut guards.fuzzy_input_clamped);
        count(guard::NON_FINITE_OUTPUT, &mut guards.non_finite_output);
        count(guard::NON_FINITE_INPUT, &mut guards.non_finite_input);
        count(guard::DT_CLAMPED, &mut guards.dt_clamped);
    }
    let status = info.status;
    let crossing = verdict::first_crossing_judged(&info.safety, rows, judged);
    let steps: Vec<u64> = rows.iter().map(|r| r.state.header.seq).collect();
    let miss = verdict::first_miss(&info.safety, judged, &steps);
    // A bus-off stopped the wheels whatever the controller said: the run is not what
    // the controller did. Any trouble on the bus is named in the verdict.
    let can_bus = info.bus.map(CanBusSummary::of);
    let trouble = can_bus.as_ref().and_then(CanBusSummary::trouble);
    let bus_off = can_bus.as_ref().filter(|b| b.bus_off > 0).and(trouble.clone());
    let mut verdict = Verdict::judge_tracking(crossing, info.cut_short.or(bus_off), miss);
    if let Some(t) = trouble.filter(|t| !verdict.reason.contains(t.as_str())) {
        verdict.reason = format!("{}; {t}", verdict.reason);
    }
    if let Some(u) = &info.unapplied {
        verdict.reason = format!("{}; {u}", verdict.reason);
    }
    if let Some(e) = info.estop_engaged.as_ref().filter(|e| !verdict.reason.contains(e.as_str())) {
        verdict.reason = format!("{}; {e}", verdict.reason);
    }
    if !info.unwatched_drives.is_empty() {
        let nodes: Vec<String> = info.unwatched_drives.iter().map(|n| format!("node {n}")).collect();
        verdict.reason = format!(
            "{}; {} without a heartbeat consumer (heartbeat_consumer = false): nothing stops {} if can-bridge dies",
            verdict.reason,
            nodes.join(" and "),
            if nodes.len() == 1 { "it" } else { "them" }
        );
    }
    Summary {
        verdict,
        can_bus,
        controller: info.controller.to_owned(),
        scenario: info.scenario.to_owned(),
        clock: info.clock.to_owned(),
        transport: info.transport.to_owned(),
        steps: rows.len() as u64,
        plant_steps: status.map(|s| s.steps_done),
        position_error_at_0_2_s_m: error_at(0.2),
        settle_time_2cm_s,
        rms_position_error_m: rms,
        max_position_error_after_1_s_m: judged
            .iter()
            .filter(|j| j.t_s >= 1.0)
            .map(|j| j.error.position_m())
            .fold(0.0, f64::max),
        final_error: FinalError {
            x_e_m: final_error.x_e_m,
            y_e_m: final_error.y_e_m,
            theta_e_rad: final_error.theta_e_rad,
        },
        judged_by: "rig".to_owned(),
        reference_mismatch: info.reference_mismatch,
        max_abs_wheel_command_rad_s: rows
            .iter()
            .map(|r| r.command.right_rad_s.abs().max(r.command.left_rad_s.abs()))
            .fold(0.0, f64::max),
        beta_hat_final: last.telemetry.map_or([f64::NAN; 2], |t| [t.beta1_hat, t.beta2_hat]),
        controller_telemetry: rows.iter().any(|r| r.telemetry.is_some()),
        beta_true: info.beta_true,
        guard_steps: guards,
        wall_time_s: info.wall_time_s,
        // Over the run's own time: the processes' start-up is no step.
        steps_per_second: match info.states_span_s {
            Some(span) if rows.len() > 1 => (rows.len() - 1) as f64 / span,
            _ => rows.len() as f64 / info.wall_time_s.max(1e-9),
        },
        command_round_trip: status.filter(|s| s.latency.samples > 0).map(|s| s.latency.into()),
        loop_delay: info.loop_delay.filter(|d| d.samples > 0).map(LoopDelaySummary::of),
        late_commands: status.map_or(0, |s| s.late_commands),
        missing_commands: status.map_or(0, |s| s.missing_commands),
        rejected_commands: status.map_or(0, |s| s.rejected_commands),
        malformed_messages: status.map_or(0, |s| s.malformed_messages),
        recorder_gaps: info.gaps,
        plant_changes: info.plant_changes,
        foreign_reports: info.foreign_reports,
        recording_dropped: info.recording_dropped,
        rejected_samples: info.rejected_samples,
        controller_binary: info.controller_binary,
        plant_cmd: info.plant_cmd,
        unwatched_drives: info.unwatched_drives,
        early_commands: info.early_commands,
        duplicate_commands: info.duplicate_commands,
        estop_engaged: info.estop_engaged,
    }
}

fn opt_s(v: Option<f64>) -> String {
    v.map_or_else(|| "never".to_owned(), |t| format!("{t:.3} s"))
}

use rig_node::fixed;

/// The lines printed for one or more runs, side by side.
pub fn table(summaries: &[&Summary]) -> String {
    let mut lines: Vec<(String, Vec<String>)> = Vec::new();
    let mut row = |name: &str, f: &dyn Fn(&Summary) -> String| {
        lines.push((name.to_owned(), summaries.iter().map(|s| f(s)).collect()))
    };
    row("controller", &|s| s.controller.clone());
    row("verdict", &|s| s.verdict.outcome.name().to_owned());
    row("run", &|s| format!("{}, {}", s.clock, s.transport));
    row("position error at 0.2 s", &|s| format!("{} m", fixed(s.position_error_at_0_2_s_m, 4)));
    row("settled within 2 cm", &|s| opt_s(s.settle_time_2cm_s));
    row("RMS position error", &|s| format!("{} m", fixed(s.rms_position_error_m, 4)));
    row("final (x_e, y_e, θ_e)", &|s| {
        format!("{:.1e} m, {:.1e} m, {:.1e} rad", s.final_error.x_e_m, s.final_error.y_e_m, s.final_error.theta_e_rad)
    });
    row("estimates β1, β2 (true)", &|s| {
        let b = |v: f64| fixed(v, 2);
        if !s.controller_telemetry {
            return format!("not reported ({}, {})", b(s.beta_true[0]), b(s.beta_true[1]));
        }
        format!(
            "{} ({}), {} ({})",
            b(s.beta_hat_final[0]),
            b(s.beta_true[0]),
            b(s.beta_hat_final[1]),
            b(s.beta_true[1])
        )
    });
    row("max |wheel command|", &|s| format!("{} rad/s", fixed(s.max_abs_wheel_command_rad_s, 1)));
    row("steps per second", &|s| format!("{} ({} steps)", fixed(s.steps_per_second, 0), s.steps));
    row("command round trip p50/p90/p99", &|s| match &s.command_round_trip {
        Some(l) => format!("{:.0}/{:.0}/{:.0} µs", l.p50_us, l.p90_us, l.p99_us),
        None => "n/a".to_owned(),
    });
    row("loop delay p50/p90/p99/max", &|s| match &s.loop_delay {
        Some(d) => format!(
            "{:.0}/{:.0}/{:.0}/{:.0} µs ({}, {} clock)",
            d.p50_us, d.p90_us, d.p99_us, d.max_us, d.measured_by, d.clock
        ),
        None => "n/a".to_owned(),
    });
    row("late/missing/rejected commands", &|s| {
        format!("{}/{}/{}", s.late_commands, s.missing_commands, s.rejected_commands)
    });
    let name_w = lines.iter().map(|(n, _)| n.chars().count()).max().unwrap_or(0);
    let col_w: Vec<usize> =
        (0..summaries.len()).map(|i| lines.iter().map(|(_, v)| v[i].chars().count()).max().unwrap_or(0)).collect();
    let mut out = String::new();
    for (name, values) in &lines {
        let mut line = format!("{name:<name_w$}");
        for (v, w) in values.iter().zip(&col_w) {
            let pad = w - v.chars().count();
            line.push_str("   ");
            line.push_str(v);
            line.push_str(&" ".repeat(pad));
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}
