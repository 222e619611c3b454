//! Transport benchmarks, all measured in one run so they can be compared:
//!
//! 1. lockstep steps per second: in process (no transport), over Zenoh between two
//!    sessions in this process, and with the real plant-sim and controller binaries;
//! 2. the real-time loop's command round trip at 1 kHz (plant-sim's real-time clock
//!    against the controller loop, over Zenoh) next to a bare Zenoh ping-pong of a
//!    64-byte payload at 1 kHz with the same configuration.
//!
//! Prints percentiles and ratios; asserts nothing about time (shared, noisy machines).
//! Run: `cargo bench --bench transport` (after `cargo build --release --workspace`
//! for the multi-process figure).

use controller::{ControlLoop, Handled};
use plant_sim::{CommandOutcome, Lockstep, RealTime};
use proto::{keys::Keys, ControllerKind, RobotState, Role, SenderId, WheelCommand};
use rig_node::{monotonic_ns, Pub, Sub, ZenohArgs};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const PLANT: SenderId = SenderId { role: Role::PlantSim, instance: 0 };
const CTRL: SenderId = SenderId { role: Role::Controller, instance: 0 };

fn scenario() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/scenarios/paper.toml")
}

fn port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

async fn pair() -> (zenoh::Session, zenoh::Session) {
    let p = port();
    let a = rig_node::open_session(
        &ZenohArgs { listen: vec![format!("tcp/127.0.0.1:{p}")], ..Default::default() },
        rig_node::Insecure::Warn,
    )
    .await
    .unwrap();
    let b = rig_node::open_session(
        &ZenohArgs {
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec![format!("tcp/127.0.0.1:{p}")],
            ..Default::default()
        },
        rig_node::Insecure::Warn,
    )
    .await
    .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    (a, b)
}

fn pct(mut v: Vec<u64>) -> [f64; 4] {
    v.sort_unstable();
    let at = |p: f64| v[((v.len() as f64 * p).ceil() as usize).max(1) - 1] as f64 / 1e3;
    [at(0.5), at(0.9), at(0.99), *v.last().unwrap() as f64 / 1e3]
}

fn print_pct(name: &str, p: [f64; 4]) {
    println!("{name:<44} p50 {:>7.1} µs  p90 {:>7.1} µs  p99 {:>7.1} µs  max {:>8.1} µs", p[0], p[1], p[2], p[3]);
}

fn in_process_steps_per_s(kind: ControllerKind) -> f64 {
    let mut best = 0.0f64;
    for _ in 0..3 {
        let t = Instant::now();
        let rec = rig::run::in_process(&scenario(), kind, None).unwrap();
        best = best.max(rec.states() as f64 / t.elapsed().as_secs_f64());
    }
    best
}

/// Lockstep with the sans-IO cores in two tasks, each with its own Zenoh session.
async fn zenoh_lockstep_steps_per_s(kind: ControllerKind) -> f64 {
    let (ps, cs) = pair().await;
    let keys = Keys::new("bench-lockstep").unwrap();
    let plant_cfg = rig_node::config::plant(&scenario()).unwrap();
    let ctrl_cfg = rig_node::config::controller(&scenario(), kind).unwrap();
    let states: Sub<RobotState> = Sub::declare(&cs, keys.state()).await.unwrap();
    let cmds_out: Pub<WheelCommand> = Pub::declare(&cs, keys.wheel_cmd()).await.unwrap();
    let controller = tokio::spawn(async move {
        let mut l = ControlLoop::new(&ctrl_cfg, CTRL);
        while let Some(s) = states.recv().await {
            if let Handled::Fresh(o) | Handled::Repeat(o) = l.handle_state(&s, 0) {
                if cmds_out.put(&o.command).await.is_err() {
                    break; // the session closed at the end of the measurement
                }
            }
        }
    });
    let states_out: Pub<RobotState> = Pub::declare(&ps, keys.state()).await.unwrap();
    let cmds: Sub<WheelCommand> = Sub::declare(&ps, keys.wheel_cmd()).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut sim = Lockstep::new(&plant_cfg, PLANT);
    let t = Instant::now();
    while !sim.finished() {
        let s = sim.state();
        states_out.put(&s).await.unwrap();
        loop {
            match tokio::time::timeout(Duration::from_millis(50), cmds.recv()).await {
                Ok(Some(c)) => {
                    if sim.handle_command(&c, None) != CommandOutcome::Ignored {
                        break;
                    }
                }
                _ => states_out.put(&s).await.unwrap(),
            }
        }
    }
    let rate = sim.step_index() as f64 / t.elapsed().as_secs_f64();
    controller.abort();
    rate
}

/// The real-time clock of plant-sim at 1 kHz against the controller loop.
async fn realtime_rtt_us(ticks: u64) -> [f64; 4] {
    let (ps, cs) = pair().await;
    let keys = Keys::new("bench-rt").unwrap();
    let mut plant_cfg = rig_node::config::plant(&scenario()).unwrap();
    plant_cfg.timing.steps = ticks;
    let ctrl_cfg = rig_node::config::controller(&scenario(), ControllerKind::Fuzzy).unwrap();
    let states: Sub<RobotState> = Sub::declare(&cs, keys.state()).await.unwrap();
    let cmds_out: Pub<WheelCommand> = Pub::declare(&cs, keys.wheel_cmd()).await.unwrap();
    let controller = tokio::spawn(async move {
        let mut l = ControlLoop::new(&ctrl_cfg, CTRL);
        while let Some(s) = states.recv().await {
            if let Handled::Fresh(o) = l.handle_state(&s, monotonic_ns()) {
                if cmds_out.put(&o.command).await.is_err() {
                    break;
                }
            }
        }
    });
    let states_out: Pub<RobotState> = Pub::declare(&ps, keys.state()).await.unwrap();
    let cmds: Sub<WheelCommand> = Sub::declare(&ps, keys.wheel_cmd()).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut sim = RealTime::new(&plant_cfg, PLANT);
    let mut ticker = tokio::time::interval(Duration::from_millis(1));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    while !sim.finished() {
        tokio::select! {
            _ = ticker.tick() => { let s = sim.tick(monotonic_ns()); states_out.put(&s).await.unwrap(); }
            c = cmds.recv() => { let Some(c) = c else { break }; sim.handle_command(&c, monotonic_ns()); }
        }
    }
    controller.abort();
    let st = sim.status(monotonic_ns(), false);
    let l = st.latency;
    println!(
        "{:<44} {} samples, {} late, {} missing of {ticks}",
        "  (real-time loop counters)", l.samples, st.late_commands, st.missing_commands
    );
    [l.p50_ns as f64 / 1e3, l.p90_ns as f64 / 1e3, l.p99_ns as f64 / 1e3, l.max_ns as f64 / 1e3]
}

/// A bare Zenoh ping-pong of 64 bytes at 1 kHz, same configuration and QoS.
async fn bare_ping_pong_us(samples: usize) -> [f64; 4] {
    let (a, b) = pair().await;
    let pong_sub = b.declare_subscriber("bench/ping").await.unwrap();
    let pong_pub = b
        .declare_publisher("bench/pong")
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .await
        .unwrap();
    let echo = tokio::spawn(async move {
        while let Ok(s) = pong_sub.recv_async().await {
            if pong_pub.put(s.payload().clone()).await.is_err() {
                break;
            }
        }
    });
    let ping_pub = a
        .declare_publisher("bench/ping")
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .await
        .unwrap();
    let ping_sub = a.declare_subscriber("bench/pong").await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut ticker = tokio::time::interval(Duration::from_millis(1));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut rtts = Vec::with_capacity(samples);
    let payload = vec![0u8; 64];
    while rtts.len() < samples {
        ticker.tick().await;
        let t = Instant::now();
        ping_pub.put(payload.clone()).await.unwrap();
        if tokio::time::timeout(Duration::from_millis(100), ping_sub.recv_async()).await.is_ok() {
            rtts.push(t.elapsed().as_nanos() as u64);
        }
    }
    echo.abort();
    pct(rtts)
}

fn bin_dir() -> Option<PathBuf> {
    // target/release/deps/transport-… → target/release
    let exe = std::env::current_exe().ok()?;
    let dir = exe.parent()?.parent()?.to_owned();
    (dir.join("plant-sim").is_file() && dir.join("controller").is_file()).then_some(dir)
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return; // cargo bench -- --list
    }
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    println!("== lockstep, paper scenario (5000 steps) ==");
    let ip_conv = in_process_steps_per_s(ControllerKind::Conventional);
    let ip_fuzzy = in_process_steps_per_s(ControllerKind::Fuzzy);
    println!("{:<44} {ip_conv:>10.0} steps/s", "in process, conventional");
    println!("{:<44} {ip_fuzzy:>10.0} steps/s", "in process, fuzzy");
    let z_conv = rt.block_on(zenoh_lockstep_steps_per_s(ControllerKind::Conventional));
    let z_fuzzy = rt.block_on(zenoh_lockstep_steps_per_s(ControllerKind::Fuzzy));
    println!(
        "{:<44} {z_conv:>10.0} steps/s  ({:.1}x slower than in process)",
        "zenoh, two sessions in one process, conv.",
        ip_conv / z_conv
    );
    println!(
        "{:<44} {z_fuzzy:>10.0} steps/s  ({:.1}x slower than in process)",
        "zenoh, two sessions in one process, fuzzy",
        ip_fuzzy / z_fuzzy
    );
    match bin_dir() {
        Some(dir) => {
            let t = Instant::now();
            let out = std::env::temp_dir().join(format!("rig-bench-{}", std::process::id()));
            std::fs::create_dir_all(&out).unwrap();
            let rec = rt
                .block_on(rig::launch::run(rig::launch::Launch {
                    scenario: &scenario(),
                    timing: rig_node::config::plant(&scenario()).unwrap().timing,
                    safety: params::scenario::Safety::DEFAULT,
                    kind: ControllerKind::Fuzzy,
                    plant: rig::launch::PlantSide::Sim { realtime: false },
                    robot: "bench-procs",
                    bin_dir: dir,
                    log_dir: &out,
                    timeout: Duration::from_secs(120),
                    progress: &|_, _| {},
                    sink: None,
                }))
                .unwrap();
            assert_eq!(rec.cut_short, None, "the benchmark run was cut short");
            let rec = rec.rec;
            let rate = rec.states() as f64 / t.elapsed().as_secs_f64();
            println!(
                "{:<44} {rate:>10.0} steps/s  (whole run incl. process start-up)",
                "zenoh, plant-sim + controller processes"
            );
            if let Some(s) = rec.status {
                let l = s.latency;
                print_pct(
                    "  lockstep command round trip (processes)",
                    [l.p50_ns, l.p90_ns, l.p99_ns, l.max_ns].map(|v| v as f64 / 1e3),
                );
            }
        }
        None => println!(
            "{:<44} skipped: build the binaries first (cargo build --release --workspace)",
            "zenoh, plant-sim + controller processes"
        ),
    }
    println!("\n== real-time round trip at 1 kHz, 3000 samples each ==");
    let bare = rt.block_on(bare_ping_pong_us(3000));
    let rig = rt.block_on(realtime_rtt_us(3000));
    print_pct("bare zenoh ping-pong, 64 B", bare);
    print_pct("rig real-time loop (state → command)", rig);
    println!(
        "{:<44} p50 {:>6.2}x       p90 {:>6.2}x       p99 {:>6.2}x",
        "ratio rig / bare",
        rig[0] / bare[0],
        rig[1] / bare[1],
        rig[2] / bare[2]
    );
}
