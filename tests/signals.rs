//! A `rig sim` run ended by a signal: SIGINT or SIGTERM stop its nodes, the run is
//! written with the verdict `incomplete`, and rig exits with 128 + the signal; after a
//! SIGKILL of rig its nodes stop by themselves. Either way no process of the run is
//! left after 10 s (found by the run's robot name on their command lines).

mod common;

use common::*;
use std::time::{Duration, Instant};

/// The pids of processes whose command line names `robot`.
fn run_processes(robot: &str) -> Vec<u32> {
    let mut pids = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(cmdline) = std::fs::read(e.path().join("cmdline")) else { continue };
        if cmdline.split(|&b| b == 0).any(|a| a == robot.as_bytes()) {
            pids.push(pid);
        }
    }
    pids
}

/// A real-time Kanayama run on `robot` into `out`, of the paper scenario or `scenario`;
/// its temporary files (the run's identities) go into `out`'s sibling `tmp`.
fn realtime_run(robot: &str, scenario: Option<&std::path::Path>, out: &std::path::Path) -> std::process::Child {
    let mut cmd = rig();
    cmd.env("TMPDIR", tmp_of(out));
    cmd.args(["sim", "--controller", "kanayama", "--realtime", "--robot", robot, "--out"]).arg(out);
    if let Some(s) = scenario {
        cmd.arg("--scenario").arg(s);
    }
    cmd.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn().unwrap()
}

/// The temporary directory of the run writing into `out`.
fn tmp_of(out: &std::path::Path) -> std::path::PathBuf {
    let tmp = out.parent().unwrap().join("tmp");
    std::fs::create_dir_all(&tmp).unwrap();
    tmp
}

/// The private keys under `dir`.
/// The runs' identity sets (`rig-identities-…` directories) in `dir`.
fn identity_sets(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let prefix = rig_node::security::EPHEMERAL_PREFIX;
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .filter(|e| e.path().is_dir() && e.file_name().to_string_lossy().starts_with(prefix))
        .map(|e| e.path())
        .collect()
}

fn private_keys(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut keys = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        if e.path().is_dir() {
            keys.extend(private_keys(&e.path()));
        } else if e.path().extension().is_some_and(|x| x == "key") {
            keys.push(e.path());
        }
    }
    keys
}

/// Starts a 5 s real-time run on `robot`, waits until its nodes run, sends `signal`;
/// returns rig's output, the run directory, the nodes' pids and when the signal went
/// (the monotonic clock, as the recording's log times).
fn interrupted(robot: &str, signal: i32) -> (std::process::Output, std::path::PathBuf, Vec<u32>, u64) {
    let dir = scratch(&format!("signal-{robot}"));
    let out = dir.join("run");
    let child = realtime_run(robot, None, &out);
    // Until plant-sim and the controller run (three processes name the robot).
    let deadline = Instant::now() + Duration::from_secs(60);
    while run_processes(robot).len() < 3 {
        assert!(Instant::now() < deadline, "the run's nodes never started");
        std::thread::sleep(Duration::from_millis(50));
    }
    // Until the recording holds whole chunks of messages (what a SIGKILL leaves must
    // recover to something; on a loaded machine the run may take long to get going).
    until_recorded(&dir, &out, deadline);
    std::thread::sleep(Duration::from_millis(300));
    let pids = run_processes(robot);
    let signalled_ns = rig_node::monotonic_ns();
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, signal) };
    // (The output ends only when the nodes, which share rig's pipes, are gone too.)
    (child.wait_with_output().unwrap(), out, pids, signalled_ns)
}

/// Waits until the recording in `out` holds whole chunks of messages (by `rig recover
/// --out`, which reads the file being written without touching it), until `deadline`.
fn until_recorded(dir: &std::path::Path, out: &std::path::Path, deadline: Instant) {
    let probe = dir.join("probe.mcap");
    loop {
        assert!(Instant::now() < deadline, "the recorder never wrote a whole chunk");
        std::thread::sleep(Duration::from_millis(100));
        let _ = std::fs::remove_file(&probe);
        let Ok(o) = rig().arg("recover").arg(out.join("run.mcap")).arg("--out").arg(&probe).output() else { continue };
        let said = String::from_utf8_lossy(&o.stdout);
        let n = said.split_whitespace().skip_while(|w| *w != "recovered").nth(1).and_then(|n| n.parse::<u64>().ok());
        if n.is_some_and(|n| n > 0) {
            return;
        }
    }
}

/// The nodes of the run are gone within 10 s: they stop by themselves on rig's
/// signal or death (SIGTERM by PDEATHSIG), closing their sessions, which on a loaded
/// machine takes seconds.
fn none_left_within_10_s(robot: &str, pids: &[u32]) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while !run_processes(robot).is_empty() {
        assert!(
            Instant::now() < deadline,
            "processes of the run still alive 10 s later: {:?} (of {pids:?})",
            run_processes(robot)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn sigint_and_sigterm_stop_the_nodes_write_an_incomplete_run_and_exit_128_plus_the_signal() {
    for (robot, signal, status) in [("sig-int", libc::SIGINT, 130), ("sig-term", libc::SIGTERM, 143)] {
        let (out, dir, pids, _) = interrupted(robot, signal);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(status), "{stderr}");
        none_left_within_10_s(robot, &pids);
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
        assert_eq!(s["verdict"]["outcome"], "incomplete", "{:#}", s["verdict"]);
        assert!(s["verdict"]["reason"].as_str().unwrap().contains("signal"), "{:#}", s["verdict"]);
        // The recorder finished the file: it reads, up to the signal.
        let check = std::process::Command::new(python_with_mcap())
            .arg(repo().join("tests/mcap_check.py"))
            .arg(dir.join("run.mcap"))
            .output()
            .unwrap();
        assert!(check.status.success(), "{}", String::from_utf8_lossy(&check.stderr));
    }
}

#[test]
fn after_a_sigkill_of_rig_its_nodes_stop_and_its_recording_recovers_to_within_a_second() {
    let (_, dir, pids, killed_ns) = interrupted("sig-kill", libc::SIGKILL);
    assert!(pids.len() >= 2, "plant-sim and the controller were running: {pids:?}");
    none_left_within_10_s("sig-kill", &pids);
    let file = dir.join("run.mcap");
    let said = run_ok(rig().arg("recover").arg(&file));
    assert!(said.contains("cut inside a record") || said.contains("complete"), "{said}");
    assert!(dir.join("run.mcap.cut").is_file(), "{said}");
    let check =
        std::process::Command::new(python_with_mcap()).arg(repo().join("tests/mcap_check.py")).arg(&file).output();
    let check = check.unwrap();
    let text = String::from_utf8_lossy(&check.stdout);
    assert!(check.status.success(), "{text}{}", String::from_utf8_lossy(&check.stderr));
    let last: u64 = text.lines().find_map(|l| l.strip_prefix("last log_time ")).unwrap().parse().unwrap();
    // Log times are the recorder's receive times on this host's monotonic clock.
    let lost_s = killed_ns.saturating_sub(last) as f64 / 1e9;
    assert!(lost_s < 1.0, "the recording ends {lost_s:.3} s before the kill");
    // The killed launcher could not remove its run's identities; the next one does.
    // Its nodes are the rig's own, so none of its private keys was ever a file.
    let tmp = tmp_of(&dir);
    let left = identity_sets(&tmp);
    assert!(!left.is_empty(), "the killed run left no identity set in {}: did it use that TMPDIR?", tmp.display());
    assert!(private_keys(&tmp).is_empty(), "a run of built-in nodes wrote keys: {:?}", private_keys(&tmp));
    let next = dir.join("next");
    let mut sim = rig();
    sim.env("TMPDIR", &tmp).args(["sim", "--controller", "kanayama", "--out"]).arg(&next);
    // A 0.2 s run may not settle (its verdict is its exit status): that it ran is what counts.
    let ran = sim.arg("--scenario").arg(scenario_with(&dir, &[("duration_s", "0.2")])).output().unwrap();
    assert!(next.join("summary.json").is_file(), "{}", String::from_utf8_lossy(&ran.stderr));
    let still: Vec<_> = left.iter().filter(|k| k.exists()).collect();
    assert!(still.is_empty(), "identities of the killed run left after the next run: {still:?}");
    assert!(identity_sets(&tmp).is_empty(), "the next run left its identities: {:?}", identity_sets(&tmp));
}

#[test]
fn a_stopped_controller_cuts_the_run_short_within_seconds_and_is_stopped_with_it() {
    let robot = "sig-stop";
    let dir = scratch("signal-stopped");
    let out = dir.join("run");
    // A 20 s real-time run: a hung node must be noticed long before its end.
    let scenario = scenario_with(&dir, &[("duration_s", "20.0")]);
    let child = realtime_run(robot, Some(&scenario), &out);
    let deadline = Instant::now() + Duration::from_secs(60);
    let controller = loop {
        let found = run_processes(robot)
            .into_iter()
            .find(|pid| std::fs::read_to_string(format!("/proc/{pid}/comm")).is_ok_and(|c| c.trim() == "controller"));
        if let Some(pid) = found {
            break pid;
        }
        assert!(Instant::now() < deadline, "the controller never started");
        std::thread::sleep(Duration::from_millis(50));
    };
    // Until the run is under way (its recording holds messages): a controller stopped
    // before that, on a loaded machine, is a start-up that failed, not a hung run.
    until_recorded(&dir, &out, deadline);
    std::thread::sleep(Duration::from_millis(1000));
    let stopped_at = Instant::now();
    // SAFETY: kill(2) on a process of our own run.
    unsafe { libc::kill(controller as i32, libc::SIGSTOP) };
    let output = child.wait_with_output().unwrap();
    let took = stopped_at.elapsed();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(4), "{stderr}");
    assert!(took < Duration::from_secs(12), "the hung controller was noticed only after {took:?}:\n{stderr}");
    none_left_within_10_s(robot, &[controller]);
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let reason = s["verdict"]["reason"].as_str().unwrap();
    assert!(reason.contains("no controller answer") && reason.contains("controller stopped"), "{reason}");
}

/// A hang-up (a closed terminal, a dropped SSH session) ends a node as SIGINT does:
/// `rig record` closes its file (complete, read by the Python `mcap` reader) and exits
/// 0, and plant-sim closes its session and exits 0, instead of dying at once with 129.
#[test]
fn sighup_ends_rig_record_and_a_node_as_sigint_does() {
    let dir = scratch("sighup");
    let set = dir.join("certs");
    run_ok(rig().args(["certs", "--robot", "hup", "--out"]).arg(&set));
    let out = dir.join("hup.mcap");
    let listen = |p: u16| format!("quic/127.0.0.1:{p}");
    let record = rig()
        .args(["record", "--robot", "hup", "--out"])
        .arg(&out)
        .arg("--zenoh-config")
        .arg(set.join("observer.json5"))
        .args(["--listen", &listen(free_port())])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let plant = std::process::Command::new(sibling_binary("plant-sim"))
        .args(["--robot", "hup", "--wait-for-start", "--zenoh-config"])
        .arg(set.join("plant.json5"))
        .args(["--listen", &listen(free_port())])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    for (name, child, ready) in [("rig record", record, out.clone()), ("plant-sim", plant, std::path::PathBuf::new())] {
        // Until it runs: rig record's file exists; plant-sim waits for its start.
        let deadline = Instant::now() + Duration::from_secs(60);
        while !ready.as_os_str().is_empty() && !ready.exists() {
            assert!(Instant::now() < deadline, "{name} never started");
            std::thread::sleep(Duration::from_millis(50));
        }
        std::thread::sleep(Duration::from_secs(2));
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(child.id() as i32, libc::SIGHUP) };
        let o = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(0), "{name} after SIGHUP: {:?}\n{stderr}", o.status);
    }
    // Finished, by the MCAP specification: a Footer record (opcode 0x02, length 20)
    // and then the magic end the file. (Nothing was put, plant-sim waiting for a
    // start that never came, so there is no summary section to read.)
    let bytes = std::fs::read(&out).unwrap();
    let n = bytes.len();
    assert!(n >= 45 && bytes[n - 8..] == *b"\x89MCAP0\r\n", "no closing magic: the file was cut ({n} bytes)");
    assert_eq!(bytes[n - 37], 0x02, "no Footer record before the magic: the file was cut");
    assert_eq!(bytes[n - 36..n - 28], 20u64.to_le_bytes(), "a Footer record is 20 bytes long");
}
