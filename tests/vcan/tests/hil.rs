//! The CAN path over vcan: the controller, can-bridge and emulated ODrive axes in
//! real time, observed from a separate CAN socket. Run through `tests/vcan/run`.

use socketcan::tokio::CanSocket;
use socketcan::{CanFrame, EmbeddedFrame, Id};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use vcan_tests::{bin, free_port, repo, Proc};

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
        while let Ok(f) = sock.read_frame().await {
            if let (CanFrame::Data(_), Id::Standard(id)) = (&f, f.id()) {
                let id = id.as_raw();
                s.lock().unwrap().push((Instant::now(), (id >> 5) as u8, (id & 0x1F) as u8, f.data().to_vec()));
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

/// The controller, can-bridge and emulated drives (with `faults`) on vcan0.
struct Loop {
    drives: Proc,
    bridge: Proc,
    controller: Proc,
}

fn start_loop(dir: &Path, robot: &str, faults: &[&str]) -> Loop {
    let (bp, cp) = (free_port(), free_port());
    let mut vd = vec!["--can".to_owned(), "vcan0".to_owned(), "--encoder-period-s".to_owned(), "0.02".to_owned()];
    for f in faults {
        vd.extend(["--fault".to_owned(), (*f).to_owned()]);
    }
    let drives = Proc::spawn(dir, "virtual-drive", &vd);
    let ep = |p: u16| format!("tcp/127.0.0.1:{p}");
    let common = |listen: u16| {
        vec![
            "--robot".to_owned(),
            robot.to_owned(),
            "--instance".to_owned(),
            "0".to_owned(),
            "--listen".to_owned(),
            ep(listen),
        ]
    };
    let mut c = common(cp);
    c.extend(["--kind".into(), "kanayama".into(), "--scenario".into(), "deploy/scenarios/paper-hil.toml".into()]);
    let controller = Proc::spawn(dir, "controller", &c);
    // The bridge only once the controller listens, as `rig hil` starts them: a bridge
    // ready before any controller times out and idles the drives.
    let t0 = Instant::now();
    while !controller.log_text().contains("controller ready") {
        assert!(t0.elapsed() < Duration::from_secs(60), "controller never ready:\n{}", controller.log_text());
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut b = common(bp);
    b.extend([
        "--connect".into(),
        ep(cp),
        "--config".into(),
        "deploy/can/bench.toml".into(),
        "--interface".into(),
        "vcan0".into(),
    ]);
    let bridge = Proc::spawn(dir, "can-bridge", &b);
    Loop { drives, bridge, controller }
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

/// When both nodes were last sent zero velocity and then idle, after `since`.
fn zero_then_idle(seen: &Seen, node: u8, since: Instant) -> Option<(Instant, Instant)> {
    let s = seen.lock().unwrap();
    let zero = s.iter().find(|(t, n, c, d)| *t >= since && *n == node && *c == SET_INPUT_VEL && f32_at(d, 0) == 0.0)?.0;
    let idle = s
        .iter()
        .find(|(t, n, c, d)| *t >= zero && *n == node && *c == SET_AXIS_STATE && d[..4] == 1u32.to_le_bytes())?
        .0;
    Some((zero, idle))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killing_the_controller_stops_the_wheels_within_150_ms_of_its_last_command() {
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
    assert!(last_cmd <= killed + Duration::from_millis(20), "set-points kept flowing after the kill");
    for node in [0, 1] {
        let (zero, idle) = zero_then_idle(&seen, node, last_cmd).unwrap_or_else(|| {
            panic!("node {node}: no zero-then-idle after the kill; bridge log:\n{}", l.bridge.log_text())
        });
        let ms = idle.duration_since(last_cmd).as_millis();
        assert!(zero <= idle && ms <= 150, "node {node}: idle {ms} ms after the last command");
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
            *t > last_cmd + Duration::from_millis(300) && (*c == SET_INPUT_VEL || *c == SET_AXIS_STATE)
        })
        .count();
    assert_eq!(late, 0, "commands to the drives after the stop");
    assert!(l.bridge.log_text().contains("to=Stopped(CommandTimeout)"), "{}", l.bridge.log_text());
    drop(l.drives);
}

async fn fault_stops_every_wheel(fault: &str, name: &str, bound_ms: u128) {
    let dir = scratch(name);
    let seen = watch_bus();
    let l = start_loop(&dir, &format!("hil-{name}"), &[fault]);
    until_driving(&seen, &l).await;
    // The fault comes 1.5 s after closed loop; wait for the stop.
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
                    .filter(|t| t.elapsed() > Duration::from_millis(600)),
                // The first heartbeat of node 1 reporting an error.
                _ => s.iter().find(|(_, n, c, d)| *n == 1 && *c == HEARTBEAT && d[..4] != [0; 4]).map(|(t, ..)| *t),
            }
        };
        if let Some(t) = faulted_at {
            tokio::time::sleep(Duration::from_millis(600)).await;
            break t;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "{name}: fault never seen on the bus; drives log:\n{}",
            l.drives.log_text()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    for node in [0, 1] {
        let (_, idle) = zero_then_idle(&seen, node, stop)
            .unwrap_or_else(|| panic!("{name}: node {node} not stopped; bridge log:\n{}", l.bridge.log_text()));
        let ms = idle.duration_since(stop).as_millis();
        assert!(ms <= bound_ms, "{name}: node {node} idle {ms} ms after the fault's evidence (bound {bound_ms} ms)");
        eprintln!("{name}: node {node} idle {ms} ms after the fault's evidence");
    }
    assert!(l.bridge.log_text().contains("to=Stopped(Fault)"), "{}", l.bridge.log_text());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heartbeat_loss_stops_every_wheel() {
    // Three missed 100 ms periods after the last heartbeat, plus the bridge's tick.
    fault_stops_every_wheel("heartbeat-stop:1@1.5", "heartbeat", 450).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drive_error_stops_every_wheel() {
    fault_stops_every_wheel("axis-error:1@1.5", "drive-error", 150).await;
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

fn column(trace: &str, name: &str) -> Vec<f64> {
    let mut lines = trace.lines();
    let i = lines.next().unwrap().split(',').position(|h| h == name).unwrap();
    lines.map(|l| l.split(',').nth(i).unwrap().parse().unwrap()).collect()
}

/// The paper scenario (at 50 Hz, `deploy/scenarios/paper-hil.toml`) through the CAN path against `rig sim`, with the same
/// controller binary file, and the candump of the run decoded by an independent script.
///
/// With Kanayama's law: the paper's adaptive fuzzy SMC has a delay margin of about
/// 10 ms (one extra period of delay makes it diverge in simulation at 100 Hz), which a
/// TCG guest's loop latency exceeds. The bridge runs with `bench-vm.toml`, whose command
/// timeouts ride out the guest's stalls (the safety tests above use `bench.toml`). Tolerance: the guest's hiccups (gaps of up to
/// ~80 ms between states) slow the transient, so from 1.5 s on the HIL position error
/// stays within 6 cm of the simulated one; the HIL run ends within 3 cm of the
/// reference, the simulated one within 1 cm.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_paper_scenario_tracks_through_can_like_in_simulation() {
    let dir = scratch("compare");
    let rig = bin("rig");
    let mut candump = Command::new("candump")
        .args(["-L", "vcan0"])
        .stdout(std::fs::File::create(dir.join("candump.log")).unwrap())
        .spawn()
        .expect("candump (can-utils)");
    let sim = dir.join("sim");
    let hil = dir.join("hil");
    let status = Command::new(&rig)
        .current_dir(repo())
        .args([
            "sim",
            "--controller",
            "kanayama",
            "--scenario",
            "deploy/scenarios/paper-hil.toml",
            "--robot",
            "hil-sim",
            "--out",
        ])
        .arg(&sim)
        .status()
        .unwrap();
    assert!(status.success());
    let out = Command::new(&rig)
        .current_dir(repo())
        .args([
            "hil",
            "--can",
            "vcan0",
            "--virtual-drives",
            "--controller",
            "kanayama",
            "--robot",
            "hil-can",
            "--bridge-config",
            "deploy/can/bench-vm.toml",
            "--out",
        ])
        .arg(&hil)
        .output()
        .unwrap();
    assert!(out.status.success(), "rig hil failed:\n{}", String::from_utf8_lossy(&out.stderr));
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(candump.id() as i32, libc::SIGINT) };
    let _ = candump.wait();

    let (s_sim, s_hil) = (summary(&sim), summary(&hil));
    assert_eq!(s_sim["controller_binary"], s_hil["controller_binary"], "the same controller binary file");
    assert_eq!(s_hil["transport"], "can:vcan0");
    let read = |d: &Path| std::fs::read_to_string(d.join("trace.csv")).unwrap();
    let (ts, th) = (read(&sim), read(&hil));
    let err = |t: &str| column(t, "x_e").iter().zip(column(t, "y_e")).map(|(x, y)| x.hypot(y)).collect::<Vec<_>>();
    let (t_sim, e_sim) = (column(&ts, "t"), err(&ts));
    let (t_hil, e_hil) = (column(&th, "t"), err(&th));
    assert!(t_hil.len() > 200, "only {} HIL rows of 250", t_hil.len());
    let mut worst = 0.0f64;
    for (t, e) in t_hil.iter().zip(&e_hil) {
        if *t < 1.5 {
            continue;
        }
        let i = t_sim.partition_point(|s| s < t).min(t_sim.len() - 1);
        worst = worst.max((e - e_sim[i]).abs());
    }
    eprintln!("largest |e_hil − e_sim| after 1.5 s: {worst:.4} m");
    assert!(worst < 0.06, "HIL error departs from simulation by {worst} m");
    let (fh, fs) = (*e_hil.last().unwrap(), *e_sim.last().unwrap());
    assert!(fh < 0.03 && fs < 0.01, "final position errors: HIL {fh} m, simulation {fs} m");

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
