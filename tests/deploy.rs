//! What a deployment uses: the service units pass `systemd-analyze verify` with no
//! complaint, the can0 network file says what docs/src/deploy.md says, the
//! Zenoh configs of deploy/zenoh load and carry the 1 s lease, and the two-host recipe
//! works through `rig router` (here both "hosts" are this one, on loopback): plant-sim
//! waiting for `rig start`, a controller that exits when its plant finishes, `rig
//! record` from outside, and `rig replay` of that file.

mod common;

use common::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

const UNITS: [&str; 3] = ["rig-router.service", "rig-can-bridge.service", "rig-controller.service"];

/// A root directory for `systemd-analyze verify --root`: the system's unit tree, the
/// rig's units and env file where docs/src/deploy.md installs them, and the
/// built binaries in /usr/local/bin.
fn unit_root(dir: &Path) -> PathBuf {
    let root = dir.join("root");
    let system = ["/usr/lib/systemd/system", "/lib/systemd/system"]
        .into_iter()
        .map(Path::new)
        .find(|p| p.is_dir())
        .expect("systemd's unit directory (tests/setup installs systemd)");
    std::fs::create_dir_all(root.join("usr/lib/systemd")).unwrap();
    let copied = Command::new("cp").arg("-a").arg(system).arg(root.join("usr/lib/systemd")).status().unwrap();
    assert!(copied.success(), "copying {}", system.display());
    for d in ["usr/local/bin", "etc/rig", "etc/systemd/system"] {
        std::fs::create_dir_all(root.join(d)).unwrap();
    }
    for b in ["rig", "controller", "can-bridge"] {
        let from = if b == "rig" { PathBuf::from(env!("CARGO_BIN_EXE_rig")) } else { sibling_binary(b) };
        std::fs::copy(from, root.join("usr/local/bin").join(b)).unwrap();
    }
    std::fs::copy(repo().join("deploy/systemd/rig.env"), root.join("etc/rig/rig.env")).unwrap();
    for u in UNITS {
        std::fs::copy(repo().join("deploy/systemd").join(u), root.join("etc/systemd/system").join(u)).unwrap();
    }
    root
}

/// `systemd-analyze verify` of `units` under `root`: its exit status and everything
/// it said (it reports unknown keys and bad values as warnings, exiting 0).
fn verify(root: &Path, units: &[&str]) -> (bool, String) {
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(format!("--root={}", root.display()))
        .args(units)
        .output()
        .expect("systemd-analyze runs (tests/setup installs systemd)");
    let said = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), said)
}

#[test]
fn every_unit_passes_systemd_analyze_verify_without_a_warning() {
    let dir = scratch("deploy-verify");
    let root = unit_root(&dir);
    let (ok, said) = verify(&root, &UNITS);
    assert!(ok && said.trim().is_empty(), "systemd-analyze verify:\n{said}");
    // The check can fail: an unknown key and a bad signal are reported.
    let unit = root.join("etc/systemd/system/rig-controller.service");
    let text = std::fs::read_to_string(&unit).unwrap().replace("KillSignal=SIGINT", "KillSignal=SIGFOO");
    std::fs::write(&unit, text + "\n[Service]\nRestartEverySecond=yes\n").unwrap();
    let (_, said) = verify(&root, &["rig-controller.service"]);
    assert!(said.contains("SIGFOO") && said.contains("RestartEverySecond"), "{said}");
}

/// The keys of an INI-style systemd file, per section (the last value of a key).
fn sections(text: &str) -> BTreeMap<String, BTreeMap<String, Vec<String>>> {
    let mut out: BTreeMap<String, BTreeMap<String, Vec<String>>> = BTreeMap::new();
    let mut section = String::new();
    for line in text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')) {
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = name.to_owned();
            continue;
        }
        let (k, v) = line.split_once('=').unwrap_or_else(|| panic!("not key=value: {line}"));
        out.entry(section.clone()).or_default().entry(k.trim().to_owned()).or_default().push(v.trim().to_owned());
    }
    out
}

#[test]
fn the_units_restart_stop_on_sigint_log_to_the_journal_and_run_sandboxed() {
    for u in UNITS {
        let text = std::fs::read_to_string(repo().join("deploy/systemd").join(u)).unwrap();
        let s = sections(&text);
        let service = &s["Service"];
        let one = |k: &str| service.get(k).and_then(|v| v.last()).map(String::as_str);
        assert_eq!(one("Restart"), Some("on-failure"), "{u}");
        assert_eq!(one("KillSignal"), Some("SIGINT"), "{u}");
        assert_eq!(one("StandardOutput"), Some("journal"), "{u}");
        assert_eq!(one("ProtectSystem"), Some("strict"), "{u}");
        assert_eq!(one("NoNewPrivileges"), Some("yes"), "{u}");
        assert!(one("User").is_some_and(|u| u.starts_with("rig-")), "{u}: a user of the rig's own");
        // No capability at all: raw CAN sockets on an interface that is up need none.
        assert_eq!(one("CapabilityBoundingSet"), Some(""), "{u}");
        assert_eq!(one("AmbientCapabilities"), Some(""), "{u}");
    }
    let bridge = sections(&std::fs::read_to_string(repo().join("deploy/systemd/rig-can-bridge.service")).unwrap());
    let unit = &bridge["Unit"];
    let device = "sys-subsystem-net-devices-can0.device";
    assert!(unit["BindsTo"].iter().any(|v| v.split_whitespace().any(|d| d == device)), "bound to can0");
    assert!(unit["After"].iter().any(|v| v.split_whitespace().any(|d| d == device)), "ordered after can0");
    assert!(bridge["Service"]["RestrictAddressFamilies"].iter().any(|v| v.contains("AF_CAN")));
}

/// The users `deploy/systemd/rig.sysusers` makes, and the groups it puts them in.
fn sysusers() -> (Vec<String>, Vec<(String, String)>) {
    let text = std::fs::read_to_string(repo().join("deploy/systemd/rig.sysusers")).unwrap();
    let (mut users, mut members) = (Vec::new(), Vec::new());
    for line in text.lines().filter(|l| !l.starts_with('#')) {
        let f: Vec<&str> = line.split_whitespace().collect();
        match f.as_slice() {
            ["u", name, ..] => users.push(name.to_string()),
            ["m", user, group, ..] => members.push((user.to_string(), group.to_string())),
            _ => {}
        }
    }
    (users, members)
}

#[test]
fn each_unit_runs_as_a_user_of_its_own_and_loads_only_its_own_identity_as_credentials() {
    let (users, members) = sysusers();
    // The unit, its identity, its user; and what `rig certs --install-dir` puts in
    // certs/robot/ for it.
    let services = [
        ("rig-router.service", "router", "rig-router"),
        ("rig-can-bridge.service", "plant", "rig-bridge"),
        ("rig-controller.service", "controller", "rig-controller"),
    ];
    let dir = scratch("deploy-credentials");
    let certs = dir.join("certs");
    let mut cmd = rig();
    cmd.args(["certs", "--router", "quic/robot.local:7447", "--unix-socket", "/run/rig/router.sock"]);
    cmd.args(["--host", "robot.local", "--install-dir", "/etc/rig/certs", "--out"]).arg(&certs);
    run_ok(&mut cmd);
    let robot_dir: Vec<String> = std::fs::read_dir(certs.join("robot"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    let mut loaded = Vec::new();
    for (unit, id, user) in services {
        let s = sections(&std::fs::read_to_string(repo().join("deploy/systemd").join(unit)).unwrap());
        let service = &s["Service"];
        let one = |k: &str| service.get(k).and_then(|v| v.last()).map(String::as_str);
        assert_eq!(one("User"), Some(user), "{unit}");
        assert!(users.iter().any(|u| u == user), "{user} is not in rig.sysusers");
        let mut names: Vec<String> = Vec::new();
        for v in &service["LoadCredential"] {
            let (name, path) = v.split_once(':').unwrap_or_else(|| panic!("{unit}: LoadCredential={v}"));
            assert_eq!(path, format!("/etc/rig/certs/{name}"), "{unit}");
            names.push(name.to_owned());
        }
        names.sort();
        let mut own: Vec<String> =
            ["ca.pem".to_owned(), format!("{id}.pem"), format!("{id}.key"), format!("{id}.json5")].into();
        if id == "router" {
            own.push("router.passwords".to_owned());
        }
        own.sort();
        assert_eq!(names, own, "{unit} loads another identity's files, or misses its own");
        assert!(
            one("ExecStart").unwrap().contains(&format!("%d/{id}.json5")),
            "{unit}: its config from its credentials"
        );
        // The config rig certs writes for it names its credentials there, and no file
        // the unit does not load.
        let text = std::fs::read_to_string(certs.join("robot").join(format!("{id}.json5"))).unwrap();
        let config: String = text.lines().filter(|l| !l.trim_start().starts_with("//")).collect();
        let at = format!("/run/credentials/{unit}/");
        let named: Vec<&str> = config.split('"').filter(|p| p.starts_with('/')).collect();
        assert!(!named.is_empty(), "{config}");
        for path in named {
            let file = path.strip_prefix(&at).unwrap_or_else(|| panic!("{id}.json5 names {path}, not in {at}"));
            assert!(names.iter().any(|n| n == file), "{id}.json5 names {file}, which {unit} does not load");
        }
        loaded.extend(names);
    }
    loaded.sort();
    loaded.dedup();
    let mut robot_dir = robot_dir;
    robot_dir.sort();
    assert_eq!(robot_dir, loaded, "certs/robot/ holds what the units load, and nothing else");
    // The router's socket: its directory rig-router's, 0750, of the clients' group,
    // the socket 0660 (the umask), and only the bridge and the controller in the group.
    let router = sections(&std::fs::read_to_string(repo().join("deploy/systemd/rig-router.service")).unwrap());
    let one = |k: &str| router["Service"].get(k).and_then(|v| v.last()).cloned();
    assert_eq!(one("RuntimeDirectory").as_deref(), Some("rig"));
    assert_eq!(one("RuntimeDirectoryMode").as_deref(), Some("0750"));
    assert_eq!(one("Group").as_deref(), Some("rig-clients"));
    let umask = u32::from_str_radix(&one("UMask").unwrap(), 8).unwrap();
    assert_eq!(0o777 & !umask, 0o660, "the socket's mode");
    let mut in_group: Vec<&str> = members.iter().filter(|(_, g)| g == "rig-clients").map(|(u, _)| u.as_str()).collect();
    in_group.sort();
    assert_eq!(in_group, ["rig-bridge", "rig-controller"]);
    for unit in ["rig-can-bridge.service", "rig-controller.service"] {
        let s = sections(&std::fs::read_to_string(repo().join("deploy/systemd").join(unit)).unwrap());
        assert!(s["Service"]["SupplementaryGroups"].iter().any(|g| g == "rig-clients"), "{unit}");
    }
}

#[test]
fn the_control_path_units_run_under_sched_fifo_with_locked_memory_below_the_interrupt_threads() {
    let mut priorities = Vec::new();
    for u in ["rig-controller.service", "rig-can-bridge.service"] {
        let s = sections(&std::fs::read_to_string(repo().join("deploy/systemd").join(u)).unwrap());
        let service = &s["Service"];
        let one = |k: &str| service.get(k).and_then(|v| v.last()).map(String::as_str);
        assert_eq!(one("CPUSchedulingPolicy"), Some("fifo"), "{u}");
        let p: u8 = one("CPUSchedulingPriority").expect("a priority").parse().unwrap();
        // Below PREEMPT_RT's threaded interrupt handlers (50), which bring the frames.
        assert!((1..50).contains(&p), "{u}: priority {p}");
        priorities.push(p);
        assert_eq!(one("LimitMEMLOCK"), Some("infinity"), "{u}");
        assert!(one("ExecStart").unwrap().split_whitespace().any(|a| a == "--lock-memory"), "{u}");
        assert_ne!(one("RestrictRealtime"), Some("yes"), "{u}");
        // The process cannot change its own scheduling: systemd set it.
        assert!(service["SystemCallFilter"].iter().any(|v| v.starts_with('~') && v.contains("@resources")), "{u}");
    }
    assert!(priorities[1] > priorities[0], "the bridge, which stops the wheels, above the controller");
}

/// A systemd time span ("100ms", "1s", "2min") in milliseconds.
fn span_ms(v: &str) -> Option<f64> {
    let split = v.find(|c: char| !c.is_ascii_digit() && c != '.').unwrap_or(v.len());
    let (n, unit) = v.split_at(split);
    let n: f64 = n.parse().ok()?;
    Some(match unit.trim() {
        "" | "s" | "sec" => n * 1e3,
        "ms" | "msec" => n,
        "us" | "usec" => n / 1e3,
        "m" | "min" => n * 60e3,
        _ => return None,
    })
}

/// A networkd bit rate ("1M", "500K", "125000") in bit/s.
fn bit_rate(v: &str) -> Option<u64> {
    let (n, k) = match v.chars().last()? {
        'K' => (&v[..v.len() - 1], 1_000),
        'M' => (&v[..v.len() - 1], 1_000_000),
        'G' => (&v[..v.len() - 1], 1_000_000_000),
        _ => (v, 1),
    };
    Some(n.parse::<u64>().ok()? * k)
}

/// Checked by reading it, not by networkd (which cannot run here): only keys that
/// systemd.network(5) of systemd 252 documents for [Match] and [CAN], the interface,
/// the 1 Mbit/s bit rate and a bus-off restart.
#[test]
fn the_can0_network_file_brings_can0_up_at_1_mbit_with_a_bus_off_restart() {
    let text = std::fs::read_to_string(repo().join("deploy/network/80-can0.network")).unwrap();
    let s = sections(&text);
    assert_eq!(s.keys().map(String::as_str).collect::<Vec<_>>(), ["CAN", "Match"]);
    assert_eq!(s["Match"]["Name"], ["can0"]);
    let documented = [
        "BitRate",
        "SamplePoint",
        "TimeQuantaNSec",
        "PropagationSegment",
        "PhaseBufferSegment1",
        "PhaseBufferSegment2",
        "SyncJumpWidth",
        "DataBitRate",
        "DataSamplePoint",
        "DataTimeQuantaNSec",
        "DataPropagationSegment",
        "DataPhaseBufferSegment1",
        "DataPhaseBufferSegment2",
        "DataSyncJumpWidth",
        "FDMode",
        "FDNonISO",
        "RestartSec",
        "Termination",
        "TripleSampling",
        "BusErrorReporting",
        "ListenOnly",
        "Loopback",
        "OneShot",
        "PresumeAck",
        "ClassicDataLengthCode",
    ];
    let can = &s["CAN"];
    for k in can.keys() {
        assert!(documented.contains(&k.as_str()), "[CAN] {k} is not a networkd key");
    }
    assert_eq!(bit_rate(&can["BitRate"][0]), Some(1_000_000));
    let restart = span_ms(&can["RestartSec"][0]).expect("RestartSec is a time span");
    assert!(restart > 0.0 && restart <= 1000.0, "bus-off restart after {restart} ms");
    assert_eq!(bit_rate("500K"), Some(500_000));
    assert_eq!(span_ms("2min"), Some(120_000.0));
}

#[test]
fn the_zenoh_configs_load_and_notice_a_dead_peer_within_a_second() {
    for (file, mode) in [("router.json5", "router"), ("robot.json5", "client"), ("bench.json5", "client")] {
        let path = repo().join("deploy/zenoh").join(file);
        let config = zenoh::Config::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let get = |k: &str| config.get_json(k).unwrap_or_else(|e| panic!("{file} {k}: {e}"));
        assert_eq!(get("mode"), format!("\"{mode}\""), "{file}");
        assert_eq!(get("transport/link/tx/lease"), "1000", "{file}");
        assert_eq!(get("transport/link/tx/keep_alive"), "4", "{file}");
        assert_eq!(get("transport/unicast/lowlatency"), "true", "{file}");
        assert_eq!(get("scouting/multicast/enabled"), "false", "{file}");
    }
}

/// `bin` with `args`, as a client of the router at `router` with Zenoh config `config`.
fn client(bin: &Path, args: &[&str], config: &Path, router: &str) -> Command {
    let mut c = Command::new(bin);
    c.current_dir(repo()).args(args).arg("--zenoh-config").arg(config).arg("--connect").arg(router);
    c
}

fn rig_client(args: &[&str], config: &Path, router: &str) -> Command {
    client(Path::new(env!("CARGO_BIN_EXE_rig")), args, config, router)
}

fn deploy_zenoh(file: &str) -> PathBuf {
    repo().join("deploy/zenoh").join(file)
}

/// Which Zenoh config each process of the two-host recipe takes.
struct Configs {
    router: PathBuf,
    /// The robot's controller.
    robot: PathBuf,
    /// plant-sim on the bench PC.
    plant: PathBuf,
    /// `rig record` and `rig start` on the operator's PC.
    recorder: PathBuf,
    starter: PathBuf,
    /// plant-sim's flags for its config (`--insecure` for plain TCP).
    plant_flags: &'static [&'static str],
}

/// The two-host recipe of docs/src/hosts.md, "Two hosts", on loopback through `rig router` at
/// `router`: rig record on the operator's PC, plant-sim waiting for Start on the bench
/// PC, the controller on the robot; `rig start`; the controller exits when its plant
/// finishes; the recording replays.
fn two_hosts(dir: &Path, c: &Configs, router: &str, robot: &str) {
    let scenario = scenario_with(dir, &[("duration_s", "1.0")]);
    let mut procs = Procs::new(dir);
    let mut router_cmd = Command::new(env!("CARGO_BIN_EXE_rig"));
    router_cmd.arg("router").arg("--config").arg(&c.router).args(["--listen", router]);
    procs.spawn("router", &mut router_cmd);
    let rec = dir.join("rec.mcap");
    let (rec_s, scenario_s) = (rec.display().to_string(), scenario.display().to_string());
    let args = ["record", "--robot", robot, "--out", &rec_s, "--scenario", &scenario_s];
    procs.spawn("record", &mut rig_client(&args, &c.recorder, router));
    let mut plant = client(&sibling_binary("plant-sim"), &["--wait-for-start"], &c.plant, router);
    plant.args(c.plant_flags).args(["--robot", robot, "--scenario", &scenario_s]);
    procs.spawn("plant-sim", &mut plant);
    let mut controller = client(&sibling_binary("controller"), &["--controller", "fuzzy"], &c.robot, router);
    controller.args(["--robot", robot, "--scenario", &scenario_s]);
    procs.spawn("controller", &mut controller);
    // The recorder subscribes before the run starts.
    procs.wait_for_log("record", "recording", Duration::from_secs(30));
    let started = run_ok(&mut rig_client(&["start", "--robot", robot, "--timeout-s", "30"], &c.starter, router));
    assert!(started.contains(&format!("Start sent to {robot}: running")), "{started}");
    // The controller exits by itself when its plant finishes; so does the plant.
    assert!(procs.wait("plant-sim", Duration::from_secs(60)).success());
    let status = procs.wait("controller", Duration::from_secs(10));
    let said = procs.log("controller");
    assert!(status.success() && said.contains("the plant's run ended"), "{status}:\n{said}");
    procs.signal("record", libc::SIGINT);
    assert!(procs.wait("record", Duration::from_secs(10)).success());
    let replayed = run_ok(rig().arg("replay").arg(&rec));
    assert!(replayed.contains("through the fuzzy controller: all 1000 commands identical"), "{replayed}");
}

#[test]
fn two_hosts_through_a_plain_router_start_finish_record_and_replay() {
    let dir = scratch("deploy-two-hosts");
    let configs = Configs {
        router: deploy_zenoh("router.json5"),
        robot: deploy_zenoh("robot.json5"),
        plant: deploy_zenoh("bench.json5"),
        recorder: deploy_zenoh("bench.json5"),
        starter: deploy_zenoh("bench.json5"),
        plant_flags: &["--insecure"],
    };
    two_hosts(&dir, &configs, &format!("tcp/127.0.0.1:{}", free_port()), "two-hosts");
}

/// The shell lines of docs/src/hosts.md, "Two hosts", first recipe: the fenced `sh` blocks from the
/// section's start to the second recipe, comments removed.
fn readme_two_hosts_lines() -> Vec<String> {
    let page = std::fs::read_to_string(repo().join("docs/src/hosts.md")).unwrap();
    let section = page.split("\n## Two hosts\n").nth(1).expect("docs/src/hosts.md has a section \"Two hosts\"");
    let recipe = section.split("**Controller and can-bridge").next().unwrap();
    let mut lines = Vec::new();
    for block in recipe.split("```sh\n").skip(1) {
        let body = block.split("```").next().unwrap();
        for line in body.lines() {
            let line = line.split(" # ").next().unwrap().trim();
            if !line.is_empty() {
                lines.push(line.to_owned());
            }
        }
    }
    lines
}

/// docs/src/hosts.md, "Two hosts" as written, on loopback: `robot.local` is 127.0.0.1 and its port
/// a free one, and `/run/rig` (the router socket's directory) one of the test's;
/// `rig certs` runs in one directory and every other command in another
/// (so the configs' file names must not depend on the current directory), each
/// `certs/` argument naming the set from there; lines ending in `&` run in the
/// background; `rig record` is stopped with SIGINT (Ctrl-C) once plant-sim and the
/// controller have exited by themselves, before the replay.
#[test]
fn readme_two_hosts_runs_as_written_from_another_directory_than_the_certificates() {
    let dir = scratch("deploy-readme-two-hosts");
    let elsewhere = dir.join("elsewhere");
    std::fs::create_dir_all(&elsewhere).unwrap();
    let port = free_port().to_string();
    let lines = readme_two_hosts_lines();
    let wanted = ["rig certs", "rig router", "controller", "plant-sim", "rig record", "rig start", "rig replay"];
    for w in wanted {
        assert!(
            lines.iter().any(|l| l.starts_with(w)),
            "docs/src/hosts.md, \"Two hosts\" has no `{w}` line: {lines:?}"
        );
    }
    // The router's socket directory, as the recipe asks for /run/rig: the tester's, 0700.
    let run_rig = dir.join("run-rig");
    std::os::unix::fs::DirBuilderExt::mode(&mut std::fs::DirBuilder::new(), 0o700).create(&run_rig).unwrap();
    assert!(lines.iter().any(|l| l.contains("--unix-socket /run/rig/")), "{lines:?}");
    assert!(lines.iter().any(|l| l.starts_with("controller") && l.contains(".unix.json5")), "{lines:?}");
    let mut procs = Procs::new(&dir);
    let mut replayed = None;
    for line in &lines {
        let line = line
            .replace("robot.local:7447", &format!("127.0.0.1:{port}"))
            .replace("robot.local", "127.0.0.1")
            .replace("/run/rig/", &format!("{}/", run_rig.display()));
        let (line, background) = match line.strip_suffix('&') {
            Some(l) => (l.trim().to_owned(), true),
            None => (line, false),
        };
        let mut words = line.split_whitespace();
        let (program, first) = (words.next().unwrap(), line.split_whitespace().nth(1).unwrap_or(""));
        let certs = program == "rig" && first == "certs";
        let args: Vec<String> = words
            .map(|w| match w.strip_prefix("certs/") {
                Some(rest) if !certs => format!("../certs/{rest}"),
                _ => w.to_owned(),
            })
            .collect();
        let binary = match program {
            "rig" => PathBuf::from(env!("CARGO_BIN_EXE_rig")),
            other => sibling_binary(other),
        };
        let mut cmd = Command::new(binary);
        cmd.args(&args).current_dir(if certs { &dir } else { &elsewhere });
        let name = if program == "rig" { format!("rig-{first}") } else { program.to_owned() };
        match (background, first) {
            (true, _) => {
                procs.spawn(&name, &mut cmd);
                if name == "rig-record" {
                    // The recorder subscribes before the run starts.
                    procs.wait_for_log(&name, "recording", Duration::from_secs(30));
                }
            }
            (false, "replay") => {
                // The run is over when plant-sim and the controller exit by themselves.
                assert!(procs.wait("plant-sim", Duration::from_secs(120)).success(), "{}", procs.log("plant-sim"));
                let status = procs.wait("controller", Duration::from_secs(10));
                let said = procs.log("controller");
                assert!(status.success() && said.contains("the plant's run ended"), "{status}:\n{said}");
                procs.signal("rig-record", libc::SIGINT);
                assert!(procs.wait("rig-record", Duration::from_secs(10)).success(), "{}", procs.log("rig-record"));
                replayed = Some(run_ok(&mut cmd));
            }
            (false, _) => {
                let said = run_ok(&mut cmd);
                if first == "start" {
                    assert!(said.contains("Start sent to wheelbot: running"), "{said}");
                }
            }
        }
    }
    let replayed = replayed.expect("the recipe replays its recording");
    assert!(replayed.contains("through the fuzzy controller: all 5000 commands identical"), "{replayed}");
    assert!(elsewhere.join("run.mcap").is_file());
}

#[test]
fn rig_stop_ends_a_running_plant_and_rig_start_fails_clearly_without_one() {
    let dir = scratch("deploy-stop");
    let router = format!("tcp/127.0.0.1:{}", free_port());
    let robot = "stopped";
    let mut procs = Procs::new(&dir);
    let (router_config, bench) = (deploy_zenoh("router.json5"), deploy_zenoh("bench.json5"));
    let mut router_cmd = Command::new(env!("CARGO_BIN_EXE_rig"));
    router_cmd.arg("router").arg("--config").arg(&router_config).args(["--listen", &router]);
    procs.spawn("router", &mut router_cmd);
    // `--timeout-s` bounds the link to the router too: it must be up first.
    procs.wait_for_log("router", "listening", Duration::from_secs(30));
    let nobody = rig_client(&["start", "--robot", robot, "--timeout-s", "1"], &bench, &router).output().unwrap();
    let said = String::from_utf8_lossy(&nobody.stderr);
    assert!(!nobody.status.success() && said.contains("no plant answered Start"), "{said}");
    // A real-time plant with no controller runs its 5 s on held commands: stop it early.
    let args = ["--robot", robot, "--wait-for-start", "--realtime", "--insecure"];
    let mut plant = client(&sibling_binary("plant-sim"), &args, &bench, &router);
    procs.spawn("plant-sim", &mut plant);
    run_ok(&mut rig_client(&["start", "--robot", robot, "--timeout-s", "30"], &bench, &router));
    let stopped = run_ok(&mut rig_client(&["stop", "--robot", robot, "--timeout-s", "30"], &bench, &router));
    assert!(stopped.contains("Stop sent to stopped: stopped after"), "{stopped}");
    let steps: u64 = stopped.split("after ").nth(1).and_then(|s| s.split(' ').next()).unwrap().parse().unwrap();
    assert!(steps < 5000, "{stopped}");
    assert!(procs.wait("plant-sim", Duration::from_secs(10)).success());
}
