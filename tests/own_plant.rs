//! A plant of the user's own in plant-sim's place (`--plant-cmd`): the plant written
//! from proto/WIRE.md alone (tests/plants/minimal_plant.py) against plant-sim for each
//! built-in law, and each way a plant can misbehave, with the verdict and exit status
//! docs/src/plant.md gives for it.

mod common;

use common::*;
use std::path::Path;
use std::process::Output;
use std::time::{Duration, Instant};

fn plant_cmd(mode: &str) -> String {
    format!("{} {} {mode}", python_with_mcap().display(), repo().join("tests/plants/minimal_plant.py").display())
}

/// `rig sim --controller KIND` into `out`, with `--plant-cmd LINE` if given.
fn sim(kind: &str, plant: Option<&str>, out: &Path, robot: &str) -> Output {
    let mut c = rig();
    c.args(["sim", "--controller", kind, "--robot", robot, "--out"]).arg(out);
    if let Some(line) = plant {
        c.args(["--plant-cmd", line]);
    }
    c.output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// A column of a trace, each field's bits (an empty field is `None`).
fn column_bits(trace: &str, name: &str) -> Vec<Option<u64>> {
    let mut lines = trace.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let i = header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"));
    lines
        .map(|l| l.split(',').nth(i).unwrap())
        .map(|v| (!v.is_empty()).then(|| v.parse::<f64>().unwrap().to_bits()))
        .collect()
}

/// The processes whose command line holds `needle` and this repository's path.
fn running(needle: &str) -> Vec<String> {
    std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter_map(|e| std::fs::read(e.path().join("cmdline")).ok())
        .map(|c| String::from_utf8_lossy(&c).replace('\0', " "))
        .filter(|c| c.contains(needle) && c.contains(&*repo().to_string_lossy()))
        .collect()
}

/// Nothing of the plant program in `mode` is left running, within a few seconds of the
/// run's end (the SIGKILL takes effect within moments, not necessarily at once).
fn nothing_left_of(mode: &str) {
    let needle = format!("minimal_plant.py {mode}");
    let until = Instant::now() + Duration::from_secs(5);
    while !running(&needle).is_empty() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(running(&needle).is_empty(), "left running: {:?}", running(&needle));
}

/// The columns a plant decides and the law's answers to them, which must be bit for bit
/// plant-sim's: the program integrates the same model with the same IEEE operations in
/// the same order, and the C library's sin and cos that Rust's f64 methods call; no
/// bound is needed, so none is allowed.
const PLANT_COLUMNS: [&str; 11] = ["t", "x", "y", "theta", "omega_1", "omega_2", "x_e", "y_e", "theta_e", "s1", "k11"];

fn same_trace_bits(what: &str, mine: &Path, theirs: &Path) {
    let read = |d: &Path| std::fs::read_to_string(d.join("trace.csv")).unwrap();
    let (a, b) = (read(mine), read(theirs));
    for col in PLANT_COLUMNS {
        let (p, q) = (column_bits(&a, col), column_bits(&b, col));
        assert_eq!(p.len(), 5000, "{what}: {col}");
        assert!(p.iter().all(Option::is_some), "{what}: {col} has empty fields");
        assert_eq!(p, q, "{what}: column {col} differs from plant-sim's");
    }
}

fn sdk_plant_cmd(example: &str) -> String {
    format!("{} {}", python_with_mcap().display(), repo().join("python/examples").join(example).display())
}

#[test]
fn a_plant_written_from_the_wire_page_and_the_sdks_unicycle_give_plant_sims_trace_bit_for_bit() {
    let dir = scratch("own-plant");
    let (minimal, unicycle) = (plant_cmd("track"), sdk_plant_cmd("unicycle_plant.py"));
    for kind in ["fuzzy", "conventional", "kanayama"] {
        let theirs = dir.join(format!("{kind}-plant-sim"));
        let o = sim(kind, None, &theirs, &format!("op-{kind}-sim"));
        assert!(o.status.success(), "{kind} through plant-sim: {}", stderr(&o));
        assert!(summary(&theirs)["plant_cmd"].is_null(), "plant-sim's run names no plant program");
        // The plant written from proto/WIRE.md alone with the paper's law; the SDK's
        // example with each.
        let programs: &[(&str, &str)] = if kind == "fuzzy" {
            &[("minimal", &minimal), ("unicycle", &unicycle)]
        } else {
            &[("unicycle", &unicycle)]
        };
        for (name, line) in programs {
            let mine = dir.join(format!("{kind}-{name}"));
            let o = sim(kind, Some(line), &mine, &format!("op-{kind}-{name}"));
            assert!(o.status.success(), "{kind} through {name}: {}", stderr(&o));
            same_trace_bits(&format!("{kind} through {name}"), &mine, &theirs);
            let s = summary(&mine);
            assert_eq!(s["verdict"]["outcome"], "tracked", "{kind} through {name}: {s:#}");
            assert_eq!(s["plant_cmd"], *line, "{kind}: the summary names the plant");
            // The program's output is the run's plant log.
            let log = std::fs::read_to_string(mine.join("plant.log")).unwrap();
            let said =
                if *name == "minimal" { "minimal plant: 5000 steps of 5000" } else { "stopped after 5000 of 5000" };
            assert!(log.contains(said), "{kind} through {name}: {log}");
        }
    }
}

#[test]
fn the_sdks_unicycle_follows_plant_sims_wheel_limit_and_motor_lag_bit_for_bit() {
    let dir = scratch("own-plant-lag");
    // The paper scenario with a 30 rad/s limit and a 50 ms lag on each wheel.
    let paper = std::fs::read_to_string(repo().join("deploy/scenarios/paper.toml")).unwrap();
    let table = repo().join("deploy/fuzzy/table1.toml").display().to_string();
    let text = paper
        .replace("wheel_speed_limit_rad_s = inf", "wheel_speed_limit_rad_s = 30.0")
        .replace("motor_time_constant_s = 0.0 ", "motor_time_constant_s = 0.05 ")
        .replace("\"../fuzzy/table1.toml\"", &format!("{table:?}"));
    assert!(text.contains("= 30.0") && text.contains("= 0.05 ") && !text.contains("../fuzzy"), "{text}");
    let scenario = dir.join("lag.toml");
    std::fs::write(&scenario, text).unwrap();
    let run = |plant: Option<&str>, out: &Path| {
        let mut c = rig();
        c.args(["sim", "--controller", "conventional", "--robot", "op-lag", "--scenario"]).arg(&scenario);
        c.arg("--out").arg(out);
        if let Some(line) = plant {
            c.args(["--plant-cmd", line]);
        }
        c.output().unwrap()
    };
    let (mine, theirs) = (dir.join("unicycle"), dir.join("plant-sim"));
    let (a, b) = (run(Some(&sdk_plant_cmd("unicycle_plant.py")), &mine), run(None, &theirs));
    // Whatever the verdict of a limited, lagging robot, it is the same for both.
    assert_eq!(a.status.code(), b.status.code(), "{}\n{}", stderr(&a), stderr(&b));
    same_trace_bits("the lagging, limited robot", &mine, &theirs);
    let trace = std::fs::read_to_string(mine.join("trace.csv")).unwrap();
    let w: Vec<f64> = column_bits(&trace, "omega_1").into_iter().map(|b| f64::from_bits(b.unwrap())).collect();
    // The trace's wheel speeds are the commands: the law asked for more than the
    // limit, which both plants clamped alike.
    assert!(w.iter().any(|w| w.abs() > 30.0), "no command past the limit: the limit was never tried");
}

#[test]
fn a_plant_that_never_declares_itself_stops_or_crashes_makes_the_run_incomplete_and_leaves_nothing() {
    let dir = scratch("own-plant-bad");
    let cases = [
        ("silent", "no liveliness token rig/v3/opb-silent/alive/plant"),
        ("stop", "no state"),
        ("crash", "plant failed during the run (exit status: 3)"),
    ];
    let runs: Vec<_> = cases
        .iter()
        .map(|(mode, _)| {
            let (line, out, robot) = (plant_cmd(&format!("{mode} 200")), dir.join(mode), format!("opb-{mode}"));
            std::thread::spawn(move || sim("kanayama", Some(&line), &out, &robot))
        })
        .collect();
    for ((mode, said), run) in cases.iter().zip(runs) {
        let o = run.join().unwrap();
        assert_eq!(o.status.code(), Some(4), "{mode}: incomplete is exit status 4: {}", stderr(&o));
        assert!(stderr(&o).contains(said), "{mode}: {said:?} not in:\n{}", stderr(&o));
        if *mode != "silent" {
            let s = summary(&dir.join(mode));
            assert_eq!(s["verdict"]["outcome"], "incomplete", "{mode}: {s:#}");
        }
        nothing_left_of(mode);
    }
}

#[test]
fn a_plant_that_publishes_non_finite_poses_is_no_tracking() {
    let dir = scratch("own-plant-nan");
    let o = sim("kanayama", Some(&plant_cmd("nan 200")), &dir, "op-nan");
    assert!(!o.status.success(), "a run through NaN poses must not pass: {}", stderr(&o));
    let s = summary(&dir);
    assert_ne!(s["verdict"]["outcome"], "tracked", "{s:#}");
    let verdict = s["verdict"].to_string();
    assert!(verdict.contains("finite"), "the verdict names the non-finite state: {verdict}");
    // A NaN error is outside every band: the run never settled.
    assert!(s["settle_time_2cm_s"].is_null(), "settled through NaN poses: {s:#}");
    nothing_left_of("nan");
}

#[test]
fn a_plant_program_holds_the_plants_key_and_no_other() {
    let dir = scratch("own-plant-keys");
    let (report, config) = (dir.join("keys.txt"), dir.join("config.json5"));
    // The program lists the private keys beside its Zenoh config and keeps a copy of
    // the config, then is the plant.
    let line = format!(
        "ls \"$(dirname \"$RIG_ZENOH_CONFIG\")\" | grep '\\.key$' > {}; cp \"$RIG_ZENOH_CONFIG\" {}; exec {}",
        report.display(),
        config.display(),
        plant_cmd("track")
    );
    let o = sim("kanayama", Some(&line), &dir.join("run"), "op-keys");
    assert!(o.status.success(), "{}", stderr(&o));
    let keys = std::fs::read_to_string(&report).unwrap();
    assert_eq!(keys.lines().collect::<Vec<_>>(), ["plant.key"], "the key files a plant program finds");
    // Its config is the plant's identity, and only the plant's.
    let text = std::fs::read_to_string(&config).unwrap();
    let files: Vec<&str> = text
        .lines()
        .filter(|l| (l.contains("_certificate\"") && !l.contains("root_ca")) || l.contains("_private_key\""))
        .collect();
    assert_eq!(files.len(), 4, "{text}");
    assert!(files.iter().all(|l| l.contains("/plant.pem\"") || l.contains("/plant.key\"")), "{files:#?}");
}

#[test]
fn rig_sweep_runs_each_cell_through_the_plant_program_of_its_command_line() {
    // A sweep file without `plant_cmd`, its MuJoCo axis allowed by --plant-cmd: each
    // cell a lockstep run through the program, judged as plant-sim's would be.
    let dir = scratch("own-plant-sweep");
    let file = dir.join("sweep.toml");
    let body = "[axes]\ncontroller = [\"kanayama\"]\nmujoco_friction = [0.4, 0.8]\n";
    std::fs::write(&file, format!("scenario = {:?}\n{body}", paper_scenario().display().to_string())).unwrap();
    let o = rig().arg("sweep").arg(&file).arg("--out").arg(dir.join("x")).output().unwrap();
    assert!(!o.status.success(), "a MuJoCo axis without a plant program is refused");
    let out = dir.join("out");
    run_ok(rig().arg("sweep").arg(&file).arg("--out").arg(&out).args(["--plant-cmd", &plant_cmd("track")]));
    let results = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let rows: Vec<Vec<&str>> = results.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 2, "{results}");
    for (i, (row, mu)) in rows.iter().zip(["0.4", "0.8"]).enumerate() {
        assert_eq!((row[13], &row[20..]), ("tracked", &[mu, "default"][..]), "{results}");
        let run = out.join(format!("cells/{i:05}.run"));
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
        assert_eq!(s["plant_cmd"], plant_cmd("track").as_str(), "cell {i}");
        assert!(std::fs::read_to_string(run.join("plant.log")).unwrap().contains("5000 steps of 5000"), "cell {i}");
    }
}
