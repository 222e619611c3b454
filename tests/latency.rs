//! Actuation delay and its compensation, in process on the paper scenario with fuzzy
//! gains: without compensation the delay makes the loop diverge; with the predictor of
//! `[controller.latency]` it tracks; with a zero horizon the predictor changes nothing.

mod common;

use common::*;
use proto::ControllerKind;
use rig::run::trace::Row;

/// The paper scenario at `period_s`, with `extra` TOML appended, run in process.
fn run(name: &str, kind: ControllerKind, period_s: &str, extra: &str) -> Vec<Row> {
    let dir = scratch(&format!("latency-{name}"));
    let scenario = scenario_with(&dir, &[("control_period_s", period_s)]);
    let text = std::fs::read_to_string(&scenario).unwrap() + extra;
    std::fs::write(&scenario, text).unwrap();
    let rec = rig::run::in_process(&scenario, kind, None).expect("the scenario runs");
    let (rows, gaps) = rec.rows();
    assert_eq!(gaps.unanswered_states, 0);
    rows
}

fn summary(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

fn delay(s: f64) -> String {
    format!("\n[plant.latency]\nactuation_delay_s = {s}\n")
}

fn horizon(s: f64) -> String {
    format!("\n[controller.latency]\nmode = \"fixed\"\nhorizon_s = {s}\n")
}

/// The largest distance of P from where the reference is at the same time, over the
/// last second. The reference comes from `undelayed` (the same scenario without delay
/// or prediction), so a prediction cannot hide an error in its own bookkeeping.
fn last_second_error_m(rows: &[Row], undelayed: &[Row]) -> f64 {
    assert_eq!(rows.len(), undelayed.len());
    let end = rows.last().unwrap().t_s();
    rows.iter()
        .zip(undelayed)
        .filter(|(r, _)| r.t_s() >= end - 1.0)
        .map(|(r, u)| {
            assert_eq!(r.t_s(), u.t_s());
            let (p, q) = (r.state.pose, u.reference.expect("a reference").pose);
            let e = (p.x_m - q.x_m).hypot(p.y_m - q.y_m);
            if e.is_finite() {
                e
            } else {
                f64::INFINITY
            }
        })
        .fold(0.0, f64::max)
}

#[test]
fn at_100_hz_a_20_ms_delay_diverges_uncompensated_and_tracks_within_3_cm_compensated() {
    let undelayed = run("100hz", ControllerKind::Fuzzy, "0.01", "");
    let off = run("100hz-off", ControllerKind::Fuzzy, "0.01", &delay(0.02));
    let err_off = last_second_error_m(&off, &undelayed);
    assert!(err_off > 1.0, "uncompensated error over the last second: {err_off} m");
    let on = run("100hz-on", ControllerKind::Fuzzy, "0.01", &(delay(0.02) + &horizon(0.02)));
    let err_on = last_second_error_m(&on, &undelayed);
    println!("100 Hz, 20 ms: error over the last second {err_off:.3e} m uncompensated, {err_on:.4} m compensated");
    assert!(err_on < 0.03, "compensated error over the last second: {err_on} m");
}

#[test]
fn at_1_khz_a_100_ms_delay_compensated_tracks_within_4_cm() {
    let undelayed = run("1khz", ControllerKind::Fuzzy, "0.001", "");
    let on = run("1khz-on", ControllerKind::Fuzzy, "0.001", &(delay(0.1) + &horizon(0.1)));
    let err_on = last_second_error_m(&on, &undelayed);
    println!("1 kHz, 100 ms: error over the last second {err_on:.4} m compensated");
    assert!(err_on < 0.04, "compensated error over the last second: {err_on} m");
}

#[test]
fn with_a_zero_horizon_the_compensated_controller_gives_the_uncompensated_trace_exactly() {
    for (i, kind) in ControllerKind::ALL.into_iter().enumerate() {
        for (j, d) in [0.0, 0.007, 0.03].into_iter().enumerate() {
            let plain = run(&format!("zero-{i}-{j}-off"), kind, "0.01", &delay(d));
            let zero = run(&format!("zero-{i}-{j}-on"), kind, "0.01", &(delay(d) + &horizon(0.0)));
            assert!(rig::run::trace::to_csv(&plain) == rig::run::trace::to_csv(&zero), "{kind}, delay {d} s");
        }
    }
}

/// The paper scenario at 100 Hz, with the tolerances of the shipped 50 Hz scenario
/// (paper-hil.toml): the 1 kHz ones are twice what the laws achieve at 1 kHz.
const HUNDRED_HZ: &[(&str, &str)] =
    &[("control_period_s", "0.01"), ("position_tolerance_m", "0.08"), ("heading_tolerance_rad", "0.04")];

/// `rig sim --in-process` of the paper scenario at 100 Hz with `extra`: its exit code
/// and summary.json.
fn rig_sim(name: &str, extra: &str) -> (Option<i32>, serde_json::Value) {
    let dir = scratch(&format!("latency-cli-{name}"));
    let scenario = scenario_with(&dir, HUNDRED_HZ);
    let text = std::fs::read_to_string(&scenario).unwrap() + extra;
    std::fs::write(&scenario, text).unwrap();
    let out = dir.join("run");
    let status = rig()
        .args(["sim", "--in-process", "--controller", "fuzzy", "--scenario"])
        .arg(&scenario)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap()
        .status;
    let summary = std::fs::read_to_string(out.join("summary.json")).expect("a diverged run still writes its summary");
    (status.code(), serde_json::from_str(&summary).unwrap())
}

#[test]
fn an_uncompensated_delayed_run_ends_diverged_with_a_non_zero_exit_and_a_compensated_one_tracked() {
    let (code, s) = rig_sim("off", &delay(0.02));
    assert_eq!(code, Some(i32::from(rig::run::verdict::EXIT_DIVERGED)), "{s:#}");
    let v = &s["verdict"];
    assert_eq!(v["outcome"], "diverged", "{v:#}");
    let bound = v["crossing"]["bound"].as_str().unwrap();
    assert!(["safety.max_position_error_m", "safety.max_wheel_speed_rad_s", "finite"].contains(&bound), "{v:#}");
    let t = v["crossing"]["t_s"].as_f64().unwrap();
    assert!(t > 0.0 && t < 5.0, "crossed at {t} s");
    let (code, s) = rig_sim("on", &(delay(0.02) + &horizon(0.02)));
    assert_eq!(code, Some(0), "{s:#}");
    assert_eq!(s["verdict"]["outcome"], "tracked", "{s:#}");
}

#[test]
fn the_delay_table_marks_the_uncompensated_divergence_and_the_compensated_tracking() {
    let dir = scratch("latency-sweep");
    let stdout = run_ok(rig().args(["sweep-delay", "--rates-hz", "100", "--delays-ms", "0,20", "--out"]).arg(&dir));
    let row = |d: &str| stdout.lines().find(|l| l.starts_with(&format!("| {d} ms |"))).unwrap().to_owned();
    let cells = |d: &str| {
        row(d).split('|').map(str::trim).filter(|c| !c.is_empty()).skip(1).map(String::from).collect::<Vec<_>>()
    };
    assert_eq!(cells("20")[0], "diverged", "{stdout}");
    let compensated: f64 = cells("20")[1].trim_end_matches(" cm").parse().unwrap();
    assert!(compensated < 3.0, "{stdout}");
    assert_eq!(cells("0")[0], cells("0")[1], "no delay: compensation changes nothing\n{stdout}");
    assert_eq!(
        std::fs::read_to_string(dir.join("table.md")).unwrap(),
        stdout.lines().take_while(|l| !l.starts_with("wrote")).map(|l| format!("{l}\n")).collect::<String>()
    );
}

#[test]
fn the_readme_delay_table_is_what_rig_sweep_delay_prints() {
    let dir = scratch("latency-sweep-readme");
    let stdout = run_ok(rig().arg("sweep-delay").arg("--out").arg(&dir));
    let table = |text: &str| text.lines().filter(|l| l.starts_with("| ")).map(str::to_owned).collect::<Vec<_>>();
    let readme = std::fs::read_to_string(repo().join("docs/src/timing.md")).unwrap();
    let printed = table(&stdout);
    assert_eq!(printed.len(), 12, "{stdout}");
    let from_readme: Vec<String> =
        table(&readme).into_iter().filter(|l| l.starts_with("| delay") || l.contains(" ms |")).collect();
    assert_eq!(from_readme, printed, "docs/src/timing.md's delay table differs from `rig sweep-delay`");
}

#[test]
fn latency_from_a_run_simulates_the_delay_it_measured() {
    let dir = scratch("latency-from");
    let scenario = scenario_with(&dir, HUNDRED_HZ);
    let text = std::fs::read_to_string(&scenario).unwrap() + &delay(0.02) + &horizon(0.02);
    std::fs::write(&scenario, text).unwrap();
    let (a, b) = (dir.join("measured"), dir.join("reproduced"));
    let sim = |out: &std::path::Path, extra: &[&std::ffi::OsStr]| {
        run_ok(
            rig()
                .args(["sim", "--in-process", "--controller", "fuzzy", "--scenario"])
                .arg(&scenario)
                .args(extra)
                .arg("--out")
                .arg(out),
        )
    };
    sim(&a, &[]);
    let csv = std::fs::read_to_string(a.join("loop_delay.csv")).unwrap();
    assert!(csv.starts_with("lo_s,hi_s,count\n"), "{csv}");
    sim(&b, &["--latency-from".as_ref(), a.as_os_str()]);
    let written = std::fs::read_to_string(b.join("scenario.toml")).unwrap();
    assert!(written.contains("loop_delay.csv"), "{written}");
    let (sa, sb) = (summary(&a), summary(&b));
    let p50 = |s: &serde_json::Value| s["loop_delay"]["p50_us"].as_f64().unwrap();
    assert!((p50(&sb) / p50(&sa) - 1.0).abs() < 0.08, "p50 {} µs measured, {} µs reproduced", p50(&sa), p50(&sb));
    assert_eq!(sb["verdict"]["outcome"], "tracked", "{sb:#}");
    let rms = |s: &serde_json::Value| s["rms_position_error_m"].as_f64().unwrap();
    assert!((rms(&sa) - rms(&sb)).abs() < 0.01, "RMS {} m measured, {} m reproduced", rms(&sa), rms(&sb));
    // A directory without a measured delay is refused, naming the file.
    let out = rig()
        .args(["sim", "--in-process", "--controller", "fuzzy", "--latency-from"])
        .arg(&dir)
        .arg("--out")
        .arg(dir.join("x"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("loop_delay.csv"));
}

#[test]
fn a_real_time_run_with_a_measured_horizon_replays_bit_for_bit() {
    let dir = scratch("latency-measured-replay");
    let scenario = scenario_with(&dir, &[("control_period_s", "0.01"), ("duration_s", "1.0")]);
    let measured = "\n[controller.latency]\nmode = \"measured\"\npercentile = 90\nhorizon_s = 0.005\n";
    let text = std::fs::read_to_string(&scenario).unwrap() + &delay(0.02) + measured;
    std::fs::write(&scenario, text).unwrap();
    let out = dir.join("run");
    let o = rig()
        .args(["sim", "--realtime", "--controller", "kanayama", "--scenario"])
        .arg(&scenario)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(out.join("run.mcap").is_file(), "{}", String::from_utf8_lossy(&o.stderr));
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    assert!(!trace.is_empty());
    // The horizon did follow the plant's loop delay during the run.
    let log = std::fs::read_to_string(out.join("controller.log")).unwrap();
    let updates = log.split("horizon_updates=").nth(1).and_then(|s| s.split_whitespace().next()).unwrap_or("0");
    assert!(updates.parse::<u64>().unwrap() > 0, "the controller never took a measured horizon:\n{log}");
    let replay = run_ok(rig().arg("replay").arg(out.join("run.mcap")));
    assert!(replay.contains("commands identical"), "{replay}");
}
