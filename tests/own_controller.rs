//! A controller of the user's own as the rig's controller (`--controller-cmd`): the
//! Python SDK's Kanayama example against the built-in law, a controller written from
//! proto/WIRE.md alone, and each way a controller can misbehave, with the verdict and
//! exit status the README documents for it.

mod common;

use common::*;
use std::path::Path;
use std::process::Output;

/// The fields of a trace column; an empty field (not reported) is `None`.
fn fields(trace: &str, name: &str) -> Vec<Option<f64>> {
    let mut lines = trace.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let i = header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"));
    lines.map(|l| l.split(',').nth(i).unwrap()).map(|v| (!v.is_empty()).then(|| v.parse().unwrap())).collect()
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// `rig sim` of `controller` (`--controller KIND` or `--controller-cmd LINE`) into `out`.
fn sim(flag: &str, controller: &str, out: &Path, robot: &str) -> Output {
    rig().args(["sim", flag, controller, "--robot", robot, "--out"]).arg(out).output().unwrap()
}

fn python_cmd(script: &str) -> String {
    format!("{} {}", python_with_mcap().display(), repo().join(script).display())
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn the_python_sdks_kanayama_example_reproduces_the_built_in_law_bit_for_bit() {
    let dir = scratch("own-python");
    let (mine, theirs) = (dir.join("python"), dir.join("builtin"));
    let o = sim("--controller-cmd", &python_cmd("python/examples/kanayama.py"), &mine, "own-py");
    assert!(o.status.success(), "{}", stderr(&o));
    // The table says what the program did not report, and prints no NaN.
    let printed = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(printed.contains("estimates β1, β2 (true)") && printed.contains("not reported (6.67, 5.00)"), "{printed}");
    assert!(!printed.contains("NaN"), "{printed}");
    let o = sim("--controller", "kanayama", &theirs, "own-builtin");
    assert!(o.status.success(), "{}", stderr(&o));
    let read = |d: &Path| std::fs::read_to_string(d.join("trace.csv")).unwrap();
    let (a, b) = (read(&mine), read(&theirs));
    // Bit for bit: the SDK computes the reference and the law with the same IEEE
    // operations in the same order, and the C library's sin, cos and hypot that Rust's
    // f64 methods call; no bound is needed, so none is allowed.
    for col in ["t", "x", "y", "theta", "x_r", "y_r", "theta_r", "omega_1", "omega_2"] {
        let (p, q) = (fields(&a, col), fields(&b, col));
        assert_eq!(p.len(), 5000, "{col}");
        let bits = |v: &[Option<f64>]| v.iter().map(|x| x.map(f64::to_bits)).collect::<Vec<_>>();
        assert_eq!(bits(&p), bits(&q), "column {col} differs");
    }
    // It reports no telemetry: the tracking error is the rig's own (eq. (5) against the
    // scenario's reference, what the built-in law reports of itself), and the law's
    // internals are empty, not zero.
    for col in ["x_e", "y_e", "theta_e"] {
        let (p, q) = (fields(&a, col), fields(&b, col));
        assert!(p.iter().all(Option::is_some), "{col} is empty");
        let worst = p.iter().zip(&q).map(|(p, q)| (p.unwrap() - q.unwrap()).abs()).fold(0.0, f64::max);
        assert!(worst <= 1e-12, "{col}: the rig's differs from the law's by {worst}");
    }
    for col in ["s1", "beta1_hat", "k22"] {
        assert!(fields(&a, col).iter().all(Option::is_none), "{col} is not empty");
        assert!(fields(&b, col).iter().all(Option::is_some), "{col} of the built-in law");
    }

    let s = summary(&mine);
    assert_eq!(s["verdict"]["outcome"], "tracked", "{s:#}");
    assert_eq!((&s["controller"], &s["judged_by"]), (&"program".into(), &"rig".into()));
    assert!(s["reference_mismatch"].is_null(), "the SDK's reference is the scenario's: {s:#}");
    // The rig's figures, from the trace's own poses and references.
    let (x, y, xr, yr) = (fields(&a, "x"), fields(&a, "y"), fields(&a, "x_r"), fields(&a, "y_r"));
    let e: Vec<f64> =
        (0..x.len()).map(|i| (xr[i].unwrap() - x[i].unwrap()).hypot(yr[i].unwrap() - y[i].unwrap())).collect();
    let rms = (e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64).sqrt();
    let rig_rms = s["rms_position_error_m"].as_f64().unwrap();
    assert!((rms - rig_rms).abs() <= 1e-12 * rms, "trace {rms}, summary {rig_rms}");
    assert_eq!(summary(&theirs)["rms_position_error_m"], s["rms_position_error_m"]);

    // Replayable: the recorded command line by default, and another program is told
    // apart at its first differing command.
    let replay = run_ok(rig().arg("replay").arg(mine.join("run.mcap")));
    assert!(replay.contains("all 5000 commands identical"), "{replay}");
    let other = format!("{} zero", python_cmd("tests/controllers/minimal.py"));
    let o = rig().arg("replay").arg(mine.join("run.mcap")).args(["--controller-cmd", &other]).output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("first mismatch at step 0"), "{}", stderr(&o));
}

#[test]
fn a_controller_written_from_wire_md_alone_tracks() {
    let dir = scratch("own-minimal");
    let o = sim("--controller-cmd", &python_cmd("tests/controllers/minimal.py"), &dir, "own-min");
    assert!(o.status.success(), "{}", stderr(&o));
    let s = summary(&dir);
    assert_eq!(s["verdict"]["outcome"], "tracked", "{s:#}");
    assert_eq!(s["steps"], 5000);
    // The closed-form circle and RK4 of the same model agree to far below a
    // micrometre over 5 s; the law is the built-in Kanayama's.
    let builtin = dir.join("builtin");
    run_ok(rig().args(["sim", "--in-process", "--controller", "kanayama", "--out"]).arg(&builtin));
    let (rms, theirs) =
        (s["rms_position_error_m"].as_f64().unwrap(), summary(&builtin)["rms_position_error_m"].as_f64().unwrap());
    assert!((rms - theirs).abs() < 1e-9, "{rms} against the built-in law's {theirs}");
}

/// Each misbehaviour of a controller program, its outcome, exit status and what the
/// rig names.
#[test]
fn a_misbehaving_controller_gets_the_right_verdict_and_exit_status() {
    let cases: &[(&str, &str, i32, &str, &str)] = &[
        // (mode, outcome, exit status, what the reason or the message says, robot)
        ("zero", "off_track", 5, "verdict.position_tolerance_m", "mb-zero"),
        ("stop 200", "incomplete", 4, "no controller answer for 4 s", "mb-stop"),
        ("crash 200", "incomplete", 4, "controller exited during the run (exit status: 3)", "mb-crash"),
        ("wrong-seq 200", "incomplete", 4, "plant-sim gave up at step 200: no command for step 200", "mb-seq"),
        ("nan 200", "diverged", 3, "non-finite", "mb-nan"),
        ("huge 200", "diverged", 3, "safety.max_wheel_speed_rad_s", "mb-huge"),
        ("foreign 200", "tracked", 0, "every step within", "mb-foreign"),
        // Zero commands sent before their states (the plant ignored them), then the
        // real answers, 1500 rad/s from step 2000: judged by what the plant applied.
        ("preanswer 2000", "diverged", 3, "safety.max_wheel_speed_rad_s", "mb-preanswer"),
        // A complete run whose program then ignores SIGTERM: killed after 10 s, and the
        // run is still written (summary, trace), its verdict naming the program.
        ("deaf", "incomplete", 4, "did not exit within 10 s of the launcher's SIGTERM and was killed", "mb-deaf"),
    ];
    let dir = scratch("own-misbehave");
    let runs: Vec<_> = cases
        .iter()
        .map(|&(mode, outcome, code, says, robot)| {
            let out = dir.join(robot);
            let cmd = format!("{} {mode}", python_cmd("tests/controllers/minimal.py"));
            std::thread::spawn(move || (sim("--controller-cmd", &cmd, &out, robot), out, mode, outcome, code, says))
        })
        .collect();
    for run in runs {
        let (o, out, mode, outcome, code, says) = run.join().unwrap();
        let log = stderr(&o);
        assert_eq!(o.status.code(), Some(code), "{mode}: {log}");
        let s = summary(&out);
        assert_eq!(s["verdict"]["outcome"], outcome, "{mode}: {s:#}");
        assert!(s["verdict"]["reason"].as_str().unwrap().contains(says), "{mode}: {:#}", s["verdict"]);
        match mode {
            // Counted: the answers for no recorded state.
            "wrong-seq 200" => {
                assert!(s["recorder_gaps"]["orphan_outputs"].as_u64().unwrap() > 0, "{s:#}");
                // The wrong seq is named (minimal.py answers seq + 1000).
                let r = s["verdict"]["reason"].as_str().unwrap();
                assert!(r.contains("answered state seq 1200, not 200"), "{r}");
            }
            // The forgeries never reached the plant or the recorder: every step is the plant's.
            "preanswer 2000" => {
                let r = s["verdict"]["reason"].as_str().unwrap();
                assert!(r.contains("did not apply") && r.contains("before the state they answer"), "{r}");
                assert!(s["early_commands"].as_u64().unwrap() >= 2000, "{s:#}");
                assert!(s["max_abs_wheel_command_rad_s"].as_f64().unwrap() >= 1500.0, "{s:#}");
                // The trace's commands are the answers, not the zeros sent before.
                let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
                let first = trace.lines().nth(1).unwrap();
                let header: Vec<&str> = trace.lines().next().unwrap().split(',').collect();
                let col = header.iter().position(|h| *h == "omega_1").unwrap();
                let v: f64 = first.split(',').nth(col).unwrap().parse().unwrap();
                assert!(v != 0.0, "row 0's command is the pre-answer's zero: {first}");
            }
            "deaf" => {
                let r = s["verdict"]["reason"].as_str().unwrap();
                assert!(r.contains("tests/controllers/minimal.py deaf"), "the program is named: {r}");
                assert!(out.join("trace.csv").is_file() && s["steps"] == 5000, "{s:#}");
            }
            "foreign 200" => {
                assert_eq!((&s["steps"], &s["plant_changes"]), (&5000.into(), &serde_json::json!([])), "{s:#}");
                assert_eq!(s["foreign_reports"], 0);
            }
            _ => {}
        }
    }
}

#[test]
fn a_controller_that_never_starts_or_never_declares_itself_makes_the_run_incomplete() {
    let dir = scratch("own-absent");
    let never = std::thread::spawn({
        let out = dir.join("never");
        move || sim("--controller-cmd", "/nonexistent/controller --flag", &out, "abs-never")
    });
    let silent = sim(
        "--controller-cmd",
        &format!("{} silent", python_cmd("tests/controllers/minimal.py")),
        &dir.join("silent"),
        "abs-silent",
    );
    let never = never.join().unwrap();
    assert_eq!(never.status.code(), Some(4), "{}", stderr(&never));
    assert!(
        stderr(&never).contains("controller exited before the run started (exit status: 127)"),
        "{}",
        stderr(&never)
    );
    assert_eq!(silent.status.code(), Some(4), "{}", stderr(&silent));
    assert!(stderr(&silent).contains("no liveliness token rig/v3/abs-silent/alive/controller"), "{}", stderr(&silent));
    // Nothing of the silent program is left running (it once ran on, orphaned): the
    // SIGKILL the rig sent takes effect within moments, not necessarily at once.
    let left = || -> Vec<String> {
        std::fs::read_dir("/proc")
            .unwrap()
            .flatten()
            .filter_map(|e| std::fs::read(e.path().join("cmdline")).ok())
            .map(|c| String::from_utf8_lossy(&c).replace('\0', " "))
            .filter(|c| c.contains("minimal.py silent") && c.contains(&*repo().to_string_lossy()))
            .collect()
    };
    let until = std::time::Instant::now() + std::time::Duration::from_secs(5);
    while !left().is_empty() && std::time::Instant::now() < until {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    assert!(left().is_empty(), "left running: {:?}", left());
}

#[test]
fn a_rust_law_of_ones_own_on_rig_node_is_one_small_binary_and_tracks() {
    let dir = scratch("own-rust");
    let pursuit = sibling_binary("pure-pursuit");
    let o = sim("--controller-cmd", &format!("{} --lookahead-s 0.1", pursuit.display()), &dir, "own-rust");
    assert!(o.status.success(), "{}", stderr(&o));
    let s = summary(&dir);
    assert_eq!(s["verdict"]["outcome"], "tracked", "{s:#}");
    assert!(s["reference_mismatch"].is_null(), "rig_node::law publishes the scenario's reference: {s:#}");
    let trace = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
    let (x, y, xr, yr) = (fields(&trace, "x"), fields(&trace, "y"), fields(&trace, "x_r"), fields(&trace, "y_r"));
    let last = x.len() - 1;
    let final_m = (xr[last].unwrap() - x[last].unwrap()).hypot(yr[last].unwrap() - y[last].unwrap());
    let f = &s["final_error"];
    let rig_final = f["x_e_m"].as_f64().unwrap().hypot(f["y_e_m"].as_f64().unwrap());
    assert!((final_m - rig_final).abs() <= 1e-12, "trace {final_m}, summary {rig_final}");
    assert!(fields(&trace, "beta1_hat").iter().all(Option::is_none), "it reports no telemetry");
}

/// The command line is a shell's: it may change directory and set variables (here
/// `PYTHONPATH`, which a law of one's own on the SDK needs). Its relative paths are
/// the directory's it ran in: `rig replay` runs it there again, from anywhere.
#[test]
fn a_controller_command_line_may_change_directory_and_set_variables() {
    let dir = scratch("own-shell");
    let out = dir.join("run");
    let line = format!(
        "cd python && PYTHONPATH=. RIG_TEST_RAISE_AT=never {} ../tests/controllers/raises.py",
        python_with_mcap().display()
    );
    let o = sim("--controller-cmd", &line, &out, "own-shell");
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(summary(&out)["verdict"]["outcome"], "tracked");
    let elsewhere = dir.join("elsewhere");
    std::fs::create_dir_all(&elsewhere).unwrap();
    let replay = run_ok(rig().current_dir(&elsewhere).arg("replay").arg(out.join("run.mcap")));
    assert!(replay.contains("all 5000 commands identical"), "{replay}");
}

/// A law on the SDK that raises ends its program at once, exit status 1, with its
/// traceback printed once; the run is incomplete, its reason naming the program's exit.
#[test]
fn a_python_law_that_raises_ends_its_program_and_the_run_names_the_crash() {
    let dir = scratch("own-raises");
    let line = format!("PYTHONPATH=python {} tests/controllers/raises.py", python_with_mcap().display());
    let o = sim("--controller-cmd", &line, &dir, "own-raises");
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    let s = summary(&dir);
    assert_eq!(s["verdict"]["outcome"], "incomplete", "{s:#}");
    let reason = s["verdict"]["reason"].as_str().unwrap();
    assert!(reason.contains("controller exited during the run (exit status: 1)"), "{reason}");
    let log = std::fs::read_to_string(dir.join("controller.log")).unwrap();
    assert_eq!(log.matches("Traceback (most recent call last)").count(), 1, "{log}");
    assert!(log.contains("the law raised at state 50: ZeroDivisionError"), "{log}");
}

/// In real time too, the trace and the verdict take what the plant applied: zeros
/// pre-answered for every step (before the run), then answers of 1500 rad/s from the
/// 100th answered state, at 100 Hz. The plant got the zeros before it put their states
/// (its tap's clock says so), so they are not the steps' commands: the run diverges.
#[test]
fn in_real_time_commands_sent_before_their_states_are_not_the_steps() {
    let dir = scratch("own-rt-preanswer");
    let scenario = scenario_with(&dir, &[("control_period_s", "0.01"), ("duration_s", "3.0")]);
    let out = dir.join("run");
    let o = rig()
        .args(["sim", "--realtime", "--robot", "own-rt-pre", "--scenario"])
        .arg(&scenario)
        .arg("--controller-cmd")
        .arg(format!("{} preanswer 100", python_cmd("tests/controllers/minimal.py")))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let s = summary(&out);
    assert_eq!(s["clock"], "realtime");
    assert_eq!((o.status.code(), &s["verdict"]["outcome"]), (Some(3), &"diverged".into()), "{s:#}\n{}", stderr(&o));
    let r = s["verdict"]["reason"].as_str().unwrap();
    assert!(r.contains("before the state they answer"), "{r}");
    assert!(s["early_commands"].as_u64().unwrap() >= 100, "{s:#}");
    assert!(s["max_abs_wheel_command_rad_s"].as_f64().unwrap() >= 1500.0, "{s:#}");
}

/// The SDK in real time (`RIG_LOCKSTEP=0`): it answers the states as they come. How
/// well a Python law keeps up at 1 kHz depends on the machine, so the tracking is
/// printed, not asserted; asserted is that the run ends with a verdict that agrees
/// with its exit status, and no more rows than steps.
#[test]
fn the_python_sdk_answers_in_real_time_and_the_run_gets_a_verdict() {
    let dir = scratch("own-realtime");
    let o = rig()
        .args(["sim", "--realtime", "--robot", "own-rt", "--controller-cmd"])
        .arg(python_cmd("python/examples/kanayama.py"))
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    let code = o.status.code();
    assert!(matches!(code, Some(0 | 3 | 4 | 5)), "{}", stderr(&o));
    let s = summary(&dir);
    let outcome = s["verdict"]["outcome"].as_str().unwrap().to_owned();
    let want = match outcome.as_str() {
        "tracked" => 0,
        "diverged" => 3,
        "incomplete" => 4,
        _ => 5,
    };
    assert_eq!(code, Some(want), "{outcome}: {}", stderr(&o));
    assert_eq!(s["clock"], "realtime");
    let steps = s["steps"].as_u64().unwrap();
    assert!(steps > 0 && steps <= 5000, "{steps} rows");
    eprintln!(
        "measurement: the Python SDK at 1 kHz in real time: {outcome}, {steps} rows, RMS {} m",
        s["rms_position_error_m"]
    );
}
