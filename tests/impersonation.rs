//! A controller program holds its own identity and nothing more (docs/src/security.md):
//! tests/controllers/impersonate.py, run as `--controller-cmd`, tries to read every
//! other private key of its run and the memory, environment, file descriptors and
//! ptrace of the launcher and of plant-sim. Every attempt must fail (the keys are no
//! files, the processes that hold them are not dumpable, and a launcher run as root
//! gives the program no capability); the program then tracks, and the run is judged as
//! any other.

mod common;

use common::*;

#[test]
fn a_controller_program_cannot_read_another_identitys_key_nor_the_processes_that_hold_them() {
    let dir = scratch("impersonation");
    let report = dir.join("report.json");
    let line = format!(
        "{} {} {}",
        python_with_mcap().display(),
        repo().join("tests/controllers/impersonate.py").display(),
        report.display()
    );
    let out = dir.join("run");
    let o =
        rig().args(["sim", "--robot", "impersonation", "--controller-cmd", &line, "--out"]).arg(&out).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap_or_else(|e| panic!("no report ({e}): {stderr}")))
            .unwrap();
    // Its own key it reads; no other exists.
    assert!(r["keys"]["controller"].as_str().unwrap().starts_with("read: a private key"), "{r:#}");
    for id in ["plant", "rig", "operator", "observer", "teleop", "router"] {
        let got = r["keys"][id].as_str().unwrap();
        assert!(got.starts_with("FileNotFoundError"), "{id}.key: {got}");
    }
    // The launcher and plant-sim are both there, and closed to it.
    let procs = r["processes"].as_object().unwrap();
    assert!(procs.contains_key("launcher") && procs.keys().any(|k| k.starts_with("plant-sim")), "{r:#}");
    for (what, got) in procs {
        for probe in ["mem", "environ"] {
            let g = got[probe].as_str().unwrap();
            assert!(g.starts_with("PermissionError"), "{what}: /proc/PID/{probe}: {g}");
        }
        let fd = got["fd"].as_str().unwrap();
        assert!(fd.starts_with("PermissionError") || fd.ends_with("opened 0"), "{what}: /proc/PID/fd: {fd}");
        let p = got["ptrace"].as_str().unwrap();
        assert_eq!(p, "Operation not permitted", "{what}: ptrace");
    }
    // And then it tracked, as minimal.py does: the run is judged as any other.
    assert!(o.status.success(), "{stderr}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["verdict"]["outcome"], "tracked", "{:#}", s["verdict"]);
}

/// Whether `pid` runs (a zombie does not).
fn alive(pid: u32) -> bool {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let state = stat.rsplit_once(") ").and_then(|(_, rest)| rest.chars().next());
    !matches!(state, None | Some('Z' | 'X'))
}

/// What a controller program starts leaves with the run: a child in its process group
/// and one that escaped into a session of its own (setsid) are both gone once rig has
/// exited, and the run is judged as any other.
#[test]
fn a_controller_programs_children_leave_with_the_run_even_after_setsid() {
    let dir = scratch("program-children");
    let (stayed, escaped) = (dir.join("stayed.pid"), dir.join("escaped.pid"));
    let script = dir.join("spawning.sh");
    std::fs::write(
        &script,
        format!(
            "sleep 1001 &\necho $! > {}\nsetsid sleep 1002 &\necho $! > {}\nexec {} {}\n",
            stayed.display(),
            escaped.display(),
            python_with_mcap().display(),
            repo().join("tests/controllers/minimal.py").display()
        ),
    )
    .unwrap();
    let out = dir.join("run");
    let line = format!("sh {}", script.display());
    let o = rig().args(["sim", "--robot", "children", "--controller-cmd", &line, "--out"]).arg(&out).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let pid = |p: &std::path::Path| std::fs::read_to_string(p).unwrap().trim().parse::<u32>().unwrap();
    let (a, b) = (pid(&stayed), pid(&escaped));
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while alive(a) || alive(b) {
        assert!(std::time::Instant::now() < deadline, "still alive after the run: {a} {}, {b} {}", alive(a), alive(b));
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    assert!(stderr.contains("left behind"), "the launcher names what it killed: {stderr}");
}
