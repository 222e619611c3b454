//! The CAN path over vcan: the controller, can-bridge and emulated ODrive axes. Run
//! through `tests/vcan/run`.
//!
//! The comparisons with simulation run in lockstep (`rig hil --lockstep`), which makes
//! them independent of the guest's speed: a TCG guest pauses for tens to hundreds of
//! milliseconds when its host is busy. The safety rules run in real time, observed from
//! a separate CAN socket, with bounds set from timings measured in the guest.

use socketcan::tokio::CanSocket;
use socketcan::{CanFrame, EmbeddedFrame, Id};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use vcan_tests::{bin, free_ports, identities, repo, Proc};

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vcan-hil-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Every CANSimple frame seen on vcan0 from this test's own socket, with the time it
/// arrived: (t, node, cmd, payload).
type Seen = std::sync::Arc<std::sync::Mutex<Vec<(Instant, u8, u8, Vec<u8>)>>>;

fn watch_bus() -> Seen {
    let seen: Seen = Default::default();
    let s = seen.clone();
    let sock = CanSocket::open("vcan0").expect("vcan0 (run through tests/vcan/run)");
    tokio::spawn(async move {
        loop {
            match sock.read_frame().await {
                Ok(f) => {
                    if let (CanFrame::Data(_), Id::Standard(id)) = (&f, f.id()) {
                        let id = id.as_raw();
                        s.lock().unwrap().push((Instant::now(), (id >> 5) as u8, (id & 0x1F) as u8, f.data().to_vec()));
                    }
                }
                // A failed read is not the end of the bus: the watch goes on.
                Err(e) => {
                    eprintln!("watching vcan0: {e}");
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
            }
        }
    });
    seen
}

const SET_INPUT_VEL: u8 = 0x0D;
const SET_AXIS_STATE: u8 = 0x07;
const HEARTBEAT: u8 = 0x01;

fn f32_at(d: &[u8], at: usize) -> f32 {
    f32::from_le_bytes(d[at..at + 4].try_into().unwrap())
}

/// `deploy/can/bench.toml` with a command age limit of 0.5 s instead of 0.1 s: the
/// rules under test here (command timeout, heartbeat loss, drive errors) keep their
/// bench values, but in a loaded guest a command's round trip exceeds 100 ms often
/// enough that too few would be applied to get the wheels going.
fn safety_bench_config(dir: &Path) -> PathBuf {
    let mut bench: toml::Table =
        std::fs::read_to_string(repo().join("deploy/can/bench.toml")).unwrap().parse().unwrap();
    bench["bridge"].as_table_mut().unwrap().insert("max_command_age_s".into(), 0.5.into());
    let path = dir.join("bench-safety.toml");
    std::fs::write(&path, toml::to_string(&bench).unwrap()).unwrap();
    path
}

/// The controller, can-bridge and emulated drives (with `faults`) on vcan0.
struct Loop {
    drives: Proc,
    bridge: Proc,
    controller: Proc,
    /// The bridge's Zenoh endpoint.
    bridge_ep: String,
    /// The identities of the loop's processes (`rig certs`).
    ids: PathBuf,
}

fn start_loop(dir: &Path, robot: &str, faults: &[&str]) -> Loop {
    // The drives' own watchdog is off: a stop seen on the bus is then the bridge's, and
    // a guest stall while the bridge starts up cannot trip it.
    let mut vd = ["--can", "vcan0", "--encoder-period-s", "0.02", "--watchdog-s", "0"].map(str::to_owned).to_vec();
    for f in faults {
        vd.extend(["--fault".to_owned(), (*f).to_owned()]);
    }
    start_loop_with(dir, robot, &vd, &safety_bench_config(dir), &[])
}

/// [`start_loop`] with these `virtual-drive` arguments, bridge config and more
/// `can-bridge` arguments.
fn start_loop_with(dir: &Path, robot: &str, vd: &[String], bridge_config: &Path, bridge_args: &[&str]) -> Loop {
    start_loop_on(dir, robot, Proc::spawn(dir, "virtual-drive", vd), bridge_config, bridge_args)
}

/// The loop on drives already started (`drives`).
fn start_loop_on(dir: &Path, robot: &str, drives: Proc, bridge_config: &Path, bridge_args: &[&str]) -> Loop {
    let [bp, cp] = free_ports();
    let ep = |p: u16| format!("quic/127.0.0.1:{p}");
    let ids = identities(dir, robot);
    let common = |listen: u16, identity: &str| {
        vec![
            "--robot".to_owned(),
            robot.to_owned(),
            "--instance".to_owned(),
            "0".to_owned(),
            "--zenoh-config".to_owned(),
            ids.join(format!("{identity}.json5")).display().to_string(),
            "--listen".to_owned(),
            ep(listen),
        ]
    };
    let mut c = common(cp, "controller");
    c.extend(["--kind".into(), "kanayama".into(), "--scenario".into(), "deploy/scenarios/paper-hil.toml".into()]);
    let controller = Proc::spawn(dir, "controller", &c);
    // The bridge only once the controller listens, as `rig hil` starts them: a bridge
    // ready before any controller times out and idles the drives.
    wait_until_ready(&controller);
    let mut b = common(bp, "plant");
    b.extend([
        "--connect".into(),
        ep(cp),
        "--config".into(),
        bridge_config.display().to_string(),
        "--interface".into(),
        "vcan0".into(),
    ]);
    b.extend(bridge_args.iter().map(|a| (*a).to_owned()));
    let bridge = Proc::spawn(dir, "can-bridge", &b);
    Loop { drives, bridge, controller, bridge_ep: ep(bp), ids }
}

/// Waits until non-zero velocity set-points flow to both nodes.
async fn until_driving(seen: &Seen, l: &Loop) {
    let t0 = Instant::now();
    loop {
        let driving = {
            let s = seen.lock().unwrap();
            (0..2).all(|n| {
                s.iter().filter(|(_, node, cmd, d)| *node == n && *cmd == SET_INPUT_VEL && f32_at(d, 0) != 0.0).count()
                    >= 20
            })
        };
        if driving {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "wheels never driven; bridge log:\n{}\ncontroller log:\n{}",
            l.bridge.log_text(),
            l.controller.log_text()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

type Frames = [(Instant, u8, u8, Vec<u8>)];

/// When `node` was first sent zero velocity and then idle, after `since`.
fn zero_then_idle_in(s: &Frames, node: u8, since: Instant) -> Option<(Instant, Instant)> {
    let zero = s.iter().find(|(t, n, c, d)| *t >= since && *n == node && *c == SET_INPUT_VEL && f32_at(d, 0) == 0.0)?.0;
    let idle = s.iter().find(|(t, n, c, d)| *t >= zero && *n == node && *c == SET_AXIS_STATE && is_idle_request(d))?.0;
    Some((zero, idle))
}

fn zero_then_idle(seen: &Seen, node: u8, since: Instant) -> Option<(Instant, Instant)> {
    zero_then_idle_in(&seen.lock().unwrap(), node, since)
}

fn is_idle_request(d: &[u8]) -> bool {
    d[..4] == 1u32.to_le_bytes()
}

/// How long after `since` the bridge had `node` stopped: 0 if it already was (its last
/// state request before `since` was idle, and no non-zero set-point followed: a stop
/// the guest's stalls caused before the fault), else until zero-then-idle was sent.
fn ms_until_stopped(seen: &Seen, node: u8, since: Instant) -> Option<u128> {
    let s = seen.lock().unwrap();
    let to_node = |c: u8| s.iter().filter(move |(t, n, cmd, _)| *t < since && *n == node && *cmd == c);
    if let Some((t_idle, ..)) = to_node(SET_AXIS_STATE).next_back().filter(|(.., d)| is_idle_request(d)) {
        if !to_node(SET_INPUT_VEL).any(|(t, .., d)| t > t_idle && f32_at(d, 0) != 0.0) {
            return Some(0);
        }
    }
    zero_then_idle_in(&s, node, since).map(|(_, idle)| idle.duration_since(since).as_millis())
}

/// Non-zero set-points sent after `after`.
fn set_points_after(seen: &Seen, after: Instant) -> usize {
    let s = seen.lock().unwrap();
    s.iter().filter(|(t, _, c, d)| *t > after && *c == SET_INPUT_VEL && f32_at(d, 0) != 0.0).count()
}

/// The bridge's command timeout (100 ms in bench.toml) plus what the guest adds. Idle
/// after the last command, measured in the TCG guest over 20 runs of the three
/// real-time tests (two nodes each): quiet host min/p50/p90/max 101/106/135/182 ms;
/// with a CPU-bound process on one host core 92/143/231/337 ms. On
/// real hardware expect the timeout plus the bridge's 5 ms tick. Bound: the loaded
/// worst case with about 1.8× margin.
const KILL_BOUND_MS: u128 = 600;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killing_the_controller_stops_the_wheels_within_600_ms_of_its_last_command() {
    let dir = scratch("kill");
    let seen = watch_bus();
    let mut l = start_loop(&dir, "hil-kill", &[]);
    until_driving(&seen, &l).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    l.controller.kill9();
    let killed = Instant::now();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    // The last command the bridge forwarded: the last non-zero set-point.
    let last_cmd = seen
        .lock()
        .unwrap()
        .iter()
        .filter(|(_, _, c, d)| *c == SET_INPUT_VEL && f32_at(d, 0) != 0.0)
        .map(|(t, ..)| *t)
        .max()
        .unwrap();
    // A command the bridge had already received may still go out, within the command
    // timeout; none after that.
    assert!(last_cmd <= killed + Duration::from_millis(100), "set-points kept flowing after the kill");
    for node in [0, 1] {
        let (zero, idle) = zero_then_idle(&seen, node, last_cmd).unwrap_or_else(|| {
            panic!("node {node}: no zero-then-idle after the kill; bridge log:\n{}", l.bridge.log_text())
        });
        let ms = idle.duration_since(last_cmd).as_millis();
        assert!(zero <= idle && ms <= KILL_BOUND_MS, "node {node}: idle {ms} ms after the last command");
        eprintln!(
            "node {node}: zero velocity {} ms and idle {ms} ms after the last command",
            zero.duration_since(last_cmd).as_millis()
        );
    }
    // And the bridge stays quiet towards the drives: a dead controller is not hidden.
    let s = seen.lock().unwrap();
    let late = s
        .iter()
        .filter(|(t, _, c, _)| {
            *t > last_cmd + Duration::from_millis(KILL_BOUND_MS as u64 + 200)
                && (*c == SET_INPUT_VEL || *c == SET_AXIS_STATE)
        })
        .count();
    assert_eq!(late, 0, "commands to the drives after the stop");
    assert!(l.bridge.log_text().contains("to=Stopped(CommandTimeout)"), "{}", l.bridge.log_text());
    drop(l.drives);
}

/// Runs `forge-commands` with the Zenoh config `config` against the loop's bridge for
/// `secs` (and up to `wait_s` more until it saw a state); returns the states it saw.
async fn forge(dir: &Path, robot: &str, config: &Path, l: &Loop, secs: f64, wait_s: f64) -> u64 {
    let out = tokio::process::Command::new(bin("forge-commands"))
        .args(["--robot", robot, "--duration-s", &secs.to_string(), "--wait-for-state-s", &wait_s.to_string()])
        .arg("--zenoh-config")
        .arg(config)
        .args(["--connect", &l.bridge_ep])
        .stderr(std::fs::File::create(dir.join(format!("forge-{secs}.log"))).unwrap())
        .output()
        .await
        .unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "forge-commands failed: {said}");
    eprintln!("forge-commands with {}: {said}", config.display());
    said.split_whitespace().nth(2).and_then(|n| n.trim_end_matches(',').parse().ok()).unwrap_or(0)
}

/// With the controller dead and the wheels stopped, an attacker answers the bridge's
/// states with wheel commands and e-stop releases: with the run's observer
/// certificate, and with a `controller` certificate of another CA. No wheel moves (the
/// bus, seen from this test's own socket, carries no set-point from them). The same
/// attacker with the run's controller identity does move them: the check can fail.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_commands_without_the_controllers_identity_move_no_wheel() {
    let dir = scratch("forged");
    let robot = "hil-forged";
    let seen = watch_bus();
    let mut l = start_loop(&dir, robot, &[]);
    until_driving(&seen, &l).await;
    l.controller.kill9();
    // The bridge times the commands out and stops the wheels.
    tokio::time::sleep(Duration::from_millis(KILL_BOUND_MS as u64 + 400)).await;
    let stopped = Instant::now();
    std::fs::create_dir_all(dir.join("foreign")).unwrap();
    let foreign = identities(&dir.join("foreign"), robot);
    let (observer, impostor) = (l.ids.join("observer.json5"), foreign.join("controller.json5"));
    // Long enough for a QUIC handshake and a session in the slow guest, with two at once:
    // the observer keeps going until it saw states (its link is up, so the impostor's
    // could have been), for up to a minute.
    let (a, b) =
        tokio::join!(forge(&dir, robot, &observer, &l, 8.0, 60.0), forge(&dir, robot, &impostor, &l, 8.1, 0.0));
    assert!(a > 0, "the observer saw no state: it was not connected to the bridge");
    assert_eq!(b, 0, "a certificate of another CA connected");
    let moved = set_points_after(&seen, stopped);
    assert_eq!(moved, 0, "forged commands reached the wheels; bridge log:\n{}", l.bridge.log_text());
    controller_identity_moves_the_wheels(&dir, robot, &l.ids.join("controller.json5"), &l, &seen).await;
    drop(l.drives);
}

/// The positive control of a forgery test: `forge-commands` with the controller's own
/// identity (its config `config`) is obeyed, so a check that forged commands moved
/// nothing can fail.
async fn controller_identity_moves_the_wheels(dir: &Path, robot: &str, config: &Path, l: &Loop, seen: &Seen) {
    let before = Instant::now();
    forge(dir, robot, config, l, 8.0, 60.0).await;
    let moved = set_points_after(seen, before);
    assert!(
        moved > 0,
        "commands with the controller's identity ({}) moved nothing; bridge log:\n{}",
        config.display(),
        l.bridge.log_text()
    );
}

/// Waits until `controller` has linked and declared itself ready.
fn wait_until_ready(controller: &Proc) {
    let t0 = Instant::now();
    while !controller.log_text().contains("controller ready") {
        assert!(t0.elapsed() < Duration::from_secs(60), "controller never ready:\n{}", controller.log_text());
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The robot's own loop, as its services run it: `rig router` with its Unix socket
/// (`rig certs --router … --unix-socket`, the socket in /run: the guest's own tmpfs),
/// the controller and can-bridge linked through it, each proving its identity's
/// password. The controller drives the wheels through the socket; with it dead and the
/// wheels stopped, the observer's credentials on the same socket see the states and
/// move no wheel; the controller's credentials do move them (the check can fail).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn through_the_routers_unix_socket_the_controller_drives_and_another_identity_moves_no_wheel() {
    let dir = scratch("socket");
    let robot = "hil-socket";
    let seen = watch_bus();
    let run = PathBuf::from(format!("/run/vcan-hil-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&run);
    std::os::unix::fs::DirBuilderExt::mode(&mut std::fs::DirBuilder::new(), 0o700).create(&run).unwrap();
    let socket = run.join("router.sock");
    let [rp] = free_ports();
    let ids = dir.join("identities");
    let out = Command::new(bin("rig"))
        .args(["certs", "--robot", robot, "--router", &format!("quic/127.0.0.1:{rp}"), "--unix-socket"])
        .arg(&socket)
        .arg("--out")
        .arg(&ids)
        .output()
        .unwrap();
    assert!(out.status.success(), "rig certs: {}", String::from_utf8_lossy(&out.stderr));
    let config = |name: &str| ids.join(format!("{name}.json5")).display().to_string();
    let router =
        Proc::spawn_program(&dir, "router", &bin("rig"), &["router".into(), "--config".into(), config("router")]);
    let drives = Proc::spawn(
        &dir,
        "virtual-drive",
        &["--can", "vcan0", "--encoder-period-s", "0.02", "--watchdog-s", "0"].map(str::to_owned),
    );
    let node = |identity: &str| {
        ["--robot", robot, "--instance", "0", "--zenoh-config"].map(str::to_owned).into_iter().chain([config(identity)])
    };
    let mut c: Vec<String> = node("controller.unix").collect();
    c.extend(["--kind", "kanayama", "--scenario", "deploy/scenarios/paper-hil.toml"].map(str::to_owned));
    let controller = Proc::spawn(&dir, "controller", &c);
    wait_until_ready(&controller);
    let mut b: Vec<String> = node("plant.unix").collect();
    let bench = safety_bench_config(&dir).display().to_string();
    b.extend(["--config".to_owned(), bench, "--interface".to_owned(), "vcan0".to_owned()]);
    let bridge = Proc::spawn(&dir, "can-bridge", &b);
    let mut l = Loop { drives, bridge, controller, bridge_ep: format!("unixsock-stream/{}", socket.display()), ids };
    until_driving(&seen, &l).await;
    assert!(l.bridge.log_text().contains("unixsock-stream"), "the bridge's link: {}", l.bridge.log_text());
    l.controller.kill9();
    tokio::time::sleep(Duration::from_millis(KILL_BOUND_MS as u64 + 400)).await;
    let stopped = Instant::now();
    let observer = l.ids.join("observer.unix.json5");
    let saw = forge(&dir, robot, &observer, &l, 8.0, 60.0).await;
    assert!(saw > 0, "the observer saw no state through the socket; router log:\n{}", router.log_text());
    let moved = set_points_after(&seen, stopped);
    assert_eq!(moved, 0, "the observer's commands reached the wheels; bridge log:\n{}", l.bridge.log_text());
    controller_identity_moves_the_wheels(&dir, robot, &l.ids.join("controller.unix.json5"), &l, &seen).await;
    drop(l.drives);
    drop(router);
    let _ = std::fs::remove_dir_all(&run);
}

/// Writes a Linux CAN error frame (`linux/can/error.h`: class bits, data) on vcan0, as
/// a CAN controller's driver reports its error state.
async fn inject_error_frame(class: u32, data: &[u8]) {
    let sock = CanSocket::open("vcan0").unwrap();
    let err = socketcan::CanErrorFrame::new_error(class, data).unwrap();
    sock.write_frame(CanFrame::Error(err)).await.unwrap();
}

/// The bus itself, for every drive family (here ODrive's): error passive is reported
/// and stops nothing; bus-off stops every wheel within the drive-error bound and nothing
/// drives them while it lasts, commands or not; after the controller's restart the
/// fresh commands drive the wheels again. The bridge names each in its log and counts
/// them in its final counters.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bus_off_stops_every_wheel_and_after_the_restart_fresh_commands_drive_again() {
    const BUS_OFF_BOUND_MS: u128 = 150;
    let dir = scratch("bus-off");
    let seen = watch_bus();
    let mut l = start_loop(&dir, "hil-bus-off", &[]);
    until_driving(&seen, &l).await;
    // Error passive (CAN_ERR_CRTL, TX passive): reported, the wheels keep going.
    inject_error_frame(0x004, &[0, 0x20]).await;
    let passive = Instant::now();
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(set_points_after(&seen, passive) > 0, "error passive stopped the wheels");
    // Bus-off (CAN_ERR_BUSOFF).
    inject_error_frame(0x040, &[]).await;
    let off = Instant::now();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    for node in [0, 1] {
        let ms = ms_until_stopped(&seen, node, off)
            .unwrap_or_else(|| panic!("node {node} not stopped at bus-off; bridge log:\n{}", l.bridge.log_text()));
        assert!(ms <= BUS_OFF_BOUND_MS, "node {node} idle {ms} ms after the bus-off (bound {BUS_OFF_BOUND_MS} ms)");
        eprintln!("bus-off: node {node} idle {ms} ms after the error frame");
    }
    let during = set_points_after(&seen, off + Duration::from_millis(BUS_OFF_BOUND_MS as u64));
    assert_eq!(during, 0, "set-points during bus-off; bridge log:\n{}", l.bridge.log_text());
    // The restart (CAN_ERR_RESTARTED): fresh commands drive the wheels again.
    inject_error_frame(0x100, &[]).await;
    let restarted = Instant::now();
    let t0 = Instant::now();
    while set_points_after(&seen, restarted) == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "never driven again after the restart; bridge log:\n{}",
            l.bridge.log_text()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    eprintln!("bus-off: driven again {} ms after the restart", restarted.elapsed().as_millis());
    l.controller.kill9();
    l.bridge.terminate();
    let log = l.bridge.log_text();
    for said in ["CAN controller error state", "ErrorPassive", "CAN bus-off", "CAN controller restarted"] {
        assert!(log.contains(said), "{said:?} not in the bridge log:\n{log}");
    }
    assert!(log.contains("bus_off=1") && log.contains("restarts=1") && log.contains("error_passive=1"), "{log}");
}

async fn fault_stops_every_wheel(fault: &str, name: &str, bound_ms: u128) {
    let dir = scratch(name);
    let seen = watch_bus();
    let l = start_loop(&dir, &format!("hil-{name}"), &[fault]);
    // The fault comes 3 s after the axis is first driven (a stall may stop and restart
    // the wheels before); wait for the stop.
    let t0 = Instant::now();
    let stop = loop {
        let faulted_at = {
            let s = seen.lock().unwrap();
            match name {
                // The last heartbeat node 1 sent before it went silent.
                "heartbeat" => s
                    .iter()
                    .filter(|(_, n, c, _)| *n == 1 && *c == HEARTBEAT)
                    .map(|(t, ..)| *t)
                    .max()
                    .filter(|t| t.elapsed() > Duration::from_millis(1500)),
                // The first heartbeat of node 1 reporting an error.
                _ => s.iter().find(|(_, n, c, d)| *n == 1 && *c == HEARTBEAT && d[..4] != [0; 4]).map(|(t, ..)| *t),
            }
        };
        if let Some(t) = faulted_at {
            tokio::time::sleep(Duration::from_millis(bound_ms as u64 + 500)).await;
            break t;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(90),
            "{name}: fault never seen on the bus; drives log:\n{}",
            l.drives.log_text()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    // The wheels were driven before the fault.
    for node in [0, 1] {
        let driven = seen
            .lock()
            .unwrap()
            .iter()
            .any(|(t, n, c, d)| *t < stop && *n == node && *c == SET_INPUT_VEL && f32_at(d, 0) != 0.0);
        assert!(driven, "{name}: node {node} never driven before the fault; bridge log:\n{}", l.bridge.log_text());
    }
    for node in [0, 1] {
        let ms = ms_until_stopped(&seen, node, stop)
            .unwrap_or_else(|| panic!("{name}: node {node} not stopped; bridge log:\n{}", l.bridge.log_text()));
        assert!(ms <= bound_ms, "{name}: node {node} idle {ms} ms after the fault's evidence (bound {bound_ms} ms)");
        eprintln!("{name}: node {node} idle {ms} ms after the fault's evidence");
    }
    // The fault stays (a silent or erroring drive): nothing drives the wheels again.
    let late = set_points_after(&seen, stop + Duration::from_millis(bound_ms as u64));
    assert_eq!(late, 0, "{name}: set-points after the stop");
    assert!(l.bridge.log_text().contains("to=Stopped(Fault)"), "{}", l.bridge.log_text());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heartbeat_loss_stops_every_wheel() {
    // Three missed 100 ms periods after the last heartbeat, plus the bridge's tick and
    // the guest's stalls. Measured over 20 runs in the TCG guest: quiet host
    // min/p50/p90/max 301/305/310/310 ms, one host core loaded 301/313/334/356 ms; the
    // bound leaves 5× the worst seen beyond the 300 ms rule.
    fault_stops_every_wheel("heartbeat-stop:1@3", "heartbeat", 600).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drive_error_stops_every_wheel() {
    // The first heartbeat with the error, then zero and idle. Measured over 20 runs in
    // the TCG guest: quiet host min/p50/p90/max 1/5/8/9 ms, one host core loaded
    // 2/11/25/34 ms.
    fault_stops_every_wheel("axis-error:1@3", "drive-error", 150).await;
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

fn column(trace: &str, name: &str) -> Vec<f64> {
    let mut lines = trace.lines();
    let i = lines.next().unwrap().split(',').position(|h| h == name).unwrap();
    lines.map(|l| l.split(',').nth(i).unwrap().parse().unwrap()).collect()
}

fn rig(args: &[&str], out: &Path) -> std::process::Output {
    let out = Command::new(bin("rig")).current_dir(repo()).args(args).arg("--out").arg(out).output().unwrap();
    assert!(out.status.success(), "rig {} failed:\n{}", args.join(" "), String::from_utf8_lossy(&out.stderr));
    out
}

const PAPER_HIL: &str = "deploy/scenarios/paper-hil.toml";
const LOCKSTEP_BENCH: &str = "deploy/can/bench-lockstep.toml";

/// The unit in the last place of an f32 of magnitude `x` (an upper bound for every
/// f32 of magnitude ≤ `x`).
fn ulp_f32(x: f64) -> f64 {
    let f = x.abs() as f32;
    f64::from(f32::from_bits(f.to_bits() + 1) - f)
}

/// The largest difference that what the CAN path changes can make to the pose, for a
/// run whose trace is `t` (see `lockstep_through_can`).
struct QuantisationBound {
    position_m: f64,
    heading_rad: f64,
}

fn quantisation_bound(bench_file: &str, t: &str) -> QuantisationBound {
    let bench: toml::Table = std::fs::read_to_string(repo().join(bench_file)).unwrap().parse().unwrap();
    let odo = &bench["odometry"];
    let (r, big_r, d) = (
        odo["wheel_radius_m"].as_float().unwrap(),
        odo["half_track_m"].as_float().unwrap(),
        odo["p_offset_m"].as_float().unwrap(),
    );
    let gear =
        bench["wheel"].as_array().unwrap().iter().map(|w| w["gear_ratio"].as_float().unwrap()).fold(0.0, f64::max);
    let dt = column(t, "t")[1];
    // The angle each wheel turned over the run, from its commands: no position the
    // drive reports is larger.
    let turned = |c: &str| column(t, c).iter().map(|w| w.abs() * dt).sum::<f64>();
    let turned_rad = turned("omega_1").max(turned("omega_2"));
    let motor_turns_max = turned_rad * gear / std::f64::consts::TAU;
    let wheel = &bench["wheel"].as_array().unwrap()[0];
    let (encoder_rad, command_rad) = match wheel.get("drive").and_then(|d| d.as_str()) {
        None | Some("odrive") => {
            // Encoder estimates are f32 motor turns: the latest is off by at most half
            // an ulp; odometry integrates the differences of consecutive ones, so
            // earlier roundings cancel and only the latest one is left in the angle.
            let encoder_rad = 0.5 * ulp_f32(motor_turns_max) * std::f64::consts::TAU / gear;
            // Set-points are f32 motor turns/s: each is off by at most 2⁻²⁴ of itself,
            // and the drive integrates them, so over the run at most 2⁻²⁴ of the angle
            // turned (plus f64 roundings of gear ratio, direction and 2π, far smaller).
            (encoder_rad, (f64::from(f32::EPSILON) / 2.0 + 16.0 * f64::EPSILON) * turned_rad)
        }
        Some(_) => {
            // CANopen: positions (0x6064) are whole counts, so the latest is off by at
            // most half a count; set-points (0x60FF) are whole units of the drive's
            // velocity unit, each off by at most half a unit for one step, and the
            // drive integrates them: over the run at most half a unit times its length.
            let counts = wheel["counts_per_turn"].as_integer().map(|c| c as f64).unwrap();
            let unit_turns_s = match wheel["velocity_unit"].as_str().unwrap() {
                "rpm" => 1.0 / 60.0,
                "0.1rpm" => 1.0 / 600.0,
                _ => 1.0 / counts,
            };
            let t_run = column(t, "t").len() as f64 * dt;
            let to_wheel = std::f64::consts::TAU / gear;
            (0.5 / counts * to_wheel, 0.5 * unit_turns_s * t_run * to_wheel)
        }
    };
    let wheel_rad = encoder_rad + command_rad;
    // Model (2): the heading is r/(2R)·(φ_right − φ_left), so a wheel-angle error of
    // δφ on each side turns it by at most (r/R)·δφ. P moves by at most r·δφ with the
    // wheels and d·δθ around the axle, and a heading error displaces all later travel
    // by δθ per metre of P's path.
    let (x, y) = (column(t, "x"), column(t, "y"));
    let path_m: f64 = x.windows(2).zip(y.windows(2)).map(|(x, y)| (x[1] - x[0]).hypot(y[1] - y[0])).sum();
    let heading_rad = r / big_r * wheel_rad;
    QuantisationBound { position_m: r * wheel_rad + d * heading_rad + heading_rad * path_m, heading_rad }
}

/// The paper scenario (50 Hz, `deploy/scenarios/paper-hil.toml`) through the real CAN
/// path in lockstep (`rig hil --lockstep`: the emulated drives step one control period
/// per set of set-points; can-bridge, its codec, limits and odometry run as on a robot,
/// with the timeouts of `deploy/can/bench-lockstep.toml`) against `rig sim`, with the same
/// controller binary file:
///
/// * two HIL runs give byte-identical traces, however slow the guest;
/// * the HIL trace differs from the simulated one only by what the CAN path changes:
///   f32 set-points and encoder positions through a 9:1 gear with a mirrored side, and
///   odometry from the encoder positions. The bound on the pose is derived from that
///   quantisation alone ([`quantisation_bound`]); it holds only if the closed loop does
///   not amplify the difference, which is part of what is checked.
fn lockstep_through_can(kind: &str, candump: bool) {
    lockstep_through(kind, LOCKSTEP_BENCH, candump.then_some("tests/vcan/decode_cansimple.py"));
}

/// [`lockstep_through_can`] with the drives of `bench` (its emulation started by `rig
/// hil --virtual-drives`), the bus recorded and read by `decoder` if given.
fn lockstep_through(kind: &str, bench: &str, decoder: Option<&str>) {
    let candump = decoder.is_some();
    let profile = Path::new(bench).file_stem().unwrap().to_string_lossy().into_owned();
    let dir = scratch(&format!("lockstep-{kind}-{profile}"));
    let mut dump = candump.then(|| {
        Command::new("candump")
            .args(["-L", "vcan0"])
            .stdout(std::fs::File::create(dir.join("candump.log")).unwrap())
            .spawn()
            .expect("candump (can-utils)")
    });
    let sim = dir.join("sim");
    rig(&["sim", "--controller", kind, "--scenario", PAPER_HIL, "--robot", "ls-sim"], &sim);
    let hil = [dir.join("hil-1"), dir.join("hil-2")];
    for out in &hil {
        let args = [
            "hil",
            "--lockstep",
            "--can",
            "vcan0",
            "--virtual-drives",
            "--bridge-config",
            bench,
            "--controller",
            kind,
            "--robot",
            "ls-can",
        ];
        rig(&args, out);
    }
    if let Some(c) = &mut dump {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(c.id() as i32, libc::SIGINT) };
        let _ = c.wait();
    }
    let (s_sim, s_hil) = (summary(&sim), summary(&hil[0]));
    assert_eq!(s_sim["controller_binary"], s_hil["controller_binary"], "the same controller binary file");
    assert_eq!((&s_hil["transport"], &s_hil["clock"]), (&"can:vcan0".into(), &"lockstep".into()));
    let read = |d: &Path| std::fs::read_to_string(d.join("trace.csv")).unwrap();
    let (ts, th) = (read(&sim), read(&hil[0]));
    assert!(th == read(&hil[1]), "{kind}: two lockstep HIL runs gave different traces");
    assert_eq!(column(&th, "t"), column(&ts, "t"), "{kind}: the same steps at the same times");

    let b = quantisation_bound(bench, &th);
    let worst = |c: &str| column(&th, c).iter().zip(column(&ts, c)).map(|(h, s)| (h - s).abs()).fold(0.0, f64::max);
    let (dx, dy, dtheta) = (worst("x"), worst("y"), worst("theta"));
    eprintln!(
        "{kind} ({profile}): |HIL − sim| x {dx:.2e} m, y {dy:.2e} m, θ {dtheta:.2e} rad; bound {:.2e} m, {:.2e} rad",
        b.position_m, b.heading_rad
    );
    assert!(dx.hypot(dy) <= b.position_m, "{kind}: position departs from simulation by {dx}, {dy} m");
    assert!(dtheta <= b.heading_rad, "{kind}: heading departs from simulation by {dtheta} rad");
    // Not a trace that merely matches itself: the controller moved the robot.
    assert!(column(&th, "omega_1").iter().any(|w| w.abs() > 1.0), "{kind}: the wheels never turned");

    if bench != LOCKSTEP_BENCH {
        // A CANopen profile: the bring-up in CiA 301's order, read by the test's own
        // decoder (not the bridge's codec).
        let Some(decoder) = decoder else { return };
        let decoded = Command::new("python3").arg(repo().join(decoder)).arg(dir.join("candump.log")).output().unwrap();
        let text = String::from_utf8_lossy(&decoded.stdout);
        assert!(decoded.status.success(), "{profile}: bus log: {text}{}", String::from_utf8_lossy(&decoded.stderr));
        assert!(text.contains("bring-up in order"), "{profile}: {text}");
        return;
    }
    if candump {
        let decoded = Command::new("python3")
            .arg(repo().join("tests/vcan/decode_cansimple.py"))
            .arg(dir.join("candump.log"))
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&decoded.stdout);
        assert!(
            decoded.status.success(),
            "candump log is not valid CANSimple: {}{}",
            text,
            String::from_utf8_lossy(&decoded.stderr)
        );
        for want in [
            "node 0 Heartbeat",
            "node 1 Heartbeat",
            "node 0 Get_Encoder_Estimates",
            "node 1 Set_Input_Vel",
            "node 0 Set_Axis_State",
            "all valid CANSimple",
        ] {
            assert!(text.contains(want), "decoder saw no {want}:\n{text}");
        }
    }
}

#[test]
fn conventional_gains_through_can_in_lockstep_are_deterministic_and_within_the_quantisation_bound_of_simulation() {
    lockstep_through_can("conventional", false);
}

#[test]
fn fuzzy_gains_through_can_in_lockstep_are_deterministic_and_within_the_quantisation_bound_of_simulation() {
    lockstep_through_can("fuzzy", true);
}

#[test]
fn kanayama_through_can_in_lockstep_is_deterministic_and_within_the_quantisation_bound_of_simulation() {
    lockstep_through_can("kanayama", false);
}

const CIA402_BENCH: &str = "deploy/can/bench-cia402.toml";
const ZLAC_BENCH: &str = "deploy/can/bench-zlac8015d.toml";
const CANOPEN_DECODER: &str = "tests/vcan/decode_canopen.py";

// One law per CANopen profile: the codec, the drive's state machine and the bus carry
// each law's numbers alike, and the three laws' parity over CAN is the ODrive tests'.
// Each run costs a minute or two in the TCG guest.

#[test]
fn fuzzy_gains_through_cia402_drives_in_lockstep_are_deterministic_and_within_their_quantisation_bound() {
    lockstep_through("fuzzy", CIA402_BENCH, Some(CANOPEN_DECODER));
}

#[test]
fn fuzzy_gains_through_a_zlac8015d_in_lockstep_are_deterministic_and_within_their_quantisation_bound() {
    lockstep_through("fuzzy", ZLAC_BENCH, Some(CANOPEN_DECODER));
}

/// The paper scenario through the CAN path in real time, with Kanayama's law (the
/// paper's fuzzy SMC has almost no delay margin, which the guest's loop exceeds) and
/// `bench-vm.toml`, whose command timeouts ride out the guest's stalls. How well it
/// tracks depends on the host's load, so that is printed, not asserted; asserted is
/// what the guest cannot change: the run ends with a verdict that agrees with its exit
/// status (a stall long enough for a wheel command past `[safety]` makes it diverged,
/// stopped by the rig; one that leaves a hole in the states, incomplete), reports itself as a real-time CAN run of the same controller
/// binary, and its every row is a step of the scenario.
#[test]
fn a_real_time_run_through_can_completes_and_reports_its_tracking() {
    real_time_run("deploy/can/bench-vm.toml");
}

/// [`a_real_time_run_through_can_completes_and_reports_its_tracking`] with the CiA 402
/// drives of `bench-cia402.toml`, their emulation started by `rig hil`.
#[test]
fn a_real_time_run_through_cia402_drives_completes_and_reports_its_tracking() {
    real_time_run(CIA402_BENCH);
}

/// The same with the ZLAC8015D of `bench-zlac8015d.toml`.
#[test]
fn a_real_time_run_through_a_zlac8015d_completes_and_reports_its_tracking() {
    real_time_run(ZLAC_BENCH);
}

fn real_time_run(bench: &str) {
    let profile = Path::new(bench).file_stem().unwrap().to_string_lossy().into_owned();
    let dir = scratch(&format!("realtime-{profile}"));
    let (sim, hil) = (dir.join("sim"), dir.join("hil"));
    rig(&["sim", "--controller", "kanayama", "--scenario", PAPER_HIL, "--robot", "rt-sim"], &sim);
    let args = ["hil", "--can", "vcan0", "--virtual-drives", "--controller", "kanayama", "--robot", "rt-can"];
    // A loaded host can stall the guest long enough for a wheel command past [safety]:
    // the rig then stops the run as diverged; or for a hole in the states, which makes
    // it incomplete. Either way the run ends with a verdict that agrees with the exit
    // status.
    let out = Command::new(bin("rig"))
        .current_dir(repo())
        .args([&args[..], &["--bridge-config", bench]].concat())
        .arg("--out")
        .arg(&hil)
        .output()
        .unwrap();
    let code = out.status.code();
    let log = |f: &str| std::fs::read_to_string(hil.join(f)).unwrap_or_default();
    // A stall of the guest can also leave a hole in the record (incomplete, and said so).
    let hole = code == Some(4) && log("summary.json").contains("no step recorded for");
    assert!(
        matches!(code, Some(0 | 3 | 5)) || hole,
        "rig hil: {code:?}\n{}\ncan-bridge.log:\n{}\nvirtual-drive.log:\n{}",
        String::from_utf8_lossy(&out.stderr),
        log("can-bridge.log"),
        log("virtual-drive.log")
    );
    let (s_sim, s_hil) = (summary(&sim), summary(&hil));
    let outcome = s_hil["verdict"]["outcome"].as_str().unwrap().to_owned();
    assert_eq!(code == Some(0), outcome == "tracked", "exit status and verdict agree: {code:?}, {outcome}");
    assert_eq!(s_sim["controller_binary"], s_hil["controller_binary"], "the same controller binary file");
    assert_eq!((&s_hil["transport"], &s_hil["clock"]), (&"can:vcan0".into(), &"realtime".into()));
    let read = |d: &Path| std::fs::read_to_string(d.join("trace.csv")).unwrap();
    let (ts, th) = (read(&sim), read(&hil));
    let (t_sim, t_hil) = (column(&ts, "t"), column(&th, "t"));
    // The last row is the state that reached the scenario's end: after the last period
    // (late after a stall), or before it in an incomplete run.
    let steps = &t_hil[..t_hil.len().saturating_sub(1)];
    assert!(!t_hil.is_empty() && steps.iter().all(|t| (0.0..=5.0).contains(t)), "rows outside the scenario");
    let err = |t: &str| column(t, "x_e").iter().zip(column(t, "y_e")).map(|(x, y)| x.hypot(y)).collect::<Vec<_>>();
    let (e_sim, e_hil) = (err(&ts), err(&th));
    let worst = t_hil
        .iter()
        .zip(&e_hil)
        .filter(|(t, _)| **t >= 1.5)
        .map(|(t, e)| (e - e_sim[t_sim.partition_point(|s| s < t).min(t_sim.len() - 1)]).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "measurement: real-time HIL in the guest ({profile}): verdict {outcome}, {} of {} rows, largest |e_hil − \
         e_sim| after 1.5 s {worst:.4} m, final error {:.4} m (simulation {:.4} m)",
        t_hil.len(),
        t_sim.len(),
        e_hil.last().unwrap(),
        e_sim.last().unwrap()
    );
}

/// The paper scenario at 100 Hz with a 20 ms actuation delay (`[plant.latency]`, which
/// the lockstep drives add in virtual time) and, if `horizon_s` is given, the
/// controller's fixed-horizon compensation; written into `dir`.
fn delayed_scenario(dir: &Path, horizon_s: Option<f64>) -> PathBuf {
    let mut s: toml::Table = std::fs::read_to_string(repo().join(PAPER_HIL)).unwrap().parse().unwrap();
    s["timing"].as_table_mut().unwrap().insert("control_period_s".into(), 0.01.into());
    let mut fuzzy = s["controller"]["fuzzy"].as_table().unwrap().clone();
    for which in ["s1", "s2"] {
        let rel = fuzzy[which].as_str().unwrap().to_owned();
        let abs = repo().join("deploy/scenarios").join(rel);
        fuzzy.insert(which.into(), abs.display().to_string().into());
    }
    let ctrl = s["controller"].as_table_mut().unwrap();
    ctrl.insert("fuzzy".into(), fuzzy.into());
    if let Some(h) = horizon_s {
        let latency: toml::Table = format!("mode = \"fixed\"\nhorizon_s = {h}\n").parse().unwrap();
        ctrl.insert("latency".into(), latency.into());
    }
    let latency: toml::Table = "actuation_delay_s = 0.02\nactuation_jitter_s = 0.0\nseed = 0\n".parse().unwrap();
    s["plant"].as_table_mut().unwrap().insert("latency".into(), latency.into());
    let path = dir.join("delayed.toml");
    std::fs::write(&path, toml::to_string(&s).unwrap()).unwrap();
    path
}

/// The largest distance of P from the reference over the last second, the reference
/// taken from `undelayed` (the same scenario without delay or prediction, whose
/// x_r, y_r are the reference at the state's time).
fn last_second_error_m(trace: &str, undelayed: &str) -> f64 {
    let (t, x, y) = (column(trace, "t"), column(trace, "x"), column(trace, "y"));
    let (tu, xr, yr) = (column(undelayed, "t"), column(undelayed, "x_r"), column(undelayed, "y_r"));
    assert_eq!(t, tu, "the same steps");
    let end = *t.last().unwrap();
    (0..t.len())
        .filter(|&i| t[i] >= end - 1.0)
        .map(|i| (x[i] - xr[i]).hypot(y[i] - yr[i]))
        .map(|e| if e.is_finite() { e } else { f64::INFINITY })
        .fold(0.0, f64::max)
}

/// In lockstep at 100 Hz with a 20 ms actuation delay added by the emulated drives,
/// the fuzzy controller with a 20 ms prediction horizon tracks the paper scenario
/// through can-bridge and the drives: within 3 cm over the last second, and two runs
/// give the same bytes.
#[test]
fn a_20_ms_delay_over_can_in_lockstep_is_tracked_by_the_compensated_fuzzy_controller() {
    let dir = scratch("delay-on");
    let scenario = delayed_scenario(&dir, Some(0.02));
    let scenario = scenario.to_str().unwrap();
    let undelayed_dir = dir.join("undelayed");
    // The reference: the same scenario in process, without delay.
    let mut s: toml::Table = std::fs::read_to_string(scenario).unwrap().parse().unwrap();
    s["plant"].as_table_mut().unwrap().remove("latency");
    s["controller"].as_table_mut().unwrap().remove("latency");
    let undelayed = dir.join("undelayed.toml");
    std::fs::write(&undelayed, toml::to_string(&s).unwrap()).unwrap();
    let u = undelayed.to_str().unwrap();
    rig(&["sim", "--in-process", "--controller", "fuzzy", "--scenario", u], &undelayed_dir);
    let hil = [dir.join("hil-1"), dir.join("hil-2")];
    for out in &hil {
        let args = ["hil", "--lockstep", "--can", "vcan0", "--virtual-drives", "--controller", "fuzzy"];
        rig(&[&args[..], &["--robot", "delay-on", "--scenario", scenario]].concat(), out);
    }
    let read = |d: &Path| std::fs::read_to_string(d.join("trace.csv")).unwrap();
    let th = read(&hil[0]);
    assert!(th == read(&hil[1]), "two delayed lockstep HIL runs gave different traces");
    let s = summary(&hil[0]);
    assert_eq!(s["verdict"]["outcome"], "tracked", "{:#}", s["verdict"]);
    let err = last_second_error_m(&th, &read(&undelayed_dir));
    // The same scenario in simulation, for comparison (plant-sim adds the same delay).
    let sim = dir.join("sim");
    rig(&["sim", "--in-process", "--controller", "fuzzy", "--scenario", scenario], &sim);
    let err_sim = last_second_error_m(&read(&sim), &read(&undelayed_dir));
    eprintln!("measurement: 100 Hz, 20 ms delay, compensated, over CAN in lockstep: error over the last second {err:.4} m (simulation {err_sim:.4} m)");
    assert!(err < 0.03, "compensated error over the last second through CAN: {err} m");
}

/// The same without compensation: the run diverges, the rig engages the e-stop, the
/// bridge stops the wheels (zero, then idle, then the drive's e-stop, seen on the bus
/// from this test's own socket) and `rig hil` exits with the diverged status.
#[tokio::test]
async fn a_20_ms_delay_over_can_in_lockstep_diverges_uncompensated_and_the_rig_stops_the_wheels() {
    let dir = scratch("delay-off");
    let scenario = delayed_scenario(&dir, None);
    let seen = watch_bus();
    let start = Instant::now();
    let scenario = scenario.display().to_string();
    let args = ["--controller", "fuzzy", "--robot", "delay-off", "--scenario", &scenario];
    let s = hil_stopped_by_the_rigs_estop(&args, &dir.join("hil")).await;
    assert_eq!(s["verdict"]["outcome"], "diverged", "{:#}", s["verdict"]);
    let t_cross = s["verdict"]["crossing"]["t_s"].as_f64().unwrap();
    assert!(t_cross < 4.0, "crossed at {t_cross} s");
    tokio::time::sleep(Duration::from_millis(200)).await;
    let frames = seen.lock().unwrap().clone();
    for node in [0u8, 1] {
        // After the last non-zero set-point: zero, then idle, then the drive's e-stop.
        let (zero, idle) = stopped_after_driving(&frames, node, start);
        assert!(zero <= idle);
        let estop = frames.iter().any(|(t, n, c, _)| *t >= idle && *n == node && *c == ESTOP);
        assert!(estop, "node {node}: no e-stop frame after the idle request");
    }
}

const ESTOP: u8 = 0x02;

/// The paper scenario with fuzzy gains in real time through the CAN path, with the
/// horizon following the loop delay the bridge measures (`mode = "measured"`, p50),
/// and `rig sim --latency-from` that run. In the TCG guest the loop delay (encoder
/// period, CAN, Zenoh, and the guest's pauses) is tens of milliseconds with a tail past
/// 90 ms, and the fuzzy loop diverges within a fraction of a second at every horizon
/// tried (docs/src/model.md, "Delay compensation"), so its tracking is printed, not
/// asserted; asserted is what holds in every run: the run ends with a verdict (a
/// diverging one stopped by the rig with the diverged status) that agrees with the exit
/// status, and a delay the bridge reports is its own clock's, which the simulator takes.
#[test]
fn a_real_time_fuzzy_run_over_can_with_a_measured_horizon_reports_its_delay_and_verdict() {
    let dir = scratch("realtime-measured");
    let mut s: toml::Table = std::fs::read_to_string(repo().join(PAPER_HIL)).unwrap().parse().unwrap();
    let mut fuzzy = s["controller"]["fuzzy"].as_table().unwrap().clone();
    for which in ["s1", "s2"] {
        let abs = repo().join("deploy/scenarios").join(fuzzy[which].as_str().unwrap());
        fuzzy.insert(which.into(), abs.display().to_string().into());
    }
    let latency: toml::Table = "mode = \"measured\"\npercentile = 50\nhorizon_s = 0.02\n".parse().unwrap();
    let ctrl = s["controller"].as_table_mut().unwrap();
    ctrl.insert("fuzzy".into(), fuzzy.into());
    ctrl.insert("latency".into(), latency.into());
    let scenario = dir.join("measured.toml");
    std::fs::write(&scenario, toml::to_string(&s).unwrap()).unwrap();
    let (hil, sim) = (dir.join("hil"), dir.join("sim"));
    let run = |args: &[&str], out: &Path| {
        let o = Command::new(bin("rig"))
            .current_dir(repo())
            .args(args)
            .arg("--scenario")
            .arg(&scenario)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        let code = o.status.code();
        assert!(matches!(code, Some(0 | 3 | 5)), "rig {args:?}: {code:?}\n{}", String::from_utf8_lossy(&o.stderr));
        code
    };
    let code = run(
        &[
            "hil",
            "--can",
            "vcan0",
            "--virtual-drives",
            "--controller",
            "fuzzy",
            "--robot",
            "rt-meas",
            "--bridge-config",
            "deploy/can/bench-vm.toml",
        ],
        &hil,
    );
    let h = summary(&hil);
    let outcome = h["verdict"]["outcome"].as_str().unwrap().to_owned();
    assert_eq!(code == Some(0), outcome == "tracked", "exit status and verdict agree: {code:?}, {outcome}");
    let d = &h["loop_delay"];
    // A run stopped before the bridge applied a command has no delay to report.
    if d.is_null() {
        eprintln!(
            "measurement: real-time fuzzy HIL in the guest: verdict {outcome} ({}), no command applied",
            h["verdict"]["reason"]
        );
        return;
    }
    assert_eq!((&d["measured_by"], &d["clock"]), (&"can_bridge".into(), &"monotonic".into()), "{h:#}");
    assert!(hil.join("loop_delay.csv").is_file());
    let bins: Vec<String> = d["histogram"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| format!("{:.1}: {}", b["lo_us"].as_f64().unwrap() / 1e3, b["count"]))
        .collect();
    eprintln!(
        "measurement: real-time fuzzy HIL in the guest, loop delay histogram (bin from ms: commands): {}",
        bins.join(", ")
    );
    let code_sim =
        run(&["sim", "--in-process", "--controller", "fuzzy", "--latency-from", hil.to_str().unwrap()], &sim);
    let s = summary(&sim);
    let ds = &s["loop_delay"];
    eprintln!(
        "measurement: real-time fuzzy HIL in the guest, measured horizon: verdict {outcome} ({}), loop delay \
         p50/p90/p99/max {:.1}/{:.1}/{:.1}/{:.1} ms over {} commands, RMS position error {:.3} m; \
         rig sim --latency-from it: verdict {} (exit {code_sim:?}), simulated delay p50/p99 {:.1}/{:.1} ms, RMS {:.3} m",
        h["verdict"]["reason"],
        d["p50_us"].as_f64().unwrap() / 1e3,
        d["p90_us"].as_f64().unwrap() / 1e3,
        d["p99_us"].as_f64().unwrap() / 1e3,
        d["max_us"].as_f64().unwrap() / 1e3,
        d["samples"],
        h["rms_position_error_m"].as_f64().unwrap_or(f64::NAN),
        s["verdict"]["outcome"],
        ds["p50_us"].as_f64().unwrap_or(f64::NAN) / 1e3,
        ds["p99_us"].as_f64().unwrap_or(f64::NAN) / 1e3,
        s["rms_position_error_m"].as_f64().unwrap_or(f64::NAN),
    );
}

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

/// The paper scenario at 50 Hz for 20 s (1000 steps), fuzzy paths made absolute.
fn long_scenario(dir: &Path) -> PathBuf {
    let mut s: toml::Table = std::fs::read_to_string(repo().join(PAPER_HIL)).unwrap().parse().unwrap();
    s["timing"].as_table_mut().unwrap().insert("duration_s".into(), 20.0.into());
    let mut fuzzy = s["controller"]["fuzzy"].as_table().unwrap().clone();
    for which in ["s1", "s2"] {
        let abs = repo().join("deploy/scenarios").join(fuzzy[which].as_str().unwrap());
        fuzzy.insert(which.into(), abs.display().to_string().into());
    }
    s["controller"].as_table_mut().unwrap().insert("fuzzy".into(), fuzzy.into());
    let path = dir.join("long.toml");
    std::fs::write(&path, toml::to_string(&s).unwrap()).unwrap();
    path
}

/// SIGINT, SIGTERM and SIGKILL to `rig hil` while the wheels turn: rig exits 130 / 143
/// (or dies), the bus shows zero then idle for both drives after the signal (the
/// bridge stops them as it exits, also when rig was killed: it gets SIGTERM when rig
/// dies), and no process of the run is alive 2 s later. The runs are in lockstep
/// through the CAN path, so the wheels turn steadily whatever the guest's load (a
/// real-time run in a loaded guest may diverge, and be stopped, before the signal).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_signal_to_rig_hil_stops_the_wheels_and_leaves_no_process() {
    for (signal, status, robot) in [
        (libc::SIGINT, Some(130), "hil-sigint"),
        (libc::SIGTERM, Some(143), "hil-sigterm"),
        (libc::SIGKILL, None, "hil-sigkill"),
    ] {
        let dir = scratch(robot);
        let scenario = long_scenario(&dir);
        let seen = watch_bus();
        let mut child = tokio::process::Command::new(bin("rig"))
            .current_dir(repo())
            .args(["hil", "--lockstep", "--can", "vcan0", "--virtual-drives", "--controller", "kanayama"])
            .args(["--robot", robot, "--bridge-config", "deploy/can/bench-lockstep.toml", "--scenario"])
            .arg(&scenario)
            .arg("--out")
            .arg(dir.join("hil"))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        while set_points_after(&seen, t0) < 20 {
            if let Some(status) = child.try_wait().unwrap() {
                let out = child.wait_with_output().await.unwrap();
                panic!(
                    "{robot}: rig hil ended ({status}) before the signal:\n{}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            assert!(t0.elapsed() < Duration::from_secs(120), "{robot}: the wheels were never driven");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let pids = run_processes(robot);
        let signalled = Instant::now();
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(child.id().unwrap() as i32, signal) };
        let out = child.wait_with_output().await.unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), status, "{robot}: {stderr}");
        let deadline = Instant::now() + Duration::from_secs(2);
        while !run_processes(robot).is_empty() {
            assert!(Instant::now() < deadline, "{robot}: {:?} (of {pids:?}) alive 2 s later", run_processes(robot));
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
        for node in [0, 1] {
            // Zero then idle after the signal (0: the bridge had already stopped it).
            let ms = ms_until_stopped(&seen, node, signalled)
                .unwrap_or_else(|| panic!("{robot}: node {node}: no zero then idle after the signal\n{stderr}"));
            eprintln!("{robot}: node {node} stopped {ms} ms after the signal");
        }
        if status.is_some() {
            let s = summary(&dir.join("hil"));
            assert_eq!(s["verdict"]["outcome"], "incomplete", "{robot}: {:#}", s["verdict"]);
        }
    }
}

/// The Python of the venv tests/vcan/setup makes (eclipse-zenoh), for controller
/// programs.
fn controller_python() -> String {
    let p = repo().join("target/tmp/vcan-py/bin/python");
    assert!(p.exists(), "{} is missing: run tests/vcan/setup", p.display());
    p.display().to_string()
}

/// A controller of the user's own (the Python SDK's Kanayama example,
/// `--controller-cmd`) through the real CAN path in lockstep: two runs byte-identical,
/// within the quantisation bound of the built-in Kanayama law in simulation, tracked.
#[test]
fn a_python_controller_program_in_lockstep_over_can_tracks_as_the_built_in_law_in_simulation() {
    let dir = scratch("program-lockstep");
    let sim = dir.join("sim");
    rig(&["sim", "--controller", "kanayama", "--scenario", PAPER_HIL, "--robot", "pg-sim"], &sim);
    let cmd = format!("{} {}", controller_python(), repo().join("python/examples/kanayama.py").display());
    let hil = [dir.join("hil-1"), dir.join("hil-2")];
    for out in &hil {
        rig(
            &["hil", "--lockstep", "--can", "vcan0", "--virtual-drives", "--controller-cmd", &cmd, "--robot", "pg-can"],
            out,
        );
    }
    let s = summary(&hil[0]);
    assert_eq!((&s["verdict"]["outcome"], &s["controller"]), (&"tracked".into(), &"program".into()), "{s:#}");
    assert_eq!(s["steps"], 250);
    let read = |d: &Path| std::fs::read_to_string(d.join("trace.csv")).unwrap();
    let (ts, th) = (read(&sim), read(&hil[0]));
    assert!(th == read(&hil[1]), "two lockstep HIL runs of the program gave different traces");
    assert_eq!(column(&th, "t"), column(&ts, "t"), "the same steps at the same times");
    let b = quantisation_bound(LOCKSTEP_BENCH, &th);
    let worst = |c: &str| column(&th, c).iter().zip(column(&ts, c)).map(|(h, s)| (h - s).abs()).fold(0.0, f64::max);
    let (dx, dy, dtheta) = (worst("x"), worst("y"), worst("theta"));
    eprintln!("program: |HIL − sim| x {dx:.2e} m, y {dy:.2e} m, θ {dtheta:.2e} rad; bound {:.2e} m", b.position_m);
    assert!(dx.hypot(dy) <= b.position_m && dtheta <= b.heading_rad, "the program's HIL run departs from simulation");
}

/// A controller program that commands 10⁶ rad/s after 50 steps: `rig hil` judges the
/// command itself, engages the e-stop, and the bridge sends each drive zero then idle.
#[tokio::test]
async fn a_controller_program_commanding_huge_speeds_is_stopped_by_the_rigs_estop() {
    let dir = scratch("program-huge");
    let seen = watch_bus();
    let start = Instant::now();
    let cmd = format!("{} {} huge 50", controller_python(), repo().join("tests/controllers/minimal.py").display());
    let s = hil_stopped_by_the_rigs_estop(&["--robot", "pg-huge", "--controller-cmd", &cmd], &dir.join("hil")).await;
    assert_eq!(s["verdict"]["crossing"]["bound"], "safety.max_wheel_speed_rad_s", "{:#}", s["verdict"]);
    tokio::time::sleep(Duration::from_millis(200)).await;
    let frames = seen.lock().unwrap().clone();
    for node in [0u8, 1] {
        stopped_after_driving(&frames, node, start);
    }
}

/// `rig hil --lockstep` with the emulated drives and `args` into `out`, which must end
/// diverged (exit 3) with the rig's e-stop engaged: its summary.
async fn hil_stopped_by_the_rigs_estop(args: &[&str], out: &Path) -> serde_json::Value {
    let run = tokio::process::Command::new(bin("rig"))
        .current_dir(repo())
        .args(["hil", "--lockstep", "--can", "vcan0", "--virtual-drives"])
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .await
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(3), "rig hil must exit with the diverged status:\n{stderr}");
    assert!(stderr.contains("e-stop engaged"), "{stderr}");
    summary(out)
}

/// When `node` got zero, then idle, after its last non-zero set-point since `start`
/// (it must have been driven, and stopped).
fn stopped_after_driving(frames: &Frames, node: u8, start: Instant) -> (Instant, Instant) {
    let last_moving = frames
        .iter()
        .filter(|(t, n, c, d)| *t >= start && *n == node && *c == SET_INPUT_VEL && f32_at(d, 0) != 0.0)
        .map(|(t, ..)| *t)
        .next_back()
        .expect("the wheels were driven");
    zero_then_idle_in(frames, node, last_moving)
        .unwrap_or_else(|| panic!("node {node}: no zero-then-idle after the last non-zero set-point"))
}

/// `rig hil` on emulated CiA 402 drives that do not come up: the run ends non-zero
/// within the bridge's start-up timeouts (never a hang), drives nothing, and the
/// bridge's error names the node and the object.
#[test]
fn rig_hil_on_drives_that_never_boot_refuse_the_mode_or_the_mapping_or_stick_ends_with_their_error() {
    let dir = scratch("bad-drives");
    // bench-cia402.toml with a robot's start-up timeout, so each case is quick.
    let text = std::fs::read_to_string(repo().join(CIA402_BENCH))
        .unwrap()
        .replace("startup_timeout_s = 30.0", "startup_timeout_s = 2.0")
        .replace("sdo_timeout_s = 0.5", "sdo_timeout_s = 0.3");
    let config = dir.join("bench-cia402-quick.toml");
    std::fs::write(&config, text).unwrap();
    for (case, vd_args, want) in [
        (
            "never-boots",
            &["--nodes=1"][..],
            &["node 2 did not answer the SDO transfer of 0x1017:00", "does it boot"][..],
        ),
        (
            "mode-refused",
            &["--refuse=0x6060:00=0x06090030"][..],
            &["node 1 aborted the SDO transfer of 0x6060:00: 0x06090030"][..],
        ),
        ("mapping-refused", &["--refuse=0x1A00:01=0x06040041"][..], &["0x1A00:01", "the PDO mapping is refused"][..]),
        (
            "stuck",
            &["--ignore-controlword"][..],
            &["stuck in SwitchOnDisabled (0x6041:00) after controlword 0x0006"][..],
        ),
    ] {
        let out_dir = dir.join(case);
        let mut args: Vec<String> =
            ["hil", "--can", "vcan0", "--virtual-drives", "--controller", "kanayama"].map(str::to_owned).into();
        args.extend(["--robot".into(), format!("bad-{case}"), "--bridge-config".into(), config.display().to_string()]);
        args.extend(vd_args.iter().map(|a| format!("--virtual-drive-arg={a}")));
        let started = std::time::Instant::now();
        let out = Command::new(bin("rig")).current_dir(repo()).args(&args).arg("--out").arg(&out_dir).output().unwrap();
        let took = started.elapsed();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{case}: rig hil succeeded:\n{stderr}");
        // Six start-ups at most (the first and five retries), each within the timeouts.
        assert!(took < std::time::Duration::from_secs(90), "{case}: rig hil took {took:?}");
        let log = std::fs::read_to_string(out_dir.join("can-bridge.log")).unwrap_or_default();
        for w in want {
            assert!(
                log.contains(w) || stderr.contains(w),
                "{case}: {w:?} in neither the bridge's log nor rig's:\n{stderr}\n{log}"
            );
        }
        assert!(stderr.contains("the drives did not come up"), "{case}: rig says why:\n{stderr}");
        eprintln!("{case}: rig hil exit {:?} after {:.1} s", out.status.code(), took.as_secs_f64());
    }
}

/// Every frame seen on vcan0 from this test's own socket: (t, COB-ID, payload).
type CanopenSeen = std::sync::Arc<std::sync::Mutex<Vec<(Instant, u16, Vec<u8>)>>>;

fn watch_canopen_bus() -> CanopenSeen {
    let seen: CanopenSeen = Default::default();
    let s = seen.clone();
    let sock = CanSocket::open("vcan0").expect("vcan0 (run through tests/vcan/run)");
    tokio::spawn(async move {
        loop {
            match sock.read_frame().await {
                Ok(f) => {
                    if let (CanFrame::Data(_), Id::Standard(id)) = (&f, f.id()) {
                        s.lock().unwrap().push((Instant::now(), id.as_raw(), f.data().to_vec()));
                    }
                }
                // A failed read is not the end of the bus: the watch goes on.
                Err(e) => {
                    eprintln!("watching vcan0: {e}");
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
            }
        }
    });
    seen
}

/// An RPDO1 of bench-cia402.toml's mapping (CiA 301 and this test's reading of it):
/// controlword (u16), target velocity (i32), to `node`.
fn rpdo_to(cob: u16, d: &[u8], node: u8) -> Option<(u16, i32)> {
    (cob == 0x200 + u16::from(node) && d.len() == 6)
        .then(|| (u16::from_le_bytes([d[0], d[1]]), i32::from_le_bytes([d[2], d[3], d[4], d[5]])))
}

/// The controlword of an expedited SDO download to 0x6040:00 of `node`, if it is one.
fn sdo_controlword_to(cob: u16, d: &[u8], node: u8) -> Option<u16> {
    (cob == 0x600 + u16::from(node) && d.len() == 8 && d[0] & 0xE3 == 0x23 && d[1..4] == [0x40, 0x60, 0x00])
        .then(|| u16::from_le_bytes([d[4], d[5]]))
}

/// `deploy/can/bench-cia402.toml` with a robot's timeouts (those of bench.toml, a command
/// age of 0.5 s as in [`safety_bench_config`]).
/// A CANopen drive profile as the safety tests run it: the emulation's `--drive`, its
/// node ids (the last one gets the faults), and the bench config.
#[derive(Clone, Copy)]
struct Canopen {
    drive: &'static str,
    nodes: &'static [u8],
    bench: &'static str,
}

const CIA402: Canopen = Canopen { drive: "cia402", nodes: &[1, 2], bench: CIA402_BENCH };
const ZLAC8015D: Canopen = Canopen { drive: "zlac8015d", nodes: &[1], bench: ZLAC_BENCH };

impl Canopen {
    /// The node the faults are injected into.
    fn faulty(self) -> u8 {
        *self.nodes.last().unwrap()
    }
}

fn cia402_safety_config(dir: &Path) -> PathBuf {
    canopen_safety_config(dir, CIA402)
}

fn canopen_safety_config(dir: &Path, p: Canopen) -> PathBuf {
    let mut bench: toml::Table = std::fs::read_to_string(repo().join(p.bench)).unwrap().parse().unwrap();
    let b = bench["bridge"].as_table_mut().unwrap();
    for (k, v) in
        [("cmd_timeout_s", 0.1), ("max_command_age_s", 0.5), ("heartbeat_period_s", 0.1), ("startup_timeout_s", 5.0)]
    {
        b.insert(k.into(), v.into());
    }
    // The drives' watch of the bridge: its heartbeat every 0.1 s, expected within
    // CONSUMER_MS (the bench's 3 s is for lockstep runs on a loaded guest).
    let co = bench["canopen"].as_table_mut().unwrap();
    co.insert("master_heartbeat_period_s".into(), 0.1.into());
    co.insert("consumer_time_s".into(), (CONSUMER_MS as f64 / 1e3).into());
    let path = dir.join(format!("bench-{}-safety.toml", p.drive));
    std::fs::write(&path, toml::to_string(&bench).unwrap()).unwrap();
    path
}

fn start_canopen_loop(dir: &Path, robot: &str, p: Canopen, faults: &[&str]) -> Loop {
    let nodes: Vec<String> = p.nodes.iter().map(u8::to_string).collect();
    let mut vd = ["--can", "vcan0", "--drive", p.drive, "--nodes"].map(str::to_owned).to_vec();
    vd.push(nodes.join(","));
    for f in faults {
        vd.extend(["--fault".to_owned(), (*f).to_owned()]);
    }
    start_loop_with(dir, robot, &vd, &canopen_safety_config(dir, p), &["--tpdo-event-timer-ms", "20"])
}

async fn until_cia402_driving(seen: &CanopenSeen, l: &Loop) {
    until_canopen_driving(seen, l, CIA402).await
}

async fn until_canopen_driving(seen: &CanopenSeen, l: &Loop, p: Canopen) {
    let t0 = Instant::now();
    loop {
        let driving = {
            let s = seen.lock().unwrap();
            p.nodes
                .iter()
                .all(|&n| s.iter().filter(|(_, cob, d)| rpdo_to(*cob, d, n).is_some_and(|(_, v)| v != 0)).count() >= 20)
        };
        if driving {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "wheels never driven; bridge log:\n{}\ncontroller log:\n{}",
            l.bridge.log_text(),
            l.controller.log_text()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// How long after `since` the bridge had `node` stopped: its first RPDO with disable
/// operation (controlword 7) and a zero target after `since` (0 if it had already
/// stopped and driven it no more since).
fn cia402_ms_until_stopped(seen: &CanopenSeen, node: u8, since: Instant) -> Option<u128> {
    let s = seen.lock().unwrap();
    let rpdos = || s.iter().filter_map(|(t, cob, d)| rpdo_to(*cob, d, node).map(|r| (*t, r)));
    let stopped = |(cw, v): (u16, i32)| cw == 7 && v == 0;
    if let Some((t_stop, _)) = rpdos().rfind(|(t, r)| *t < since && stopped(*r)) {
        if !rpdos().any(|(t, (_, v))| t > t_stop && v != 0) {
            return Some(0);
        }
    }
    rpdos().find(|(t, r)| *t >= since && stopped(*r)).map(|(t, _)| t.duration_since(since).as_millis())
}

fn cia402_driven_after(seen: &CanopenSeen, after: Instant) -> usize {
    let s = seen.lock().unwrap();
    s.iter()
        .filter(|(t, cob, d)| *t > after && [1, 2].iter().any(|&n| rpdo_to(*cob, d, n).is_some_and(|(_, v)| v != 0)))
        .count()
}

/// The CiA 402 profile's safety timings, as [`killing_the_controller_stops_the_wheels_within_600_ms_of_its_last_command`]
/// for ODrive: the controller killed, then the bridge's RPDOs to both drives end in
/// zero and disable operation within the same bound, and nothing drives them after.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cia402_killing_the_controller_stops_the_wheels_within_600_ms_of_its_last_command() {
    canopen_kill_stops_the_wheels(CIA402).await;
}

/// The same for the ZLAC8015D: one node, both motors in one RPDO.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn zlac8015d_killing_the_controller_stops_both_motors_within_600_ms_of_its_last_command() {
    canopen_kill_stops_the_wheels(ZLAC8015D).await;
}

async fn canopen_kill_stops_the_wheels(p: Canopen) {
    let dir = scratch(&format!("{}-kill", p.drive));
    let seen = watch_canopen_bus();
    let mut l = start_canopen_loop(&dir, &format!("hil-{}-kill", p.drive), p, &[]);
    until_canopen_driving(&seen, &l, p).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    l.controller.kill9();
    let killed = Instant::now();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let last_cmd = {
        let s = seen.lock().unwrap();
        let driving = |(_, cob, d): &&(Instant, u16, Vec<u8>)| {
            p.nodes.iter().any(|&n| rpdo_to(*cob, d, n).is_some_and(|(_, v)| v != 0))
        };
        s.iter().filter(driving).map(|(t, ..)| *t).max().unwrap()
    };
    assert!(last_cmd <= killed + Duration::from_millis(100), "RPDOs with targets kept flowing after the kill");
    for &node in p.nodes {
        let ms = cia402_ms_until_stopped(&seen, node, last_cmd).unwrap_or_else(|| {
            panic!("node {node}: never disabled after the kill; bridge log:\n{}", l.bridge.log_text())
        });
        assert!(ms <= KILL_BOUND_MS, "node {node}: disabled {ms} ms after the last command");
        eprintln!("{} node {node}: zero and disable operation {ms} ms after the last command", p.drive);
    }
    assert_eq!(cia402_driven_after(&seen, last_cmd), 0, "targets after the stop");
    assert!(l.bridge.log_text().contains("to=Stopped(CommandTimeout)"), "{}", l.bridge.log_text());
    drop(l.drives);
}

async fn canopen_fault_stops_every_wheel(p: Canopen, fault: &str, name: &str, bound_ms: u128) {
    let dir = scratch(&format!("{}-{name}", p.drive));
    let seen = watch_canopen_bus();
    let fault = format!("{fault}:{}@3", p.faulty());
    let l = start_canopen_loop(&dir, &format!("hil-{}-{name}", p.drive), p, &[fault.as_str()]);
    let (heartbeat, emcy) = (0x700 + u16::from(p.faulty()), 0x080 + u16::from(p.faulty()));
    let t0 = Instant::now();
    let stop = loop {
        let evidence = {
            let s = seen.lock().unwrap();
            match name {
                // The last heartbeat the faulty node sent before it went silent.
                "heartbeat" => s
                    .iter()
                    .filter(|(_, cob, _)| *cob == heartbeat)
                    .map(|(t, ..)| *t)
                    .max()
                    .filter(|t| t.elapsed() > Duration::from_millis(1500)),
                // The faulty node's EMCY.
                _ => s.iter().find(|(_, cob, d)| *cob == emcy && d.len() == 8 && d[..2] != [0, 0]).map(|(t, ..)| *t),
            }
        };
        if let Some(t) = evidence {
            tokio::time::sleep(Duration::from_millis(bound_ms as u64 + 500)).await;
            break t;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(90),
            "{name}: fault never seen on the bus; drives log:\n{}",
            l.drives.log_text()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    for &node in p.nodes {
        let driven = {
            let s = seen.lock().unwrap();
            s.iter().any(|(t, cob, d)| *t < stop && rpdo_to(*cob, d, node).is_some_and(|(_, v)| v != 0))
        };
        assert!(driven, "{name}: node {node} never driven before the fault; bridge log:\n{}", l.bridge.log_text());
        let ms = cia402_ms_until_stopped(&seen, node, stop)
            .unwrap_or_else(|| panic!("{name}: node {node} not stopped; bridge log:\n{}", l.bridge.log_text()));
        assert!(
            ms <= bound_ms,
            "{name}: node {node} disabled {ms} ms after the fault's evidence (bound {bound_ms} ms); bridge log:\n{}\ndrives log:\n{}",
            l.bridge.log_text(),
            l.drives.log_text()
        );
        eprintln!("{} {name}: node {node} disabled {ms} ms after the fault's evidence", p.drive);
    }
    assert_eq!(
        cia402_driven_after(&seen, stop + Duration::from_millis(bound_ms as u64)),
        0,
        "{name}: targets after the stop"
    );
    assert!(l.bridge.log_text().contains("to=Stopped(Fault)"), "{}", l.bridge.log_text());
}

/// Non-zero targets to both nodes after `after`, the fewer of the two counts.
fn cia402_driven_both_after(seen: &CanopenSeen, after: Instant) -> usize {
    let s = seen.lock().unwrap();
    [1, 2]
        .map(|n| s.iter().filter(|(t, cob, d)| *t > after && rpdo_to(*cob, d, n).is_some_and(|(_, v)| v != 0)).count())
        .into_iter()
        .min()
        .unwrap()
}

/// Waits until both nodes are driven again after `after` (fresh commands after a stop).
async fn until_cia402_driven_again(seen: &CanopenSeen, after: Instant, what: &str, l: &Loop) {
    let t0 = Instant::now();
    while cia402_driven_both_after(seen, after) < 5 {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "{what}: never driven again; bridge log:\n{}\ndrives log:\n{}",
            l.bridge.log_text(),
            l.drives.log_text()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// `rig estop [--release]` as the operator, to the loop's bridge.
fn operator_estop(l: &Loop, robot: &str, release: bool) {
    // A confirmation window for a loaded guest (its default is 1 s).
    let mut args = vec!["estop".to_owned(), "--robot".into(), robot.into(), "--timeout-s".into(), "30".into()];
    args.extend(["--confirm-s".into(), "15".into()]);
    args.extend(["--zenoh-config".into(), l.ids.join("operator.json5").display().to_string()]);
    args.extend(["--connect".into(), l.bridge_ep.clone()]);
    if release {
        args.push("--release".into());
    }
    // A loaded guest can still miss it, and an operator tries again (engaging and
    // releasing are idempotent).
    let mut errors = Vec::new();
    for _ in 0..3 {
        let out = Command::new(bin("rig")).current_dir(repo()).args(&args).output().unwrap();
        if out.status.success() {
            return;
        }
        errors.push(String::from_utf8_lossy(&out.stderr).into_owned());
    }
    panic!("rig {args:?} failed three times: {errors:#?}");
}

/// Item 5b of the CANopen work: python-canopen's `LocalNode`, built from the shipped
/// EDS (its SDO server, NMT slave, heartbeat producer and PDOs; the CiA 402 state
/// machine in tests/vcan/canopen_local_drive.py), is the drive. can-bridge brings both
/// nodes up and drives them; the operator's e-stop is a quick stop on the bus, and its
/// release lets fresh commands drive again; an EMCY and a lost heartbeat each stop
/// every wheel within the bounds of the emulation's timings, and after each the wheels
/// are driven again; a killed controller's commands time out and the wheels stop.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_canopen_local_nodes_as_the_drives_are_brought_up_driven_and_stopped_by_every_safety_rule() {
    let robot = "hil-cia402-local";
    let dir = scratch("cia402-local");
    let seen = watch_canopen_bus();
    let python = repo().join("target/tmp/vcan-py/bin/python");
    let args = ["tests/vcan/canopen_local_drive.py", "vcan0", "deploy/can/eds/virtual-cia402.eds", "1", "2"];
    let drives = Proc::spawn_program(&dir, "python-drives", &python, &args.map(str::to_owned));
    // The safety config's rules, with timings a Python drive in a loaded TCG guest keeps
    // (at 0.1 s, its heartbeats and the controller's commands were seen 0.33 s apart):
    // a 0.5 s command timeout, a heartbeat every 0.25 s. The bounds of the rig's own
    // reaction times are the emulated drives' tests (cia402_*); this one is about what
    // python-canopen's node makes of the bridge.
    let config = cia402_safety_config(&dir);
    let mut table: toml::Table = std::fs::read_to_string(&config).unwrap().parse().unwrap();
    let bridge = table["bridge"].as_table_mut().unwrap();
    bridge.insert("cmd_timeout_s".into(), 0.5.into());
    bridge.insert("heartbeat_period_s".into(), 0.25.into());
    std::fs::write(&config, toml::to_string(&table).unwrap()).unwrap();
    // The bounds that follow from them: three heartbeat periods and a margin; the
    // command timeout and a margin; an EMCY handled within 0.3 s.
    let (hb_bound_ms, timeout_bound_ms, emcy_bound_ms) = (1100u128, 1100u128, 300u128);
    let mut l = start_loop_on(&dir, robot, drives, &config, &["--tpdo-event-timer-ms", "20"]);
    until_cia402_driving(&seen, &l).await;
    let log = l.drives.log_text();
    for n in [1, 2] {
        for said in ["NMT OPERATIONAL", "mode 3", "SWITCHED ON -> OPERATION ENABLED", "PDOs read, TPDOs 0x18"] {
            assert!(log.contains(&format!("node {n}: {said}")), "node {n}: {said:?} not in the drives' log:\n{log}");
        }
    }
    let drive_pid = l.drives.child.id() as i32;
    let signal = |sig| {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(drive_pid, sig) };
    };

    // The operator's e-stop: a quick stop (controlword 0x02) to both nodes on the bus,
    // while they are driven (a stall of the guest may have stopped them a moment ago).
    until_cia402_driven_again(&seen, Instant::now(), "before the e-stop", &l).await;
    let mark = l.drives.log_text().len();
    let t = Instant::now();
    operator_estop(&l, robot, false);
    tokio::time::sleep(Duration::from_millis(500)).await;
    let engaged = Instant::now();
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(cia402_driven_after(&seen, engaged), 0, "targets while the e-stop is engaged");
    let log = l.drives.log_text()[mark..].to_owned();
    for n in [1u8, 2] {
        // In the RPDO, or written by SDO when the bridge was bringing them up again.
        let quick = seen.lock().unwrap().iter().any(|(at, cob, d)| {
            *at > t
                && (rpdo_to(*cob, d, n).is_some_and(|(cw, _)| cw == 0x02)
                    || sdo_controlword_to(*cob, d, n) == Some(0x02))
        });
        assert!(quick, "node {n}: no quick stop after the e-stop; bridge log:\n{}", l.bridge.log_text());
        // Driven, it enters QUICK STOP ACTIVE and stays (as with quick stop options
        // 5–7): the bridge disables voltage once it stands still. Stopped a moment
        // before (a command timeout in a loaded guest), the quick stop disables it.
        let disabled = format!("node {n}: QUICK STOP ACTIVE -> SWITCH ON DISABLED");
        let from_switched_on = format!("node {n}: SWITCHED ON -> SWITCH ON DISABLED");
        assert!(
            log.contains(&disabled) || log.contains(&from_switched_on),
            "node {n} not disabled after the e-stop; the drives' log since:\n{log}"
        );
        let path = if log.contains(&disabled) { "quick stop active, then disabled at standstill" } else { "disabled" };
        eprintln!("python-canopen drives: node {n} e-stopped: {path}");
    }
    let t = Instant::now();
    operator_estop(&l, robot, true);
    until_cia402_driven_again(&seen, t, "e-stop release", &l).await;

    // An EMCY of node 2 (and FAULT): every wheel stopped; the release's fault reset
    // clears it, and fresh commands drive again.
    let t = Instant::now();
    signal(libc::SIGUSR1);
    let emcy_at = loop {
        let at = seen.lock().unwrap().iter().find(|(at, cob, _)| *at > t && *cob == 0x082).map(|(at, ..)| *at);
        if let Some(at) = at {
            break at;
        }
        assert!(t.elapsed() < Duration::from_secs(10), "no EMCY on the bus:\n{}", l.drives.log_text());
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    tokio::time::sleep(Duration::from_millis(700)).await;
    for n in [1, 2] {
        let ms = cia402_ms_until_stopped(&seen, n, emcy_at)
            .unwrap_or_else(|| panic!("EMCY: node {n} not stopped; bridge log:\n{}", l.bridge.log_text()));
        assert!(ms <= emcy_bound_ms, "EMCY: node {n} disabled {ms} ms after it (bound {emcy_bound_ms} ms)");
        eprintln!("python-canopen drives: node {n} disabled {ms} ms after the EMCY");
    }
    let emcy_stopped = emcy_at + Duration::from_millis(emcy_bound_ms as u64);
    assert_eq!(cia402_driven_after(&seen, emcy_stopped), 0, "targets after the EMCY's stop");
    let t = Instant::now();
    operator_estop(&l, robot, true);
    until_cia402_driven_again(&seen, t, "fault reset", &l).await;
    assert!(l.drives.log_text().contains("node 2: FAULT -> SWITCH ON DISABLED"), "the fault reset by bit 7");

    // Node 2's heartbeat stops: every wheel stopped within three periods and a margin;
    // heartbeats back, fresh commands drive again.
    signal(libc::SIGUSR2);
    let t = Instant::now();
    let last_hb = loop {
        let last = seen.lock().unwrap().iter().filter(|(_, cob, _)| *cob == 0x702).map(|(at, ..)| *at).max();
        if let Some(at) = last.filter(|at| at.elapsed() > Duration::from_millis(hb_bound_ms as u64 + 500)) {
            break at;
        }
        assert!(t.elapsed() < Duration::from_secs(10), "heartbeats never stopped:\n{}", l.drives.log_text());
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    for n in [1, 2] {
        let ms = cia402_ms_until_stopped(&seen, n, last_hb)
            .unwrap_or_else(|| panic!("heartbeat: node {n} not stopped; bridge log:\n{}", l.bridge.log_text()));
        assert!(
            ms <= hb_bound_ms,
            "heartbeat: node {n} disabled {ms} ms after node 2's last heartbeat (bound {hb_bound_ms} ms)"
        );
        eprintln!("python-canopen drives: node {n} disabled {ms} ms after node 2's last heartbeat");
    }
    assert_eq!(
        cia402_driven_after(&seen, last_hb + Duration::from_millis(hb_bound_ms as u64)),
        0,
        "targets without node 2's heartbeat"
    );
    let t = Instant::now();
    signal(libc::SIGUSR2);
    until_cia402_driven_again(&seen, t, "heartbeat back", &l).await;

    // The controller killed: its commands time out, both wheels stop.
    l.controller.kill9();
    let killed = Instant::now();
    tokio::time::sleep(Duration::from_millis(timeout_bound_ms as u64 + 400)).await;
    for n in [1, 2] {
        let ms = cia402_ms_until_stopped(&seen, n, killed)
            .unwrap_or_else(|| panic!("timeout: node {n} not stopped; bridge log:\n{}", l.bridge.log_text()));
        assert!(
            ms <= timeout_bound_ms,
            "timeout: node {n} disabled {ms} ms after the kill (bound {timeout_bound_ms} ms)"
        );
    }
    let timed_out = killed + Duration::from_millis(timeout_bound_ms as u64);
    assert_eq!(cia402_driven_after(&seen, timed_out), 0, "targets after the timeout");
    let bridge = l.bridge.log_text();
    for said in ["to=Stopped(EStop)", "to=Stopped(Fault)", "to=Stopped(CommandTimeout)", "EMCY"] {
        assert!(bridge.contains(said), "{said:?} not in the bridge log:\n{bridge}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cia402_heartbeat_loss_stops_every_wheel() {
    // Three missed 100 ms periods, as for ODrive: the same bound.
    canopen_fault_stops_every_wheel(CIA402, "heartbeat-stop", "heartbeat", 600).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cia402_a_drive_fault_and_its_emcy_stop_every_wheel() {
    // The EMCY, then zero and disable operation: as ODrive's drive error.
    canopen_fault_stops_every_wheel(CIA402, "axis-error", "drive-fault", 150).await;
}

/// The ZLAC8015D's heartbeat lost: both motors (one node) stopped, as for CiA 402.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn zlac8015d_heartbeat_loss_stops_both_motors() {
    canopen_fault_stops_every_wheel(ZLAC8015D, "heartbeat-stop", "heartbeat", 600).await;
}

/// A ZLAC8015D fault (both motors FAULT, one EMCY): both motors stopped.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn zlac8015d_a_drive_fault_and_its_emcy_stop_both_motors() {
    canopen_fault_stops_every_wheel(ZLAC8015D, "axis-error", "drive-fault", 150).await;
}

/// The drives' consumer time of the bridge's heartbeat in the safety config (0x1016:01).
const CONSUMER_MS: u128 = 500;
/// From the consumer time to a drive at rest in a stopped state: the emulated drives'
/// ramp is all but instant (the Python drive's takes tens of ms), their TPDOs come every
/// 20 ms, and a loaded guest has delayed a process by up to ~400 ms
/// ([`KILL_BOUND_MS`]'s margin, measured the same way).
const DRIVE_STOP_MARGIN_MS: u128 = 500;
/// The same for python-canopen's drive, from its heartbeat consumer's act to its
/// at-rest report: a CPython process in the TCG guest (10–15× slower than the host),
/// whose 2 ms loop ramps the axis down and python-canopen's TPDO timer reports it.
/// Its consumer acts within [`DRIVE_STOP_MARGIN_MS`] like the others (EMCY 0x8130 at
/// 511–522 ms); its at-rest report came 6–524 ms after that on a quiet host, and more
/// than 2 s after it with one host core busy, the drive's loop starved in the guest.
const PYTHON_DRIVE_STOP_MARGIN_MS: u128 = 3000;

/// What `node`'s TPDOs of profile `p` report (bench-*.toml's mappings, this test's own
/// reading of CiA 301/402): every velocity report (t, the axes' 0x606C) and every
/// statusword (t, 0x6041).
#[allow(clippy::type_complexity)]
fn drive_reports(seen: &CanopenSeen, p: Canopen, node: u8) -> (Vec<(Instant, Vec<i32>)>, Vec<(Instant, u16)>) {
    let s = seen.lock().unwrap();
    let n = u16::from(node);
    let i32_at = |d: &[u8], at: usize| i32::from_le_bytes([d[at], d[at + 1], d[at + 2], d[at + 3]]);
    let (vel_cob, vel_axes, status_cob) =
        if p.drive == "zlac8015d" { (0x180 + n, 2, 0x380 + n) } else { (0x180 + n, 1, 0x280 + n) };
    let vel = s
        .iter()
        .filter(|(_, cob, d)| *cob == vel_cob && d.len() >= 4 * vel_axes)
        .map(|(t, _, d)| (*t, (0..vel_axes).map(|a| i32_at(d, 4 * a)).collect()))
        .collect();
    let status = s
        .iter()
        .filter(|(_, cob, d)| *cob == status_cob && d.len() >= 2)
        .map(|(t, _, d)| (*t, u16::from_le_bytes([d[0], d[1]])))
        .collect();
    (vel, status)
}

/// CiA 402 table 30: QUICK STOP ACTIVE (xxxx xxxx x00x 0111) or SWITCH ON DISABLED
/// (xxxx xxxx x1xx 0000).
fn stopped_state(sw: u16) -> Option<&'static str> {
    if sw & 0x6F == 0x07 {
        Some("QUICK STOP ACTIVE")
    } else if sw & 0x4F == 0x40 {
        Some("SWITCH ON DISABLED")
    } else {
        None
    }
}

/// How long after `since` `node` reported itself at rest (every axis' velocity 0) in a
/// stopped state, for good (no velocity report after it other than 0), and which state.
fn ms_until_drive_at_rest(seen: &CanopenSeen, p: Canopen, node: u8, since: Instant) -> Option<(u128, &'static str)> {
    let (vel, status) = drive_reports(seen, p, node);
    let moving_after = |t: Instant| vel.iter().any(|(at, v)| *at > t && v.iter().any(|&x| x != 0));
    vel.iter().filter(|(t, v)| *t >= since && v.iter().all(|&x| x == 0) && !moving_after(*t)).find_map(|(t, _)| {
        let sw = status.iter().rfind(|(at, _)| at <= t).map(|(_, sw)| *sw)?;
        // The statusword at or after the velocity's report must say stopped too.
        let later = status.iter().find(|(at, _)| at >= t).map_or(sw, |(_, sw)| *sw);
        stopped_state(later).map(|name| (t.duration_since(since).as_millis(), name))
    })
}

/// The bridge's heartbeats on the bus (0x700 + its node id 127, OPERATIONAL).
fn bridge_heartbeats(seen: &CanopenSeen) -> Vec<Instant> {
    seen.lock().unwrap().iter().filter(|(_, cob, d)| *cob == 0x77F && d[..] == [0x05]).map(|(t, ..)| *t).collect()
}

/// Each node's EMCY 0x8130 (heartbeat error, CiA 301 table 21) after `since`.
fn heartbeat_error_after(seen: &CanopenSeen, node: u8, since: Instant) -> Option<Instant> {
    let s = seen.lock().unwrap();
    s.iter()
        .find(|(t, cob, d)| *t > since && *cob == 0x80 + u16::from(node) && d.len() == 8 && d[..2] == [0x30, 0x81])
        .map(|(t, ..)| *t)
}

/// can-bridge is killed (SIGKILL: no stop of its own) while the drives turn: each drive's
/// heartbeat consumer misses the bridge's heartbeat, raises EMCY 0x8130 and
/// quick-stops (0x6007 = 3) to rest, on its own, within the consumer time and the
/// margin. `drives` says whose drives they are (the emulation's or python-canopen's).
/// `stop_margin_ms`: from the consumer time to the at-rest report.
async fn killing_the_bridge_stops_the_drives_themselves(
    p: Canopen,
    l: &mut Loop,
    seen: &CanopenSeen,
    drives: &str,
    stop_margin_ms: u128,
) {
    until_canopen_driving(seen, l, p).await;
    // Killed while every drive reports itself turning (a loaded guest can make the
    // bridge lose a drive's heartbeat or a command for a while: it stops the wheels
    // and drives again, so wait for that).
    let t0 = Instant::now();
    loop {
        let turning = p.nodes.iter().all(|&node| {
            let (vel, _) = drive_reports(seen, p, node);
            vel.last().is_some_and(|(at, v)| at.elapsed() < Duration::from_millis(100) && v.iter().any(|&x| x != 0))
        });
        if turning && t0.elapsed() > Duration::from_millis(500) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "{drives}: the drives never reported turning for the kill; bridge log:\n{}",
            l.bridge.log_text()
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    l.bridge.kill9();
    let killed = Instant::now();
    tokio::time::sleep(Duration::from_millis((CONSUMER_MS + stop_margin_ms) as u64 + 1500)).await;
    let last_heartbeat = *bridge_heartbeats(seen).last().expect("the bridge's heartbeat on the bus");
    assert!(last_heartbeat <= killed, "a bridge heartbeat after the kill");
    for &node in p.nodes {
        let emcy = heartbeat_error_after(seen, node, last_heartbeat).unwrap_or_else(|| {
            panic!(
                "{drives} node {node}: no EMCY 0x8130 after the bridge's death; drives log:\n{}",
                l.drives.log_text()
            )
        });
        let emcy_ms = emcy.duration_since(last_heartbeat).as_millis();
        // Not before the consumer time (less the watch's own jitter reading the last
        // heartbeat): it is the consumer that acted, not something else.
        assert!(
            emcy_ms + 100 >= CONSUMER_MS && emcy_ms <= CONSUMER_MS + DRIVE_STOP_MARGIN_MS,
            "{drives} node {node}: EMCY 0x8130 {emcy_ms} ms after the bridge's last heartbeat"
        );
        let (ms, state) = ms_until_drive_at_rest(seen, p, node, last_heartbeat).unwrap_or_else(|| {
            panic!(
                "{drives} node {node}: never at rest in a stopped state after the bridge's death: {:?}; drives log:\n{}",
                drive_reports(seen, p, node).1.last(),
                l.drives.log_text()
            )
        });
        assert!(
            ms <= CONSUMER_MS + stop_margin_ms,
            "{drives} node {node}: at rest {ms} ms after the bridge's last heartbeat (consumer time {CONSUMER_MS} ms)"
        );
        eprintln!(
            "{drives} node {node}: EMCY 0x8130 {emcy_ms} ms and at rest in {state} {ms} ms after the killed bridge's last heartbeat"
        );
    }
}

/// The emulated drives of `p` on the loop, can-bridge killed while they turn (as
/// [`killing_the_bridge_stops_the_drives_themselves`]); the drives' log names the
/// communication error.
async fn killing_the_bridge_stops_the_emulated_drives(p: Canopen) {
    let dir = scratch(&format!("{}-bridge-kill", p.drive));
    let seen = watch_canopen_bus();
    let mut l = start_canopen_loop(&dir, &format!("hil-{}-bridge-kill", p.drive), p, &[]);
    killing_the_bridge_stops_the_drives_themselves(p, &mut l, &seen, p.drive, DRIVE_STOP_MARGIN_MS).await;
    assert!(
        l.drives.log_text().contains("communication error: the master's heartbeat was lost"),
        "{}",
        l.drives.log_text()
    );
}

/// A killed can-bridge leaves no CiA 402 drive turning: each stops itself.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cia402_killing_can_bridge_stops_every_drive_within_its_consumer_time() {
    killing_the_bridge_stops_the_emulated_drives(CIA402).await;
}

/// The same for both motors of the ZLAC8015D.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn zlac8015d_killing_can_bridge_stops_both_motors_within_its_consumer_time() {
    killing_the_bridge_stops_the_emulated_drives(ZLAC8015D).await;
}

/// The same with python-canopen's `LocalNode`s as the drives (their consumer written in
/// tests/vcan/canopen_local_drive.py from CiA 301, not from the rig's emulation).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_canopen_drives_stop_themselves_when_can_bridge_is_killed() {
    let dir = scratch("cia402-local-bridge-kill");
    let seen = watch_canopen_bus();
    let python = repo().join("target/tmp/vcan-py/bin/python");
    let args = ["tests/vcan/canopen_local_drive.py", "vcan0", "deploy/can/eds/virtual-cia402.eds", "1", "2"];
    let drives = Proc::spawn_program(&dir, "python-drives", &python, &args.map(str::to_owned));
    let config = cia402_safety_config(&dir);
    let mut l = start_loop_on(&dir, "hil-cia402-local-bridge-kill", drives, &config, &["--tpdo-event-timer-ms", "20"]);
    killing_the_bridge_stops_the_drives_themselves(
        CIA402,
        &mut l,
        &seen,
        "python-canopen",
        PYTHON_DRIVE_STOP_MARGIN_MS,
    )
    .await;
    let log = l.drives.log_text();
    for n in [1, 2] {
        for said in
            ["heartbeat consumer of node 127, 500 ms", "abort connection option 3", "heartbeat of node 127 lost"]
        {
            assert!(log.contains(&format!("node {n}: {said}")), "node {n}: {said:?} not in the drives' log:\n{log}");
        }
    }
}

/// vcan0 taken down while the drives turn (a cut cable on the bridge's side; vcan has one
/// bus for both, so the drives' emulation reads on through the errors): no frame passes,
/// each drive's consumer misses the bridge, and once the bus is back the drives report
/// themselves at rest in a stopped state, named as a communication error in their log.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cia402_taking_vcan0_down_mid_run_stops_every_drive() {
    let dir = scratch("cia402-vcan-down");
    let seen = watch_canopen_bus();
    let l = start_canopen_loop(&dir, "hil-cia402-vcan-down", CIA402, &[]);
    until_canopen_driving(&seen, &l, CIA402).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let ip = |state: &str| {
        let out = Command::new("ip").args(["link", "set", "vcan0", state]).output().expect("ip (iproute2)");
        assert!(out.status.success(), "ip link set vcan0 {state}: {}", String::from_utf8_lossy(&out.stderr));
    };
    ip("down");
    tokio::time::sleep(Duration::from_millis((CONSUMER_MS + DRIVE_STOP_MARGIN_MS) as u64 + 500)).await;
    ip("up");
    let up = Instant::now();
    tokio::time::sleep(Duration::from_millis(1000)).await;
    for &node in CIA402.nodes {
        let (vel, status) = drive_reports(&seen, CIA402, node);
        let first_vel = vel.iter().find(|(t, _)| *t > up).map(|(_, v)| v.clone());
        let first_sw = status.iter().find(|(t, _)| *t > up).map(|(_, sw)| *sw);
        assert_eq!(first_vel, Some(vec![0]), "node {node}: the first velocity after the bus came back");
        let state = first_sw.and_then(stopped_state);
        assert!(state.is_some(), "node {node}: statusword {first_sw:04X?} after the bus came back");
        eprintln!("cia402 node {node}: vcan0 down, then up: at rest in {}", state.unwrap());
    }
    let log = l.drives.log_text();
    let lost = log.matches("communication error: the master's heartbeat was lost").count();
    assert!(lost >= CIA402.nodes.len(), "each drive's communication error in its log:\n{log}");
    // The bus was down for the emulation too (its writes fail with ENETDOWN; a read
    // may fail as well, and it reads on).
    assert!(log.contains("Network is down"), "the emulation saw the bus go down:\n{log}");
}
