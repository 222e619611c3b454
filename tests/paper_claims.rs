//! Closed-loop checks of the paper's claims (section 4, docs/src/model.md) on the paper
//! scenario, stepped in process with the same cores the binaries run.

mod common;

use proto::ControllerKind;
use rig::run::in_process;
use rig::run::summary::{summarize, RunInfo, Summary};
use rig::run::trace::{to_csv, Row};

fn run(kind: ControllerKind) -> (Vec<Row>, Summary) {
    run_with_bus(kind, None)
}

/// The run, as if a CAN bridge had reported `bus` about it.
fn run_with_bus(kind: ControllerKind, bus: Option<proto::BusStatus>) -> (Vec<Row>, Summary) {
    let rec = in_process(&common::paper_scenario(), kind, None).expect("paper scenario runs");
    let (rows, gaps) = rec.rows();
    assert_eq!(rows.len(), 5000, "5 s at 1 kHz");
    let stamps = controller::TimeBase::Stamp;
    let (judged, reference_mismatch) =
        rig::run::judge::judge_rows(&common::paper_scenario(), kind, stamps, None, &rows).expect("the paper scenario");
    let s = summarize(
        &rows,
        RunInfo {
            controller: "",
            scenario: "",
            clock: "lockstep",
            transport: "in-process",
            beta_true: [1.0 / 0.15, 0.75 / 0.15],
            wall_time_s: 1.0,
            states_span_s: None,
            judged: &judged,
            reference_mismatch,
            status: rec.status,
            loop_delay: rec.loop_delay.as_ref(),
            bus: bus.as_ref().or(rec.bus.as_ref()),
            gaps,
            plant_changes: rec.plant_changes.clone(),
            foreign_reports: rec.foreign_reports,
            recording_dropped: 0,
            rejected_samples: Default::default(),
            controller_binary: None,
            plant_cmd: None,
            safety: params::scenario::Safety::DEFAULT,
            unwatched_drives: Vec::new(),
            early_commands: 0,
            duplicate_commands: 0,
            unapplied: None,
            estop_engaged: None,
            cut_short: None,
        },
    );
    (rows, s)
}

#[test]
fn every_controller_tracks_the_paper_scenario_within_the_default_safety_bounds() {
    for kind in ControllerKind::ALL {
        let (_, s) = run(kind);
        assert_eq!(s.verdict.outcome, rig::run::verdict::Outcome::Tracked, "{kind}: {}", s.verdict.reason);
    }
}

/// A bus-off stopped the wheels, whatever the run's rows say: the run is incomplete,
/// and says why. An error-passive bus leaves a tracked run tracked, and is named.
#[test]
fn a_bus_off_makes_a_run_incomplete_and_any_trouble_on_the_bus_is_named_in_the_verdict() {
    use proto::{BusState, BusStatus, ClockKind, Header, Role, SenderId};
    let header = Header {
        seq: 9,
        stamp_ns: 0,
        clock: ClockKind::Monotonic,
        sender: SenderId { role: Role::CanBridge, instance: 1 },
    };
    let clean = BusStatus::clean(header);
    let (_, s) = run_with_bus(ControllerKind::Kanayama, Some(clean));
    assert_eq!(s.verdict.outcome, rig::run::verdict::Outcome::Tracked, "{}", s.verdict.reason);
    assert!(!s.verdict.reason.contains("CAN"), "{}", s.verdict.reason);
    assert_eq!(s.can_bus.as_ref().map(|b| b.bus_off), Some(0));

    let passive = BusStatus { error_frames: 2, error_passive: 1, state: BusState::ErrorPassive, ..clean };
    let (_, s) = run_with_bus(ControllerKind::Kanayama, Some(passive));
    assert_eq!(s.verdict.outcome, rig::run::verdict::Outcome::Tracked);
    assert!(s.verdict.reason.contains("the CAN bus: 1 × error passive (ended error_passive)"), "{}", s.verdict.reason);

    let off = BusStatus { error_frames: 3, bus_off: 1, restarts: 1, tx_failures: 4, ..clean };
    let (_, s) = run_with_bus(ControllerKind::Kanayama, Some(off));
    assert_eq!(s.verdict.outcome, rig::run::verdict::Outcome::Incomplete);
    assert!(s.verdict.reason.contains("1 × bus-off, 1 × controller restart, 4 × failed write"), "{}", s.verdict.reason);
    let b = s.can_bus.unwrap();
    assert_eq!((b.bus_off, b.restarts, b.tx_failures, b.state.as_str()), (1, 1, 4, "error_active"));
}

#[test]
fn fuzzy_gains_bring_the_position_error_near_zero_within_0_2_s() {
    let (_, fuzzy) = run(ControllerKind::Fuzzy);
    assert!(fuzzy.position_error_at_0_2_s_m < 0.02, "fuzzy error at 0.2 s: {} m", fuzzy.position_error_at_0_2_s_m);
}

#[test]
fn conventional_gains_are_clearly_slower() {
    let (_, fuzzy) = run(ControllerKind::Fuzzy);
    let (_, conv) = run(ControllerKind::Conventional);
    assert!(
        conv.position_error_at_0_2_s_m > 5.0 * fuzzy.position_error_at_0_2_s_m,
        "at 0.2 s: conventional {} m, fuzzy {} m",
        conv.position_error_at_0_2_s_m,
        fuzzy.position_error_at_0_2_s_m
    );
    assert!(
        conv.rms_position_error_m > 1.5 * fuzzy.rms_position_error_m,
        "RMS: conventional {}, fuzzy {}",
        conv.rms_position_error_m,
        fuzzy.rms_position_error_m
    );
    let (f, c) = (fuzzy.settle_time_2cm_s.expect("fuzzy settles"), conv.settle_time_2cm_s.unwrap_or(f64::INFINITY));
    assert!(c > 2.0 * f, "settling within 2 cm: conventional {c} s, fuzzy {f} s");
}

#[test]
fn the_path_follows_the_circle_and_the_estimates_stay_bounded() {
    for kind in [ControllerKind::Fuzzy, ControllerKind::Conventional] {
        let (rows, s) = run(kind);
        assert!(
            s.max_position_error_after_1_s_m < 0.05,
            "{kind:?}: error after 1 s up to {} m",
            s.max_position_error_after_1_s_m
        );
        for r in &rows {
            let t = r.telemetry.as_ref().expect("a built-in law reports its telemetry");
            assert!(
                t.beta1_hat.is_finite() && t.beta2_hat.is_finite(),
                "{kind:?}: estimate not finite at t = {}",
                t.t_s
            );
            assert!(
                t.beta1_hat.abs() < 50.0 && t.beta2_hat.abs() < 50.0,
                "{kind:?}: estimates unbounded at t = {}: {} {}",
                t.t_s,
                t.beta1_hat,
                t.beta2_hat
            );
        }
        // β̂1 settles near 1/r (it is excited by the large initial x_e); β̂2 stays
        // positive and below R/r: the projection keeps it above λ once it passed it.
        let last = rows.last().unwrap().telemetry.unwrap();
        assert!((last.beta1_hat - 1.0 / 0.15).abs() < 1.0, "{kind:?}: β̂1 = {}", last.beta1_hat);
        assert!(last.beta2_hat > 1.0 && last.beta2_hat < 0.75 / 0.15, "{kind:?}: β̂2 = {}", last.beta2_hat);
        // The wheel speeds settle to a bounded state: over the last second, within
        // 5 % of their mean.
        let tail: Vec<f64> = rows[4000..].iter().map(|r| r.command.right_rad_s).collect();
        let mean = tail.iter().sum::<f64>() / tail.len() as f64;
        assert!(tail.iter().all(|w| (w - mean).abs() < 0.05 * mean.abs()), "{kind:?}: ω1 not settled around {mean}");
    }
}

#[test]
fn kanayama_baseline_converges_with_known_geometry() {
    let (_, s) = run(ControllerKind::Kanayama);
    assert!(s.final_error.x_e_m.hypot(s.final_error.y_e_m) < 1e-3, "Kanayama final error {:?}", s.final_error);
}

#[test]
fn trace_starts_as_scenario_md_says_and_two_runs_give_the_same_bytes() {
    let (a, _) = run(ControllerKind::Fuzzy);
    let (b, _) = run(ControllerKind::Fuzzy);
    let (ta, tb) = (to_csv(&a), to_csv(&b));
    assert_eq!(ta, tb, "two in-process runs differ");
    // Row 0: t = 0, p_e = (1, 0, 0), β̂ = (0, 0).
    let row0: Vec<f64> = ta.lines().nth(1).unwrap().split(',').map(|v| v.parse().unwrap()).collect();
    assert_eq!(row0[0], 0.0);
    for (got, want) in [(row0[7], 1.0), (row0[8], 0.0), (row0[9], 0.0)] {
        assert!((got - want).abs() < 1e-12, "p_e(0) component {got}, want {want}");
    }
    assert_eq!((row0[16], row0[17]), (0.0, 0.0));
    let t = common::column(&ta, "t");
    assert!((t[4999] - 4.999).abs() < 1e-12);
}

#[test]
fn a_figure_eight_with_varying_speeds_is_tracked_by_every_law() {
    let scenario = common::repo().join("deploy/scenarios/figure-eight.toml");
    for kind in [ControllerKind::Fuzzy, ControllerKind::Conventional, ControllerKind::Kanayama] {
        let rec = in_process(&scenario, kind, None).expect("figure-eight scenario runs");
        let (rows, _) = rec.rows();
        assert_eq!(rows.len(), 20_000, "one 20 s lap at 1 kHz");
        // v̇_r ≠ 0 here: the term ξ_v v̇_r of (13) is exercised.
        assert!(rows.iter().any(|r| r.reference.unwrap().v_dot_m_s2.abs() > 0.1));
        let late: Vec<f64> = rows
            .iter()
            .filter(|r| r.t_s() > 12.0)
            .map(|r| r.telemetry.map_or(f64::NAN, |t| t.x_e_m.hypot(t.y_e_m)))
            .collect();
        let worst = late.iter().cloned().fold(0.0, f64::max);
        assert!(worst < 0.02, "{kind:?}: position error up to {worst} m in the last 8 s of the lap");
    }
}

/// docs/src/model.md, "Defuzzification": the exact centroid (the default) and
/// scikit-fuzzy's sampled one drive the robot along the same path on the paper
/// scenario, within 1 mm and 0.001 rad at every step.
#[test]
fn the_exact_and_the_sampled_centroid_give_the_same_paper_trace() {
    let dir = common::scratch("centroid-engines");
    let exact = in_process(&common::paper_scenario(), ControllerKind::Fuzzy, None).unwrap();
    let sampled_file = dir.join("sampled.toml");
    let text = rig::batch::sweep::derived_scenario(&common::paper_scenario(), |t| {
        rig::batch::sweep::set(t, "controller.fuzzy", "centroid", "sampled".into())
    })
    .unwrap();
    std::fs::write(&sampled_file, text).unwrap();
    let sampled = in_process(&sampled_file, ControllerKind::Fuzzy, None).unwrap();
    let ((a, _), (b, _)) = (exact.rows(), sampled.rows());
    assert_eq!(a.len(), 5000);
    assert_eq!(b.len(), 5000);
    let (mut worst_m, mut worst_rad, mut gains_differ) = (0.0f64, 0.0f64, 0);
    for (x, y) in a.iter().zip(&b) {
        let (p, q) = (x.state.pose, y.state.pose);
        worst_m = worst_m.max((p.x_m - q.x_m).hypot(p.y_m - q.y_m));
        worst_rad = worst_rad.max((p.theta_rad - q.theta_rad).abs());
        gains_differ += usize::from(x.telemetry.unwrap().k11 != y.telemetry.unwrap().k11);
    }
    println!("largest difference {:.3e} m, {:.3e} rad; gains differ in {gains_differ} steps", worst_m, worst_rad);
    // The sampled engine really ran: its gains are not the exact ones.
    assert!(gains_differ > 0, "the sampled engine was not selected");
    assert!(worst_m <= 1e-3, "positions differ by {worst_m} m");
    assert!(worst_rad <= 1e-3, "headings differ by {worst_rad} rad");
}
