//! Transport benchmarks, all measured in one run so they can be compared:
//!
//! 1. lockstep steps per second: in process (no transport), over Zenoh between two
//!    sessions in this process, and with the real plant-sim and controller binaries;
//! 2. `rig sim --realtime` (the real processes and the rig's recorder) at 1 kHz next to
//!    a bare Zenoh ping-pong of a 64-byte payload between two processes, paced at the
//!    same rate with the same configuration (QUIC, the run's certificates, access
//!    control), three rounds interleaved, with the ratios of the medians; then the
//!    real-time run against the control rate (100 Hz to 5 kHz, 10 runs each) and the
//!    highest rate that keeps ≤ 0.1 % of commands late.
//!
//! Prints percentiles and ratios; asserts nothing about time (shared, noisy machines).
//! 3. the floor: a Unix stream socket between two processes (raw IPC), bare Zenoh by
//!    link and mode, through `rig router` over QUIC and over its Unix socket, and the hop's knobs (how the pong answers, Zenoh's runtime
//!    threads), with the CPU each costs.
//!
//! Run: `cargo bench --bench transport` (after `cargo build --release --workspace`
//! for the multi-process figure); `-- floor` for the floors and knobs only, `-- realtime` for
//! the interleaved comparison of item 2 only, `-- footprint` for the nodes' memory only,
//! `-- routed` for the robot's path through `rig router` only (QUIC and its Unix socket).

use controller::{ControlLoop, Handled};
use plant_sim::{CommandOutcome, Lockstep};
use proto::keys::Identity;
use proto::{keys::Keys, ControllerKind, RobotState, Role, SenderId, WheelCommand};
use rig_node::rt::Ticker;
use rig_node::security::IdentitySet;
use rig_node::{monotonic_ns, Pub, Sub, ZenohArgs};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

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

/// What one real-time measurement gave: round trips and the share that missed the
/// period.
struct RealTimeFigures {
    pct_us: [f64; 4],
    /// Late or missing (rig), or round trips longer than the period (bare), of all.
    late_share: f64,
    /// Where a bare round trip's time goes, medians on the host's one CLOCK_MONOTONIC:
    /// the ping's `put()` call, the ping's put to the pong's callback, and the pong's
    /// callback to the ping's (the pong's own put included); µs.
    hops_us: Option<[f64; 3]>,
}

/// The Zenoh configs of the set's plant and controller identities, with their keys in
/// files (an ephemeral set holds its keys in memory and hands each to its process
/// alone; the bench's ping and pong read them from a 0700 directory of the set).
fn plant_and_controller_configs(ids: &IdentitySet) -> (PathBuf, PathBuf) {
    let dir = ids.dir().join("bench-files");
    if !dir.exists() {
        ids.write_for(&dir, &[Identity::Plant, Identity::Controller]).unwrap();
    }
    (dir.join("plant.json5"), dir.join("controller.json5"))
}

/// A bare Zenoh ping-pong between this process and a pong process (this benchmark
/// binary run with `--pong`), paced at `rate_hz` by the rig's own ticker on a thread of
/// its own, with the configs of the rig's plant (ping) and controller (pong)
/// identities: QUIC with mutual certificates and access control, as `rig sim` runs.
async fn bare_ping_pong(ids: &IdentitySet, rate_hz: f64, samples: usize) -> RealTimeFigures {
    let configs = plant_and_controller_configs(ids);
    bare_ping_pong_with(&configs, "quic", PongMode::Callback, rate_hz, samples).await
}

/// The same between processes with the configs (ping, pong) on links of `proto`, the
/// pong answering in `mode`.
async fn bare_ping_pong_with(
    configs: &(PathBuf, PathBuf),
    proto: &str,
    mode: PongMode,
    rate_hz: f64,
    samples: usize,
) -> RealTimeFigures {
    let (mut pong, ping) = bare_pair(configs, proto, mode).await;
    let keys = Keys::new("bench-bare").unwrap();
    // The ping on the state key, the pong on the command key: the writers the access
    // control allows for the two identities.
    let ping_pub = ping
        .declare_publisher(keys.state())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .await
        .unwrap();
    let sent = Arc::new(Mutex::new(Vec::<u64>::with_capacity(samples)));
    let put_done = Arc::new(Mutex::new(Vec::<u64>::with_capacity(samples)));
    let rtts = Arc::new(Mutex::new(Vec::<u64>::with_capacity(samples)));
    // (ping's put → pong's callback, pong's callback → ping's callback), ns.
    let legs = Arc::new(Mutex::new(Vec::<(u64, u64)>::with_capacity(samples)));
    let (s2, r2, l2) = (sent.clone(), rtts.clone(), legs.clone());
    let _pong_sub = ping
        .declare_subscriber(keys.wheel_cmd())
        .callback(move |sample| {
            let now = monotonic_ns();
            let bytes = sample.payload().to_bytes();
            let seq = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
            let at_pong = u64::from_le_bytes(bytes[8..16].try_into().unwrap());
            if let Some(&t) = s2.lock().unwrap().get(seq) {
                r2.lock().unwrap().push(now - t);
                l2.lock().unwrap().push((at_pong.saturating_sub(t), now.saturating_sub(at_pong)));
            }
        })
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(1500)).await; // the pong process connects
    let period_ns = (1e9 / rate_hz) as u64;
    let (sent2, done2) = (sent.clone(), put_done.clone());
    let pinger = std::thread::spawn(move || {
        let mut ticker = Ticker::new(period_ns, monotonic_ns());
        for seq in 0..samples as u64 {
            ticker.wait();
            let mut payload = vec![0u8; 64];
            payload[..8].copy_from_slice(&seq.to_le_bytes());
            let t0 = monotonic_ns();
            sent2.lock().unwrap().push(t0);
            ping_pub.put(payload).wait().unwrap();
            done2.lock().unwrap().push(monotonic_ns() - t0);
        }
        std::thread::sleep(Duration::from_millis(100));
    });
    tokio::task::spawn_blocking(move || pinger.join().unwrap()).await.unwrap();
    let _ = pong.kill();
    let _ = pong.wait();
    let v = rtts.lock().unwrap().clone();
    let late = samples - v.iter().filter(|&&r| r <= period_ns).count();
    let legs = legs.lock().unwrap().clone();
    let put_call = pct(put_done.lock().unwrap().clone())[0];
    let out = pct(legs.iter().map(|l| l.0).collect())[0];
    let back = pct(legs.iter().map(|l| l.1).collect())[0];
    RealTimeFigures { pct_us: pct(v), late_share: late as f64 / samples as f64, hops_us: Some([put_call, out, back]) }
}

/// A bare ping-pong back to back (the next ping as soon as the pong is back) between
/// this process and a pong process with the configs of the rig's plant and controller
/// identities, for `seconds`: round trips per second and their percentiles.
async fn bare_back_to_back(ids: &IdentitySet, seconds: f64) -> (f64, [f64; 4]) {
    let configs = plant_and_controller_configs(ids);
    let (mut pong, ping) = bare_pair(&configs, "quic", PongMode::Callback).await;
    let keys = Keys::new("bench-bare").unwrap();
    let publisher = Arc::new(
        ping.declare_publisher(keys.state())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .express(true)
            .await
            .unwrap(),
    );
    let rtts = Arc::new(Mutex::new(Vec::<u64>::new()));
    let sent = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let running = Arc::new(std::sync::atomic::AtomicBool::new(true));
    let (p2, r2, s2, run2) = (publisher.clone(), rtts.clone(), sent.clone(), running.clone());
    let _sub = ping
        .declare_subscriber(keys.wheel_cmd())
        .callback(move |_| {
            let now = monotonic_ns();
            r2.lock().unwrap().push(now - s2.load(std::sync::atomic::Ordering::Relaxed));
            if run2.load(std::sync::atomic::Ordering::Relaxed) {
                s2.store(monotonic_ns(), std::sync::atomic::Ordering::Relaxed);
                let _ = p2.put(vec![0u8; 64]).wait();
            }
        })
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    // Pings until the first pong comes back (the pong's subscription propagates).
    while rtts.lock().unwrap().is_empty() {
        sent.store(monotonic_ns(), std::sync::atomic::Ordering::Relaxed);
        publisher.put(vec![0u8; 64]).await.unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    rtts.lock().unwrap().clear();
    let t = Instant::now();
    tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
    running.store(false, std::sync::atomic::Ordering::Relaxed);
    let elapsed = t.elapsed().as_secs_f64();
    tokio::time::sleep(Duration::from_millis(50)).await;
    let v = rtts.lock().unwrap().clone();
    let _ = pong.kill();
    let _ = pong.wait();
    (v.len() as f64 / elapsed, pct(v))
}

/// How the pong answers: from Zenoh's receive callback (as the controller does), from a
/// dedicated thread blocked on the subscriber's channel, or from one spinning on it.
#[derive(Debug, Clone, Copy, PartialEq)]
enum PongMode {
    Callback,
    BlockingThread,
    BusyPoll,
}

impl PongMode {
    fn arg(self) -> &'static str {
        match self {
            PongMode::Callback => "callback",
            PongMode::BlockingThread => "thread",
            PongMode::BusyPoll => "spin",
        }
    }
    fn parse(s: &str) -> Self {
        match s {
            "thread" => PongMode::BlockingThread,
            "spin" => PongMode::BusyPoll,
            _ => PongMode::Callback,
        }
    }
}

/// A pong process answering in `mode` with config `configs.1`, listening on a free
/// port of `proto`, and a ping session with `configs.0` connected to it.
/// With `proto` "routed", both are clients of a router their configs name.
async fn bare_pair(configs: &(PathBuf, PathBuf), proto: &str, mode: PongMode) -> (std::process::Child, zenoh::Session) {
    let [port] = rig::run::procs::free_ports().unwrap();
    let routed = proto == "routed";
    let endpoint = if routed { "-".to_owned() } else { format!("{proto}/127.0.0.1:{port}") };
    let pong = std::process::Command::new(std::env::current_exe().unwrap())
        .arg("--pong")
        .arg(&configs.1)
        .arg(&endpoint)
        .arg(mode.arg())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let ping = rig_node::open_session(
        &ZenohArgs {
            zenoh_config: Some(configs.0.clone()),
            listen: if routed { vec![] } else { vec![format!("{proto}/127.0.0.1:0")] },
            connect: if routed { vec![] } else { vec![endpoint] },
            insecure: true,
            ..Default::default()
        },
        rig_node::Insecure::Warn,
    )
    .await
    .unwrap();
    (pong, ping)
}

/// The pong process: echoes every ping (state key) back on the command key, in `mode`
/// (from Zenoh's receive path, as the controller answers states, by default).
fn pong_main(config: &str, listen: &str, mode: PongMode) {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    rt.block_on(async {
        let session = rig_node::open_session(
            &ZenohArgs {
                zenoh_config: Some(config.into()),
                listen: if listen == "-" { vec![] } else { vec![listen.to_owned()] },
                connect: vec![],
                insecure: true,
                ..Default::default()
            },
            rig_node::Insecure::Warn,
        )
        .await
        .unwrap();
        let keys = Keys::new("bench-bare").unwrap();
        let publisher = session
            .declare_publisher(keys.wheel_cmd())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .express(true)
            .await
            .unwrap();
        match mode {
            PongMode::Callback => {
                let _sub = session
                    .declare_subscriber(keys.state())
                    .callback(move |sample| {
                        let _ = publisher.put(stamped(&sample)).wait();
                    })
                    .await
                    .unwrap();
                tokio::time::sleep(Duration::from_secs(3600)).await;
            }
            PongMode::BlockingThread | PongMode::BusyPoll => {
                let sub = session.declare_subscriber(keys.state()).await.unwrap();
                let echo = std::thread::spawn(move || loop {
                    let sample = if mode == PongMode::BusyPoll {
                        match sub.try_recv() {
                            Ok(Some(s)) => s,
                            Ok(None) => {
                                std::hint::spin_loop();
                                continue;
                            }
                            Err(_) => return,
                        }
                    } else {
                        match sub.recv() {
                            Ok(s) => s,
                            Err(_) => return,
                        }
                    };
                    let _ = publisher.put(stamped(&sample)).wait();
                });
                tokio::task::spawn_blocking(move || echo.join()).await.unwrap().unwrap();
            }
        }
    });
}

/// The pong's answer: the ping's payload with the instant the pong got it (CLOCK_MONOTONIC,
/// the host's one clock) in bytes 8..16.
fn stamped(sample: &zenoh::sample::Sample) -> Vec<u8> {
    let now = monotonic_ns();
    let mut bytes = sample.payload().to_bytes().into_owned();
    if bytes.len() >= 16 {
        bytes[8..16].copy_from_slice(&now.to_le_bytes());
    }
    bytes
}

/// The knobs of the hop, each a ping process and a pong process of their own (the
/// bench binary with `--ping-child`), so that an environment such as ZENOH_RUNTIME
/// reaches both: the figures of `bare_ping_pong_with` in `mode`, printed as one line.
fn knob_row(configs: &(PathBuf, PathBuf), proto: &str, mode: PongMode, env: Option<&str>) -> Option<RealTimeFigures> {
    let mut c = std::process::Command::new(std::env::current_exe().unwrap());
    c.arg("--ping-child").arg(&configs.0).arg(&configs.1).arg(proto).arg(mode.arg());
    if let Some(e) = env {
        c.env("ZENOH_RUNTIME", e);
    }
    let out = c.stderr(std::process::Stdio::null()).output().ok()?;
    let line = String::from_utf8_lossy(&out.stdout);
    let v: Vec<f64> = line.split_whitespace().filter_map(|w| w.parse().ok()).collect();
    (v.len() == 8).then(|| RealTimeFigures {
        pct_us: [v[0], v[1], v[2], v[3]],
        late_share: v[4],
        hops_us: Some([v[5], v[6], v[7]]),
    })
}

/// The ping side of `knob_row`: 3000 round trips at 1 kHz, printed as
/// "p50 p90 p99 max late_share put_call_p50 out_p50 back_p50".
fn ping_child_main(args: &[String]) {
    let configs = (PathBuf::from(&args[0]), PathBuf::from(&args[1]));
    let (proto, mode) = (args[2].clone(), PongMode::parse(&args[3]));
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let f = rt.block_on(bare_ping_pong_with(&configs, &proto, mode, 1000.0, 3000));
    let (p, h) = (f.pct_us, f.hops_us.unwrap_or([f64::NAN; 3]));
    println!("{} {} {} {} {} {} {} {}", p[0], p[1], p[2], p[3], f.late_share, h[0], h[1], h[2]);
}

/// The process CPU (user + system) of this process and its children so far, seconds.
fn cpu_of_children_s() -> f64 {
    // SAFETY: a zeroed rusage is valid plain data; getrusage writes one through a
    // valid pointer.
    let u = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_CHILDREN, &mut u);
        u
    };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

fn knobs(ids: &IdentitySet, dir: &Path) {
    println!("\n== the hop's knobs: bare ping-pong at 1 kHz, 64 B, each row a ping and a pong process of its own ==");
    println!("   (CPU: both processes together, in % of one core over the row's 3 s of pings and its start-up)");
    let all_app = "(rx: (handover: app), tx: (handover: app), acc: (handover: app), net: (handover: app), app: (worker_threads: 1))";
    for (link, proto, lowlatency) in [("TCP lowlatency", "tcp", true), ("QUIC + mTLS + ACL lowlatency", "quic", true)] {
        let configs = floor_configs(ids, dir, proto, lowlatency);
        for (name, mode, env) in [
            ("pong in the receive callback (the rig's)", PongMode::Callback, None),
            ("pong from a thread blocked on recv()", PongMode::BlockingThread, None),
            ("pong from a thread busy-polling try_recv()", PongMode::BusyPoll, None),
            ("ZENOH_RUNTIME rx: 1 worker", PongMode::Callback, Some("(rx: (worker_threads: 1))")),
            ("ZENOH_RUNTIME all pools on 1 app worker", PongMode::Callback, Some(all_app)),
        ] {
            let (cpu0, t0) = (cpu_of_children_s(), Instant::now());
            match knob_row(&configs, proto, mode, env) {
                Some(f) => {
                    let cpu = (cpu_of_children_s() - cpu0) / t0.elapsed().as_secs_f64() * 100.0;
                    print_rt(&format!("{link}: {name}"), &f);
                    println!("{:<44} CPU {cpu:>5.1} %", "");
                }
                None => println!("{link}: {name}: no figures (the ping or pong process failed)"),
            }
        }
    }
}

/// The robot's path: ping and pong both clients of one `rig router` process on this
/// host (`rig certs --router … --unix-socket …`), over QUIC with certificates and over
/// the router's Unix socket with passwords, both with the access control.
fn routed(rt: &tokio::runtime::Runtime, dir: &Path) {
    let Some(bin) = bin_dir() else {
        println!("through rig router: skipped (build the binaries: cargo build --release --workspace)");
        return;
    };
    let set = dir.join("routed-set");
    let _ = std::fs::remove_dir_all(&set);
    let socket = dir.join("router.sock");
    let options = rig_node::security::CertOptions::loopback(1).for_robots(&["bench-bare"]);
    let router = format!("quic/127.0.0.1:{}", port());
    let ids = IdentitySet::create_routed(&set, &options, None, &router, Some(&socket)).unwrap();
    let mut router_proc = std::process::Command::new(bin.join("rig"))
        .args(["router", "--config"])
        .arg(ids.config_path(Identity::Router))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    for (name, unix) in [
        ("through rig router: QUIC + mTLS + ACL (the robot's)", false),
        ("through rig router: its Unix socket + password + ACL", true),
    ] {
        let config = |id| if unix { ids.unix_config_path(id) } else { ids.config_path(id) };
        let configs = (config(Identity::Plant), config(Identity::Controller));
        let f = rt.block_on(bare_ping_pong_with(&configs, "routed", PongMode::Callback, 1000.0, 3000));
        print_rt(name, &f);
    }
    let _ = router_proc.kill();
    let _ = router_proc.wait();
}

/// The machine's floor for a paced round trip between two processes: a Unix stream
/// socket, 64 B each way, blocking reads and writes, paced at `rate_hz` by the same
/// ticker. The echo is this benchmark binary run with `--unix-pong PATH`.
fn unix_floor(dir: &Path, rate_hz: f64, samples: usize) -> RealTimeFigures {
    use std::io::{Read, Write};
    let path = dir.join(format!("floor-{}.sock", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let listener = std::os::unix::net::UnixListener::bind(&path).unwrap();
    let mut pong =
        std::process::Command::new(std::env::current_exe().unwrap()).arg("--unix-pong").arg(&path).spawn().unwrap();
    let (mut s, _) = listener.accept().unwrap();
    let _ = std::fs::remove_file(&path);
    let mut buf = [0u8; 64];
    for _ in 0..100 {
        s.write_all(&buf).unwrap();
        s.read_exact(&mut buf).unwrap();
    }
    let period_ns = (1e9 / rate_hz) as u64;
    let mut ticker = Ticker::new(period_ns, monotonic_ns());
    let mut v = Vec::with_capacity(samples);
    for seq in 0..samples as u64 {
        ticker.wait();
        buf[..8].copy_from_slice(&seq.to_le_bytes());
        let t = monotonic_ns();
        s.write_all(&buf).unwrap();
        s.read_exact(&mut buf).unwrap();
        v.push(monotonic_ns() - t);
    }
    drop(s);
    let _ = pong.wait();
    let late = v.iter().filter(|&&r| r > period_ns).count();
    RealTimeFigures { pct_us: pct(v), late_share: late as f64 / samples as f64, hops_us: None }
}

/// The floor's echo: every 64 B read is written back, until the socket closes.
fn unix_pong_main(path: &str) {
    use std::io::{Read, Write};
    let mut s = std::os::unix::net::UnixStream::connect(path).unwrap();
    let mut buf = [0u8; 64];
    while s.read_exact(&mut buf).is_ok() {
        if s.write_all(&buf).is_err() {
            break;
        }
    }
}

/// `rig sim --realtime`: the real plant-sim and controller processes and the rig's
/// recorder, the paper scenario at `rate_hz` for `steps` steps, fuzzy gains.
async fn rig_realtime(dir: &Path, rate_hz: f64, steps: u64) -> Option<RealTimeFigures> {
    let bin = bin_dir()?;
    let text = rig::batch::sweep::derived_scenario(&scenario(), |t| {
        rig::batch::sweep::set(t, "timing", "control_period_s", (1.0 / rate_hz).into());
        rig::batch::sweep::set(t, "timing", "duration_s", (steps as f64 / rate_hz).into());
    })
    .unwrap();
    let file = dir.join(format!("rt-{rate_hz}.toml"));
    std::fs::write(&file, text).unwrap();
    let timing = rig_node::config::plant(&file).unwrap().timing;
    let rec = rig::run::launch::run(rig::run::launch::Launch {
        scenario: &file,
        timing,
        safety: params::scenario::Safety::DEFAULT,
        controller: &rig::run::controller_proc::Controller::Builtin(ControllerKind::Fuzzy),
        plant: rig::run::launch::PlantSide::Sim { realtime: true, rt: Default::default(), program: None },
        robot: "bench-rt",
        bin_dir: bin,
        node_wrapper: &[],
        log_dir: dir,
        timeout: Duration::from_secs(120),
        progress: &|_, _| {},
        sink: None,
        operator_keys: None,
    })
    .await;
    let rec = match rec {
        Ok(r) => r,
        Err(e) => {
            println!("rig sim --realtime failed: {e:#}");
            return None;
        }
    };
    let s = rec.rec.status?;
    let l = s.latency;
    // A late command leaves its tick without a fresh one: counted as missing too.
    let late = s.late_commands.max(s.missing_commands) as f64 / s.steps_done.max(1) as f64;
    Some(RealTimeFigures {
        pct_us: [l.p50_ns, l.p90_ns, l.p99_ns, l.max_ns].map(|v| v as f64 / 1e3),
        late_share: late,
        hops_us: None,
    })
}

/// Configs (ping, pong) for the floor measurements: the run's identities' for QUIC,
/// the embedded default's for TCP; with `lowlatency`, Zenoh's low-latency transport
/// (no batching, QoS off).
fn floor_configs(ids: &IdentitySet, dir: &Path, proto: &str, lowlatency: bool) -> (PathBuf, PathBuf) {
    let texts = match proto {
        "quic" => {
            let (p, c) = plant_and_controller_configs(ids);
            [p, c].map(|f| std::fs::read_to_string(f).unwrap())
        }
        _ => [rig_node::DEFAULT_ZENOH_CONFIG.to_owned(), rig_node::DEFAULT_ZENOH_CONFIG.to_owned()],
    };
    let paths = [0, 1].map(|i| {
        let mut c: serde_json::Value = json5_to_json(&texts[i]);
        c["transport"]["unicast"]["lowlatency"] = lowlatency.into();
        c["transport"]["unicast"]["qos"]["enabled"] = (!lowlatency).into();
        let text = c.to_string();
        let p = dir.join(format!("floor-{proto}-{lowlatency}-{i}.json5"));
        std::fs::write(&p, text).unwrap();
        p
    });
    (paths[0].clone(), paths[1].clone())
}

/// The rig's JSON5 configs without their `//` comment lines are JSON.
fn json5_to_json(text: &str) -> serde_json::Value {
    let body: String = text.lines().filter(|l| !l.trim_start().starts_with("//")).collect::<Vec<_>>().join("\n");
    serde_json::from_str(&body).unwrap_or_else(|_| {
        // The embedded default is JSON5 proper: rebuild it.
        serde_json::json!({
            "mode": "peer",
            "listen": { "endpoints": ["tcp/127.0.0.1:0"] },
            "connect": { "endpoints": [] },
            "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": true } },
            "transport": { "unicast": { "lowlatency": false, "qos": { "enabled": true } } },
        })
    })
}

/// One process's footprint over a run: the sample of its largest resident set.
struct Footprint {
    name: String,
    /// VmRSS, and of it RssAnon (heap, stacks) and RssFile (the executable's and the
    /// libraries' pages mapped from the page cache, shared with every process that
    /// maps them), at the largest VmRSS seen; KiB.
    rss_kib: u64,
    anon_kib: u64,
    file_kib: u64,
    cpu_s: f64,
    wall_s: f64,
}

/// Resident memory and CPU of each process of a `rig sim --realtime` run at 1 kHz: the
/// real `rig` binary, its plant-sim and controller, found in /proc by the run's robot
/// name and sampled every 50 ms.
fn footprint(dir: &Path) -> Option<Vec<Footprint>> {
    let bin = bin_dir()?;
    let robot = format!("bench-fp-{}", std::process::id());
    let mut child = std::process::Command::new(bin.join("rig"))
        .args(["sim", "--realtime", "--controller", "fuzzy", "--robot", &robot, "--out"])
        .arg(dir.join("footprint"))
        .arg("--scenario")
        .arg(scenario())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .ok()?;
    let clock_hz = 100.0; // USER_HZ on Linux
                          // pid → (its footprint so far, when it was first seen)
    let mut seen: std::collections::BTreeMap<u32, (Footprint, Instant)> = Default::default();
    while child.try_wait().ok()?.is_none() {
        for e in std::fs::read_dir("/proc").ok()?.flatten() {
            let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else { continue };
            let Ok(cmdline) = std::fs::read(e.path().join("cmdline")) else { continue };
            if !cmdline.split(|&b| b == 0).any(|a| a == robot.as_bytes()) {
                continue;
            }
            let name = std::fs::read_to_string(e.path().join("comm")).unwrap_or_default().trim().to_owned();
            let status = std::fs::read_to_string(e.path().join("status")).unwrap_or_default();
            let kib = |field: &str| {
                status
                    .lines()
                    .find_map(|l| l.strip_prefix(field))
                    .and_then(|v| v.split_whitespace().next().and_then(|n| n.parse::<u64>().ok()))
                    .unwrap_or(0)
            };
            let cpu = std::fs::read_to_string(e.path().join("stat")).ok().and_then(|t| {
                let after = t.rsplit_once(')')?.1.split_whitespace().collect::<Vec<_>>();
                Some((after.get(11)?.parse::<f64>().ok()? + after.get(12)?.parse::<f64>().ok()?) / clock_hz)
            });
            let now = Instant::now();
            let (f, first) = seen.entry(pid).or_insert_with(|| {
                let f =
                    Footprint { name: String::new(), rss_kib: 0, anon_kib: 0, file_kib: 0, cpu_s: 0.0, wall_s: 0.0 };
                (f, now)
            });
            // A child's first sight may be between fork and exec, under the
            // launcher's name: the latest name is the one kept.
            if !name.is_empty() {
                f.name = name;
            }
            let rss_kib = kib("VmRSS:");
            if rss_kib > f.rss_kib {
                (f.rss_kib, f.anon_kib, f.file_kib) = (rss_kib, kib("RssAnon:"), kib("RssFile:"));
            }
            if let Some(c) = cpu {
                f.cpu_s = c;
            }
            f.wall_s = (now - *first).as_secs_f64().max(1e-3);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Some(seen.into_values().map(|(f, _)| f).collect())
}

fn print_rt(name: &str, f: &RealTimeFigures) {
    let p = f.pct_us;
    println!(
        "{name:<44} p50 {:>7.1} µs  p90 {:>7.1} µs  p99 {:>7.1} µs  late {:>6.2} %",
        p[0],
        p[1],
        p[2],
        f.late_share * 100.0
    );
    if let Some([put, out, back]) = f.hops_us {
        println!(
            "{:<44} where it goes (p50): ping's put() {put:>6.1} µs, put → pong's callback {out:>6.1} µs, \
             pong's callback → ping's {back:>6.1} µs",
            ""
        );
    }
}

fn bin_dir() -> Option<PathBuf> {
    // target/release/deps/transport-… → target/release
    let exe = std::env::current_exe().ok()?;
    let dir = exe.parent()?.parent()?.to_owned();
    (dir.join("plant-sim").is_file() && dir.join("controller").is_file()).then_some(dir)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "--list") {
        return; // cargo bench -- --list
    }
    if let Some(i) = args.iter().position(|a| a == "--pong") {
        return pong_main(&args[i + 1], &args[i + 2], PongMode::parse(&args[i + 3]));
    }
    if let Some(i) = args.iter().position(|a| a == "--ping-child") {
        return ping_child_main(&args[i + 1..]);
    }
    if let Some(i) = args.iter().position(|a| a == "--unix-pong") {
        return unix_pong_main(&args[i + 1]);
    }
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let floor_only = args.iter().any(|a| a == "floor");
    if !floor_only && !args.iter().any(|a| a == "realtime" || a == "footprint" || a == "routed") {
        lockstep(&rt);
    }
    realtime(&rt, &args);
}

fn lockstep(rt: &tokio::runtime::Runtime) {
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
            let marks = Mutex::new(Vec::<(Instant, u64)>::new());
            let out = std::env::temp_dir().join(format!("rig-bench-{}", std::process::id()));
            std::fs::create_dir_all(&out).unwrap();
            let rec = rt
                .block_on(rig::run::launch::run(rig::run::launch::Launch {
                    scenario: &scenario(),
                    timing: rig_node::config::plant(&scenario()).unwrap().timing,
                    safety: params::scenario::Safety::DEFAULT,
                    controller: &rig::run::controller_proc::Controller::Builtin(ControllerKind::Fuzzy),
                    plant: rig::run::launch::PlantSide::Sim { realtime: false, rt: Default::default(), program: None },
                    robot: "bench-procs",
                    bin_dir: dir,
                    node_wrapper: &[],
                    log_dir: &out,
                    timeout: Duration::from_secs(120),
                    progress: &|done, _| marks.lock().unwrap().push((Instant::now(), done)),
                    sink: None,
                    operator_keys: None,
                }))
                .unwrap();
            assert_eq!(rec.cut_short, None, "the benchmark run was cut short");
            let rec = rec.rec;
            let rate = rec.states() as f64 / t.elapsed().as_secs_f64();
            println!(
                "{:<44} {rate:>10.0} steps/s  (whole run incl. process start-up)",
                "zenoh, plant-sim + controller processes"
            );
            // The run's own pace, from the launcher's progress reports (start-up excluded).
            let marks = marks.into_inner().unwrap();
            if let (Some(&(t0, d0)), Some(&(t1, d1))) = (marks.first(), marks.last()) {
                let pace = (d1 - d0) as f64 / (t1 - t0).as_secs_f64();
                println!("{:<44} {pace:>10.0} steps/s  (first state to last)", "  lockstep pace (processes)");
                let ids = IdentitySet::ephemeral("bench-bare").unwrap();
                let (per_s, p) = rt.block_on(bare_back_to_back(&ids, 2.0));
                print_pct("bare zenoh ping-pong back to back, QUIC", p);
                println!(
                    "{:<44} {per_s:>10.0} round trips/s; lockstep pace / (1 / (1.5 × its p50)) = {:.2} (target ≥ 1)",
                    "",
                    pace * 1.5 * p[0] / 1e6
                );
            }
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
}

fn realtime(rt: &tokio::runtime::Runtime, args: &[String]) {
    let ids = IdentitySet::ephemeral("bench-bare").unwrap();
    let dir = std::env::temp_dir().join(format!("rig-bench-rt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    if args.iter().any(|a| a == "footprint") {
        print_footprint(&dir); // cargo bench --bench transport -- footprint
        let _ = std::fs::remove_dir_all(&dir);
        return;
    }
    if args.iter().any(|a| a == "routed") {
        routed(rt, &dir); // cargo bench --bench transport -- routed: the robot's path only
        let _ = std::fs::remove_dir_all(&dir);
        return;
    }
    let compare_only = args.iter().any(|a| a == "realtime");
    if !compare_only {
        println!("\n== the floor: bare ping-pong at 1 kHz between two processes, by link and mode ==");
        print_rt("Unix stream socket, 64 B, blocking (raw IPC)", &unix_floor(&dir, 1000.0, 3000));
        for (name, proto, lowlatency) in [
            ("QUIC, certificates + access control, batching", "quic", false),
            ("QUIC, certificates + ACL, lowlatency (the rig's)", "quic", true),
            ("TCP, no security, batching", "tcp", false),
            ("TCP, no security, lowlatency", "tcp", true),
        ] {
            let configs = floor_configs(&ids, &dir, proto, lowlatency);
            let f = rt.block_on(bare_ping_pong_with(&configs, proto, PongMode::Callback, 1000.0, 3000));
            print_rt(name, &f);
        }
        routed(rt, &dir);
        knobs(&ids, &dir);
    }
    if args.iter().any(|a| a == "floor") {
        return; // cargo bench --bench transport -- floor: the floors and the knobs only
    }
    println!("\n== real time at 1 kHz, paper scenario, fuzzy: rig sim --realtime beside a bare ping-pong ==");
    println!("   (both over QUIC with the run's certificates and access control; 3 rounds, interleaved)");
    println!("   and the machine's floor: a Unix stream socket between two processes, 64 B, blocking");
    let (mut bare_all, mut rig_all, mut unix_all) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..3 {
        let unix = unix_floor(&dir, 1000.0, 5000);
        print_rt("unix floor, 64 B, two processes", &unix);
        unix_all.push(unix);
        let bare = rt.block_on(bare_ping_pong(&ids, 1000.0, 5000));
        print_rt("bare zenoh ping-pong, 64 B, two processes", &bare);
        bare_all.push(bare);
        match rt.block_on(rig_realtime(&dir, 1000.0, 5000)) {
            Some(r) => {
                print_rt("rig sim --realtime (state → command)", &r);
                rig_all.push(r);
            }
            None => println!("rig sim --realtime: skipped (build the binaries: cargo build --release --workspace)"),
        }
    }
    let median = |v: &[RealTimeFigures], f: &dyn Fn(&RealTimeFigures) -> f64| {
        let mut x: Vec<f64> = v.iter().map(f).collect();
        x.sort_by(f64::total_cmp);
        x.get(x.len() / 2).copied().unwrap_or(f64::NAN)
    };
    if !rig_all.is_empty() {
        let (b50, r50) = (median(&bare_all, &|f| f.pct_us[0]), median(&rig_all, &|f| f.pct_us[0]));
        let (b99, r99) = (median(&bare_all, &|f| f.pct_us[2]), median(&rig_all, &|f| f.pct_us[2]));
        let (bl, rl) = (median(&bare_all, &|f| f.late_share), median(&rig_all, &|f| f.late_share));
        println!(
            "{:<44} p50 {:>6.2}x (target ≤ 1.2)  p99 {:>6.2}x (target ≤ 1.2)  late {:.2} % vs {:.2} % (target ≤ +0.1 pp)",
            "median of 3: rig / bare",
            r50 / b50,
            r99 / b99,
            rl * 100.0,
            bl * 100.0
        );
        let (u50, u99) = (median(&unix_all, &|f| f.pct_us[0]), median(&unix_all, &|f| f.pct_us[2]));
        let ul = median(&unix_all, &|f| f.late_share);
        println!(
            "median of 3: rig / unix floor  p50 {:.2}x  p99 {:.2}x  late {:.2} % vs {:.2} %",
            r50 / u50,
            r99 / u99,
            rl * 100.0,
            ul * 100.0
        );
        println!("{:<44} (targets against the floor: p50 ≤ 3x, p99 ≤ 3x, late ≤ the floor's + 0.1 pp)", "");
        if compare_only {
            let _ = std::fs::remove_dir_all(&dir);
            return;
        }
        println!("\n== rig sim --realtime against the control rate: 10 runs of 1 s each ==");
        let mut best = None;
        for rate in [100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0] {
            let runs: Vec<RealTimeFigures> =
                (0..10).filter_map(|_| rt.block_on(rig_realtime(&dir, rate, rate as u64))).collect();
            let worst = runs.iter().map(|r| r.late_share).fold(0.0, f64::max);
            let p99 = median(&runs, &|f| f.pct_us[2]);
            println!("{:<44} worst late {:>6.2} %  median p99 {p99:>7.1} µs", format!("{rate} Hz"), worst * 100.0);
            if worst <= 0.001 {
                best = Some(rate);
            }
        }
        match best {
            Some(r) => println!("highest rate with ≤ 0.1 % late in each of 10 runs: {r} Hz"),
            None => println!("no rate kept ≤ 0.1 % late in each of 10 runs"),
        }
        print_footprint(&dir);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn print_footprint(dir: &Path) {
    println!("\n== footprint of rig sim --realtime at 1 kHz (target ≤ 25 MB resident per node) ==");
    let mb = |kib: u64| kib as f64 / 1024.0;
    for f in footprint(dir).unwrap_or_default() {
        println!(
            "{:<44} max RSS {:>6.1} MB (anon {:>4.1}, file {:>4.1})  CPU {:>5.1} % of one core over {:.1} s",
            f.name,
            mb(f.rss_kib),
            mb(f.anon_kib),
            mb(f.file_kib),
            f.cpu_s / f.wall_s * 100.0,
            f.wall_s
        );
    }
}
