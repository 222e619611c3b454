//! Faults between hosts, on hosts made of network namespaces: `robot` runs plant-sim,
//! `control` the controller, `ops` the router and the recorder, each with its own
//! address on one bridged segment; the processes reach each other only through the
//! router, on those addresses. A real-time run at 100 Hz, then:
//!
//! - the router killed and restarted mid-run: plant-sim zeroes the wheels within its
//!   command timeout, the run resumes when the router is back, and plant-sim's final
//!   report counts the gap;
//! - the robot's link down for 500 ms: the same;
//! - plant-sim killed and restarted mid-run: the controller (policy `continue`, the
//!   default) answers the new plant with the reference where it is by now, not at 0.
//!
//! Namespaces need root (CAP_SYS_ADMIN) and `ip` (tests/setup installs iproute2): when
//! they cannot be made the tests fail, never skip.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

const HOSTS: [&str; 3] = ["robot", "control", "ops"];

/// Three hosts and a switch, as network namespaces named after the test.
struct Net {
    prefix: String,
}

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("`ip` runs (tests/setup installs iproute2)");
    assert!(
        out.status.success(),
        "ip {}: {} (network namespaces need root)",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

impl Net {
    fn new(name: &str) -> Self {
        let prefix = format!("rig{}-{name}", std::process::id() % 100_000);
        let net = Net { prefix };
        let sw = net.ns("sw");
        ip(&["netns", "add", &sw]);
        ip(&["-n", &sw, "link", "add", "br0", "type", "bridge"]);
        ip(&["-n", &sw, "link", "set", "br0", "up"]);
        for (i, host) in HOSTS.iter().enumerate() {
            let ns = net.ns(host);
            ip(&["netns", "add", &ns]);
            ip(&["-n", &sw, "link", "add", host, "type", "veth", "peer", "name", "eth0", "netns", &ns]);
            ip(&["-n", &sw, "link", "set", host, "master", "br0"]);
            ip(&["-n", &sw, "link", "set", host, "up"]);
            ip(&["-n", &ns, "addr", "add", &format!("10.99.0.{}/24", i + 1), "dev", "eth0"]);
            ip(&["-n", &ns, "link", "set", "eth0", "up"]);
            ip(&["-n", &ns, "link", "set", "lo", "up"]);
        }
        net
    }

    fn ns(&self, host: &str) -> String {
        format!("{}-{host}", self.prefix)
    }

    /// `bin` run on `host`.
    fn on(&self, host: &str, bin: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ns(host)]).arg(bin).current_dir(repo());
        c
    }

    fn link(&self, host: &str, up: bool) {
        ip(&["-n", &self.ns(host), "link", "set", "eth0", if up { "up" } else { "down" }]);
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        for host in HOSTS.iter().chain(&["sw"]) {
            let _ = Command::new("ip").args(["netns", "del", &self.ns(host)]).status();
        }
    }
}

const ROUTER: &str = "tcp/10.99.0.3:7447";

fn zenoh(file: &str) -> PathBuf {
    repo().join("deploy/zenoh").join(file)
}

/// `bin` as a client of the router on `host`, with `config` and `args`.
fn client(net: &Net, host: &str, bin: &Path, config: &str, args: &[&str]) -> Command {
    let mut c = net.on(host, bin);
    c.args(args).arg("--zenoh-config").arg(zenoh(config)).args(["--connect", ROUTER]);
    c
}

fn router(net: &Net) -> Command {
    let mut c = net.on("ops", Path::new(env!("CARGO_BIN_EXE_rig")));
    c.args(["router", "--config"]).arg(zenoh("router.json5")).args(["--listen", ROUTER]);
    c
}

/// The paper scenario at 100 Hz for `duration_s`.
fn scenario(dir: &Path, duration_s: f64) -> String {
    let s = scenario_with(dir, &[("control_period_s", "0.01"), ("duration_s", &duration_s.to_string())]);
    s.display().to_string()
}

/// A real-time plant-sim on the robot with a 0.2 s command timeout.
fn plant(net: &Net, scenario: &str, wait: bool) -> Command {
    let mut args = vec!["--realtime", "--realtime-command-timeout-s", "0.2", "--insecure", "--scenario", scenario];
    if wait {
        args.push("--wait-for-start");
    }
    client(net, "robot", &sibling_binary("plant-sim"), "robot.json5", &args)
}

fn controller(net: &Net, scenario: &str, extra: &[&str]) -> Command {
    let mut args = vec!["--controller", "kanayama", "--scenario", scenario];
    args.extend(extra);
    client(net, "control", &sibling_binary("controller"), "robot.json5", &args)
}

/// Starts router, recorder, plant-sim and controller, and the run.
fn start_run(net: &Net, procs: &mut Procs, scenario: &str, controller_flags: &[&str]) {
    procs.spawn("router", &mut router(net));
    let rec = procs.dir().join("rec.mcap").display().to_string();
    let rig = Path::new(env!("CARGO_BIN_EXE_rig"));
    procs.spawn("record", &mut client(net, "ops", rig, "bench.json5", &["record", "--out", &rec]));
    procs.spawn("plant-sim", &mut plant(net, scenario, true));
    procs.spawn("controller", &mut controller(net, scenario, controller_flags));
    procs.wait_for_log("record", "recording", Duration::from_secs(60));
    run_ok(&mut client(net, "ops", rig, "bench.json5", &["start", "--timeout-s", "60"]));
}

/// A `key=value` number of plant-sim's final report line.
fn reported(log: &str, key: &str) -> u64 {
    let line =
        log.lines().find(|l| l.contains("real-time run ended")).unwrap_or_else(|| panic!("no final report:\n{log}"));
    let v = line.split(&format!(" {key}=")).nth(1).and_then(|v| v.split_whitespace().next());
    v.and_then(|v| v.parse().ok()).unwrap_or_else(|| panic!("no {key} in: {line}"))
}

/// The run over, plant-sim's report says it finished every step, the wheels were
/// zeroed in a gap of at least `gap_ms`, and commands came again after it.
fn check_gap(procs: &mut Procs, steps: u64, gap_ms: u64) {
    assert!(procs.wait("plant-sim", Duration::from_secs(120)).success(), "{}", procs.log("plant-sim"));
    let log = procs.log("plant-sim");
    assert_eq!(reported(&log, "steps"), steps, "{log}");
    assert!(reported(&log, "command_timeouts") >= 1, "the wheels were never zeroed:\n{log}");
    let longest = reported(&log, "longest_gap_ms");
    assert!(longest >= gap_ms, "the longest gap was {longest} ms:\n{log}");
    // The zero hold lasted until the commands came back: not the whole rest of the run.
    let zero = reported(&log, "zero_ticks");
    assert!(zero > 0 && zero < steps / 2, "zero for {zero} of {steps} ticks:\n{log}");
    let missing = reported(&log, "missing");
    assert!(missing < steps / 2, "{missing} of {steps} steps without a command: the run did not resume:\n{log}");
}

#[test]
fn the_router_killed_and_restarted_mid_run_zeroes_the_wheels_and_the_run_resumes() {
    let dir = scratch("netns-router");
    let net = Net::new("rtr");
    let mut procs = Procs::new(&dir);
    // 20 s: however long the clients take to reconnect on a loaded machine, the run
    // has most of its steps left to show that it resumed.
    let scenario = scenario(&dir, 20.0);
    start_run(&net, &mut procs, &scenario, &[]);
    std::thread::sleep(Duration::from_secs(3));
    procs.kill("router");
    std::thread::sleep(Duration::from_secs(1));
    procs.spawn("router-again", &mut router(&net));
    check_gap(&mut procs, 2000, 900);
    // The controller exits with its plant.
    assert!(procs.wait("controller", Duration::from_secs(30)).success(), "{}", procs.log("controller"));
}

#[test]
fn the_robot_link_down_for_half_a_second_zeroes_the_wheels_and_the_run_resumes() {
    let dir = scratch("netns-link");
    let net = Net::new("lnk");
    let mut procs = Procs::new(&dir);
    let scenario = scenario(&dir, 8.0);
    start_run(&net, &mut procs, &scenario, &[]);
    std::thread::sleep(Duration::from_secs(3));
    net.link("robot", false);
    std::thread::sleep(Duration::from_millis(500));
    net.link("robot", true);
    check_gap(&mut procs, 800, 400);
}

#[test]
fn a_restarted_plant_sim_is_answered_with_the_reference_where_it_is_by_now() {
    let dir = scratch("netns-plant");
    let net = Net::new("plt");
    let mut procs = Procs::new(&dir);
    let scenario = scenario(&dir, 20.0);
    // A service-like controller, kept for the next plant.
    start_run(&net, &mut procs, &scenario, &["--keep-running"]);
    std::thread::sleep(Duration::from_secs(3));
    procs.kill("plant-sim");
    std::thread::sleep(Duration::from_millis(500));
    let short_dir = dir.join("short");
    std::fs::create_dir_all(&short_dir).unwrap();
    let short = scenario_with(&short_dir, &[("control_period_s", "0.01"), ("duration_s", "2.0")]);
    procs.spawn("plant-sim-again", &mut plant(&net, &short.display().to_string(), false));
    assert!(procs.wait("plant-sim-again", Duration::from_secs(60)).success(), "{}", procs.log("plant-sim-again"));
    let log = procs.log("controller");
    let line = log.lines().find(|l| l.contains("a new plant took over")).unwrap_or_else(|| panic!("{log}"));
    let t: f64 = line.split("t_s=").nth(1).and_then(|v| v.split_whitespace().next()).unwrap().parse().unwrap();
    // Under `restart` the new plant's first state is answered at t = 0 exactly. Under
    // `continue` it is answered where the reference is by now: the time the controller
    // had been answering before the kill (about 3 s, less if its subscription took a
    // while to reach the plant through the router) plus the half-second gap.
    assert!(t > 0.5, "the reference restarted at t = {t} s:\n{log}");
}
