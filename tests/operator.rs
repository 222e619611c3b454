//! The operator's commands return within their bounds, whatever the config and the
//! network: `rig start`, `rig stop`, `rig estop`, `rig record`, `rig router` and the
//! nodes' connect phase, with the peer configs of `rig certs` and the client configs
//! of `rig certs --router`, the router down (nothing on its port) or silent (a UDP
//! socket that answers nothing, so QUIC's handshake never ends), and a key file
//! missing. Each exits non-zero with a message naming the endpoint or the file.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Longer than any bound below, by far: a command still running then is hung.
const HUNG_AFTER: Duration = Duration::from_secs(40);

/// One command and what its failure must say.
struct Case {
    name: String,
    cmd: Command,
    says: Vec<String>,
}

fn case(name: &str, program: &Path, args: &[&str], config: &Path, says: &[&str]) -> Case {
    let mut cmd = Command::new(program);
    // From a directory that is not the certificates'.
    cmd.current_dir(std::env::temp_dir()).args(args).arg("--zenoh-config").arg(config);
    Case { name: name.to_owned(), cmd, says: says.iter().map(|s| s.to_string()).collect() }
}

/// Runs every case at once; each must exit non-zero before [`HUNG_AFTER`] and say
/// what it must.
fn all_fail_clearly(cases: Vec<Case>) {
    let handles: Vec<_> = cases
        .into_iter()
        .map(|mut c| {
            std::thread::spawn(move || {
                let mut child =
                    c.cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
                let started = Instant::now();
                while child.try_wait().unwrap().is_none() {
                    if started.elapsed() > HUNG_AFTER {
                        let _ = child.kill();
                        let out = child.wait_with_output().unwrap();
                        return Err(format!(
                            "{}: hung ({:?}):\n{}",
                            c.name,
                            c.cmd,
                            String::from_utf8_lossy(&out.stderr)
                        ));
                    }
                    std::thread::sleep(Duration::from_millis(50));
                }
                let out = child.wait_with_output().unwrap();
                let said = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
                if out.status.success() {
                    return Err(format!("{}: exited 0:\n{said}", c.name));
                }
                for s in &c.says {
                    if !said.contains(s.as_str()) {
                        return Err(format!("{}: does not say {s:?}:\n{said}", c.name));
                    }
                }
                Ok(())
            })
        })
        .collect();
    let failures: Vec<String> = handles.into_iter().filter_map(|h| h.join().unwrap().err()).collect();
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

fn rig_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_rig"))
}

/// A certificate set in `dir/name` (through a router at `router`, if given).
fn certs(dir: &Path, name: &str, router: Option<&str>) -> PathBuf {
    let out = dir.join(name);
    let mut cmd = rig();
    cmd.args(["certs", "--out"]).arg(&out);
    if let Some(r) = router {
        cmd.args(["--router", r]);
    }
    run_ok(&mut cmd);
    out
}

/// The cases of every command against the router at `router`, whose link fails.
fn against_router(set: &Path, router: &str) -> Vec<Case> {
    let id = |n: &str| set.join(format!("{n}.json5"));
    let no_link = format!("no link to the router at {router}");
    let says = [no_link.as_str()];
    let out = set.join("never.mcap");
    let out = out.to_str().unwrap();
    vec![
        case("rig start", &rig_bin(), &["start", "--timeout-s", "2"], &id("rig"), &says),
        case("rig stop", &rig_bin(), &["stop", "--timeout-s", "2"], &id("rig"), &says),
        case("rig estop", &rig_bin(), &["estop"], &id("operator"), &[&no_link, "use the robot's own emergency stop"]),
        case("rig estop --release", &rig_bin(), &["estop", "--release"], &id("operator"), &says),
        case("rig record", &rig_bin(), &["record", "--timeout-s", "2", "--out", out], &id("observer"), &says),
        case(
            "controller",
            &sibling_binary("controller"),
            &["--controller", "fuzzy", "--connect-timeout-s", "2"],
            &id("controller"),
            &says,
        ),
        case("plant-sim", &sibling_binary("plant-sim"), &["--connect-timeout-s", "2"], &id("plant"), &says),
    ]
}

#[test]
fn every_command_gives_up_on_a_router_that_is_down_naming_it() {
    let dir = scratch("operator-router-down");
    let router = format!("quic/127.0.0.1:{}", free_port());
    let set = certs(&dir, "certs-r", Some(&router));
    all_fail_clearly(against_router(&set, &router));
}

#[test]
fn every_command_gives_up_on_a_router_that_never_answers_naming_it() {
    let dir = scratch("operator-router-silent");
    // A UDP socket that reads nothing: QUIC's first packet goes unanswered.
    let silent = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let router = format!("quic/127.0.0.1:{}", silent.local_addr().unwrap().port());
    let set = certs(&dir, "certs-r", Some(&router));
    all_fail_clearly(against_router(&set, &router));
    drop(silent);
}

#[test]
fn with_peer_configs_and_no_plant_start_stop_and_estop_fail_within_their_bounds() {
    let dir = scratch("operator-peer");
    let set = certs(&dir, "certs", None);
    let id = |n: &str| set.join(format!("{n}.json5"));
    all_fail_clearly(vec![
        case("rig start", &rig_bin(), &["start", "--timeout-s", "1"], &id("rig"), &["no plant answered Start"]),
        case("rig stop", &rig_bin(), &["stop", "--timeout-s", "1"], &id("rig"), &["no plant answered Stop"]),
        case(
            "rig estop",
            &rig_bin(),
            &["estop"],
            &id("operator"),
            &["no plant side confirmed the e-stop engaged", "use the robot's own emergency stop"],
        ),
    ]);
}

#[test]
fn a_missing_or_bad_key_file_is_named_by_every_command_peer_and_router_configs() {
    let dir = scratch("operator-keys");
    let router = format!("quic/127.0.0.1:{}", free_port());
    let mut cases = Vec::new();
    for (name, routed) in [("certs", None), ("certs-r", Some(router.as_str()))] {
        let set = certs(&dir, name, routed);
        let abs = |f: &str| std::path::absolute(set.join(f)).unwrap().display().to_string();
        for f in ["rig.key", "operator.key", "observer.key", "controller.key", "router.key"] {
            std::fs::remove_file(set.join(f)).unwrap();
        }
        // A key file that holds no key.
        std::fs::write(set.join("plant.key"), "not a key\n").unwrap();
        let id = |n: &str| set.join(format!("{n}.json5"));
        let missing = |f: &str| vec![abs(f), "No such file".to_owned()];
        let out = set.join("never.mcap").display().to_string();
        let mut add = |n: &str, program: PathBuf, args: &[&str], config: &str, says: Vec<String>| {
            let says: Vec<&str> = says.iter().map(String::as_str).collect();
            cases.push(case(&format!("{name}: {n}"), &program, args, &id(config), &says));
        };
        add("rig start", rig_bin(), &["start", "--timeout-s", "2"], "rig", missing("rig.key"));
        add("rig stop", rig_bin(), &["stop", "--timeout-s", "2"], "rig", missing("rig.key"));
        add("rig estop", rig_bin(), &["estop"], "operator", missing("operator.key"));
        add("rig record", rig_bin(), &["record", "--out", &out], "observer", missing("observer.key"));
        add(
            "controller",
            sibling_binary("controller"),
            &["--controller", "fuzzy"],
            "controller",
            missing("controller.key"),
        );
        let no_pem = vec![abs("plant.key"), "holds no PEM private key".to_owned()];
        add("plant-sim", sibling_binary("plant-sim"), &[], "plant", no_pem);
        if routed.is_some() {
            let mut c = Command::new(rig_bin());
            c.current_dir(std::env::temp_dir()).args(["router", "--config"]).arg(id("router"));
            cases.push(Case { name: format!("{name}: rig router"), cmd: c, says: missing("router.key") });
        }
    }
    all_fail_clearly(cases);
}
