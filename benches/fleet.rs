//! A fleet through one router: N robots (plant-sim and controller each, every robot in
//! its own key space `rig/v3/<robot>/`) as clients of one `rig router`, in lockstep and
//! in real time at 100 Hz, for N = 1, 4, 16, 64 (or the N given). For each: steps per
//! second over the fleet, the command round trip (p50 and p99 over the robots' own
//! p50 and p99, from their final status), late and missing commands (real time), and
//! the router's CPU (share of one core over the run, from /proc).
//!
//! No cross-talk: robot i's plant-sim and controller stamp instance i + 1 in their
//! headers, and every state and command seen on a robot's keys must carry its own
//! instance; in lockstep every robot's states (payload bytes with the instance
//! cleared, in step order) must be byte-identical to the solo run's. The benchmark
//! fails (exit 1) when either is not so. The bench's own session subscribes to every
//! state and command (a recorder's load on the router).
//! Asserts nothing about time (shared, noisy machines).
//!
//! Run: `cargo build --release --workspace && cargo bench --bench fleet [-- 1 4 16 64]`.

use proto::keys::Keys;
use proto::{RobotState, RunCommand, SimControl, SimPhase, SimStatus};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const RATE_HZ: f64 = 100.0;
const DURATION_S: f64 = 5.0;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn bin_dir() -> PathBuf {
    // target/release/deps/fleet-… → target/release
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().unwrap().parent().unwrap().to_owned();
    for b in ["rig", "plant-sim", "controller"] {
        assert!(dir.join(b).is_file(), "{} missing: cargo build --release --workspace first", dir.join(b).display());
    }
    dir
}

fn port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// The paper scenario at 100 Hz for 5 s, with absolute fuzzy paths.
fn scenario(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(repo().join("deploy/scenarios/paper.toml")).unwrap();
    let fuzzy = repo().join("deploy/fuzzy/table1.toml");
    let mut out = String::new();
    for line in text.lines() {
        let key = line.split('=').next().unwrap_or("").trim();
        let line = match key {
            "control_period_s" => format!("control_period_s = {}", 1.0 / RATE_HZ),
            "duration_s" => format!("duration_s = {DURATION_S}"),
            _ => line.replace("\"../fuzzy/table1.toml\"", &format!("{:?}", fuzzy.display().to_string())),
        };
        out.push_str(&line);
        out.push('\n');
    }
    let path = dir.join("fleet.toml");
    std::fs::write(&path, out).unwrap();
    path
}

/// Child processes, killed when dropped.
struct Procs(Vec<Child>);

impl Drop for Procs {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// utime + stime of `pid`, in seconds.
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // Fields 14 and 15 of stat(5), counted from after the command name (field 3 = index 0).
    (ticks(11) + ticks(12)) / 100.0
}

/// What one fleet run measured.
struct Outcome {
    wall_s: f64,
    steps: u64,
    p50_us: Vec<f64>,
    p99_us: Vec<f64>,
    late: u64,
    missing: u64,
    router_cpu: f64,
    /// Per robot: a hash of its states' payloads in step order (lockstep).
    traces: BTreeMap<String, u64>,
    failed: Vec<String>,
    /// States and commands seen on a robot's keys from another robot's nodes.
    misrouted: u64,
}

fn fnv(hash: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *hash = (*hash ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
}

async fn fleet(n: usize, realtime: bool, dir: &Path) -> Outcome {
    let bins = bin_dir();
    let scenario = scenario(dir);
    let endpoint = format!("tcp/127.0.0.1:{}", port());
    let zenoh = |file: &str| repo().join("deploy/zenoh").join(file);
    let mut procs = Procs(Vec::new());
    let log = |name: String| std::fs::File::create(dir.join(format!("{name}.log"))).unwrap();
    let router = Command::new(bins.join("rig"))
        .args(["router", "--config"])
        .arg(zenoh("router.json5"))
        .args(["--listen", &endpoint])
        .stdout(log("router".into()))
        .stderr(log("router-err".into()))
        .spawn()
        .unwrap();
    let router_pid = router.id();
    procs.0.push(router);
    let robots: Vec<String> = (0..n).map(|i| format!("fleet-{i:02}")).collect();
    // The bench's session, a client of the router like every node.
    let args = rig_node::ZenohArgs {
        zenoh_config: Some(zenoh("bench.json5")),
        connect: vec![endpoint.clone()],
        insecure: true,
        ..Default::default()
    };
    let session = rig_node::open_session(&args, rig_node::Insecure::Warn).await.unwrap();
    let states = session.declare_subscriber("rig/v3/*/state").await.unwrap();
    let statuses = session.declare_subscriber("rig/v3/*/sim/status").await.unwrap();
    let commands = session.declare_subscriber("rig/v3/*/cmd/wheels").await.unwrap();
    let index: HashMap<String, u32> = robots.iter().enumerate().map(|(i, r)| (r.clone(), i as u32 + 1)).collect();
    let mut misrouted = 0u64;
    for (i, robot) in robots.iter().enumerate() {
        let instance = (i + 1).to_string();
        let mut plant = Command::new(bins.join("plant-sim"));
        plant.args(["--robot", robot, "--wait-for-start", "--insecure", "--instance", &instance, "--scenario"]);
        plant.arg(&scenario).arg("--zenoh-config").arg(zenoh("bench.json5")).args(["--connect", &endpoint]);
        if realtime {
            plant.arg("--realtime");
        }
        procs.0.push(plant.stdout(Stdio::null()).stderr(log(format!("{robot}-plant"))).spawn().unwrap());
        let mut ctrl = Command::new(bins.join("controller"));
        ctrl.args(["--robot", robot, "--kind", "fuzzy", "--instance", &instance, "--scenario"]).arg(&scenario);
        ctrl.arg("--zenoh-config").arg(zenoh("robot.json5")).args(["--connect", &endpoint]);
        procs.0.push(ctrl.stdout(Stdio::null()).stderr(log(format!("{robot}-controller"))).spawn().unwrap());
    }
    // Every node alive through the router.
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let replies = session.liveliness().get(Keys::any_alive()).await.unwrap();
        let mut alive = 0;
        while let Ok(r) = replies.recv_async().await {
            alive += usize::from(r.result().is_ok());
        }
        if alive >= 2 * n {
            break;
        }
        assert!(Instant::now() < deadline, "{alive} of {} nodes came up", 2 * n);
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let publishers: Vec<_> = {
        let mut v = Vec::new();
        for robot in &robots {
            v.push(
                rig_node::Pub::<SimControl>::declare(&session, Keys::new(robot).unwrap().sim_control()).await.unwrap(),
            );
        }
        v
    };
    let cpu0 = cpu_s(router_pid);
    let started = Instant::now();
    let sender = proto::SenderId { role: proto::Role::Rig, instance: std::process::id() };
    let mut seq = 0;
    let mut last_start = None::<Instant>;
    let mut seen_states: HashMap<String, BTreeMap<u64, Vec<u8>>> = HashMap::new();
    let mut finals: HashMap<String, SimStatus> = HashMap::new();
    let give_up = Instant::now() + Duration::from_secs(600);
    while finals.len() < n && Instant::now() < give_up {
        // Start, repeated to the robots not yet running.
        if last_start.is_none_or(|t: Instant| t.elapsed() > Duration::from_millis(300)) {
            for (robot, p) in robots.iter().zip(&publishers) {
                if !seen_states.contains_key(robot) {
                    let header = rig_node::monotonic_header(seq, sender);
                    p.put(&SimControl { header, command: RunCommand::Start }).await.unwrap();
                    seq += 1;
                }
            }
            last_start = Some(Instant::now());
        }
        tokio::select! {
            s = states.recv_async() => {
                let s = s.unwrap();
                let robot = s.key_expr().as_str().split('/').nth(2).unwrap_or("").to_owned();
                let bytes = s.payload().to_bytes().into_owned();
                if let Ok(mut state) = proto::decode::<RobotState>(&bytes) {
                    misrouted += u64::from(index.get(&robot) != Some(&state.header.sender.instance));
                    state.header.sender.instance = 0;
                    seen_states.entry(robot).or_default().entry(state.header.seq).or_insert(proto::encode(&state));
                }
            }
            c = commands.recv_async() => {
                let c = c.unwrap();
                let robot = c.key_expr().as_str().split('/').nth(2).unwrap_or("");
                if let Ok(cmd) = proto::decode::<proto::WheelCommand>(&c.payload().to_bytes()) {
                    misrouted += u64::from(index.get(robot) != Some(&cmd.header.sender.instance));
                }
            }
            s = statuses.recv_async() => {
                let s = s.unwrap();
                let robot = s.key_expr().as_str().split('/').nth(2).unwrap_or("").to_owned();
                if let Ok(status) = proto::decode::<SimStatus>(&s.payload().to_bytes()) {
                    if status.phase != SimPhase::Running {
                        finals.insert(robot, status);
                    }
                }
            }
            _ = tokio::time::sleep(Duration::from_millis(100)) => {}
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    let router_cpu = (cpu_s(router_pid) - cpu0) / wall_s;
    drop(publishers);
    let _ = session.close().await;
    let mut o = Outcome {
        wall_s,
        steps: 0,
        p50_us: Vec::new(),
        p99_us: Vec::new(),
        late: 0,
        missing: 0,
        router_cpu,
        traces: BTreeMap::new(),
        failed: Vec::new(),
        misrouted,
    };
    for robot in &robots {
        match finals.get(robot) {
            Some(s) if s.phase == SimPhase::Finished => {
                o.steps += s.steps_done;
                o.p50_us.push(s.latency.p50_ns as f64 / 1e3);
                o.p99_us.push(s.latency.p99_ns as f64 / 1e3);
                o.late += s.late_commands;
                o.missing += s.missing_commands;
            }
            Some(s) => o.failed.push(format!("{robot}: {:?} after {} steps", s.phase, s.steps_done)),
            None => o.failed.push(format!("{robot}: no final status")),
        }
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        for bytes in seen_states.get(robot).map(|m| m.values()).into_iter().flatten() {
            fnv(&mut h, bytes);
        }
        o.traces.insert(robot.clone(), h);
    }
    o
}

fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let sizes: Vec<usize> = match args.iter().filter_map(|a| a.parse().ok()).collect::<Vec<usize>>() {
        v if v.is_empty() => vec![1, 4, 16, 64],
        v => v,
    };
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let dir = std::env::temp_dir().join(format!("rig-fleet-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let steps_each = (DURATION_S * RATE_HZ).round() as u64;
    println!(
        "fleet through one `rig router` (TCP, loopback): N robots of plant-sim + fuzzy controller, {RATE_HZ} Hz, {DURATION_S} s ({steps_each} steps) each"
    );
    println!(
        "{:<10} {:>4} {:>11} {:>10} {:>10} {:>9} {:>9} {:>11}",
        "mode", "N", "steps/s", "rtt p50", "rtt p99", "late", "missing", "router CPU"
    );
    let mut solo: Option<u64> = None;
    let mut crosstalk = Vec::new();
    for realtime in [false, true] {
        for &n in &sizes {
            let run_dir = dir.join(format!("{}-{n}", if realtime { "rt" } else { "lockstep" }));
            std::fs::create_dir_all(&run_dir).unwrap();
            let o = rt.block_on(fleet(n, realtime, &run_dir));
            println!(
                "{:<10} {:>4} {:>11.0} {:>7.0} µs {:>7.0} µs {:>9} {:>9} {:>9.0} %",
                if realtime { "real time" } else { "lockstep" },
                n,
                o.steps as f64 / o.wall_s,
                percentile(&o.p50_us, 0.5),
                percentile(&o.p99_us, 0.99),
                if realtime { o.late.to_string() } else { "-".into() },
                if realtime { o.missing.to_string() } else { "-".into() },
                o.router_cpu * 100.0
            );
            for f in &o.failed {
                println!("  failed: {f}");
            }
            if !realtime {
                for (robot, h) in &o.traces {
                    match solo {
                        None => solo = Some(*h),
                        Some(s) if s != *h => crosstalk.push(format!("{robot} (N = {n})")),
                        Some(_) => {}
                    }
                }
            }
            if o.misrouted > 0 {
                crosstalk.push(format!("N = {n}: {} messages on another robot's keys", o.misrouted));
            }
            if !o.failed.is_empty() {
                crosstalk.push(format!("N = {n}: {} robots failed", o.failed.len()));
            }
        }
    }
    println!("rtt p50: median over the robots of each one's p50; rtt p99: the 99th percentile of their p99s.");
    println!("router CPU: its user + system time over the run's wall time (100 % = one core of 2).");
    let _ = std::fs::remove_dir_all(&dir);
    if crosstalk.is_empty() {
        println!(
            "cross-talk: none (every state and command on its robot's keys came from that robot's nodes; every lockstep trace byte-identical to the solo run's)"
        );
    } else {
        println!("cross-talk or failures: {}", crosstalk.join(", "));
        std::process::exit(1);
    }
}
