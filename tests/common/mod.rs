//! Helpers shared by the integration tests: scenario files, the built binaries, a
//! scratch directory per test, and the processes a test starts by hand.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn paper_scenario() -> PathBuf {
    repo().join("deploy/scenarios/paper.toml")
}

/// A fresh, empty directory for one test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("rig-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The paper scenario with some `key = value` lines replaced, written to `dir`.
/// Fuzzy system paths are made absolute so the copy works from anywhere.
pub fn scenario_with(dir: &Path, edits: &[(&str, &str)]) -> PathBuf {
    let text = std::fs::read_to_string(paper_scenario()).unwrap();
    let fuzzy = repo().join("deploy/fuzzy/table1.toml");
    let mut out = String::new();
    for line in text.lines() {
        let key = line.split('=').next().unwrap_or("").trim();
        let replaced = edits.iter().find(|(k, _)| *k == key).map(|(k, v)| format!("{k} = {v}"));
        let line = replaced
            .unwrap_or_else(|| line.replace("\"../fuzzy/table1.toml\"", &format!("{:?}", fuzzy.display().to_string())));
        out.push_str(&line);
        out.push('\n');
    }
    for (k, _) in edits {
        assert!(out.lines().any(|l| l.starts_with(&format!("{k} ="))), "no key {k} in the paper scenario");
    }
    let path = dir.join("scenario.toml");
    std::fs::write(&path, out).unwrap();
    path
}

/// The `rig` binary built for these tests (plant-sim and controller sit beside it).
pub fn rig() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rig"));
    c.current_dir(repo());
    c
}

pub fn sibling_binary(name: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_BIN_EXE_rig")).parent().unwrap().join(name);
    assert!(p.is_file(), "{} is not built (cargo test --workspace builds it)", p.display());
    p
}

/// Runs a command, asserting success, and returns its stdout.
pub fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().expect("command starts");
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Runs `cmd`, which must fail within `within` (else it is killed and the test fails);
/// its stderr.
pub fn run_fails_within(cmd: &mut Command, within: Duration) -> String {
    let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("command starts");
    let deadline = std::time::Instant::now() + within;
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!("{cmd:?} still ran after {within:?}:\n{}", String::from_utf8_lossy(&out.stderr));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = child.wait_with_output().unwrap();
    assert!(!status.success(), "{cmd:?} succeeded:\n{}", String::from_utf8_lossy(&out.stdout));
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A column of a trace CSV.
pub fn column(trace: &str, name: &str) -> Vec<f64> {
    let mut lines = trace.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let i = header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"));
    lines.map(|l| l.split(',').nth(i).unwrap().parse().unwrap()).collect()
}

/// A Python with the packages of python/requirements-test.txt (`mcap`, a reader the
/// rig did not write; `eclipse-zenoh`, `jsonschema`, `rosbags`, `websockets`): a venv
/// under the target dir, made on first use (once, however many tests ask at once).
pub fn python_with_mcap() -> PathBuf {
    static PYTHON: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    PYTHON.get_or_init(make_venv).clone()
}

fn make_venv() -> PathBuf {
    let python = venv_of("py", "python/requirements-test.txt");
    let imports = "import mcap, zenoh, jsonschema, rosbags, websockets";
    let ok = Command::new(&python).args(["-c", imports]).status().is_ok_and(|s| s.success());
    assert!(ok, "the venv of {} lacks a package of python/requirements-test.txt", python.display());
    python
}

/// A Python with the packages of python/requirements-mujoco.txt (MuJoCo, eclipse-zenoh),
/// for the MuJoCo plant: a venv of its own, made on first use.
pub fn python_with_mujoco() -> PathBuf {
    static PYTHON: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    PYTHON
        .get_or_init(|| {
            let python = venv_of("py-mujoco", "python/requirements-mujoco.txt");
            let ok = Command::new(&python).args(["-c", "import mujoco, zenoh"]).status().is_ok_and(|s| s.success());
            assert!(ok, "the venv of {} lacks mujoco or zenoh", python.display());
            python
        })
        .clone()
}

/// The venv `name` of this test binary with the pinned `requirements` installed: its
/// Python.
fn venv_of(name: &str, requirements: &str) -> PathBuf {
    // One venv per test binary: two binaries making one at once would collide.
    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", env!("CARGO_CRATE_NAME")));
    let python = venv.join("bin/python");
    let requirements = repo().join(requirements);
    let stamp = venv.join("requirements.installed");
    let wanted = std::fs::read_to_string(&requirements).unwrap();
    if std::fs::read_to_string(&stamp).ok().as_deref() != Some(wanted.as_str()) {
        if !python.is_file() {
            let made = Command::new("python3").args(["-m", "venv"]).arg(&venv).status().expect("python3 runs");
            assert!(made.success(), "python3 -m venv failed");
        }
        let pip = Command::new(venv.join("bin/pip"))
            .args(["install", "--quiet", "--disable-pip-version-check", "-r"])
            .arg(&requirements)
            .status()
            .expect("pip runs");
        assert!(pip.success(), "pip install -r {} failed", requirements.display());
        std::fs::write(&stamp, wanted).unwrap();
    }
    python
}

/// A node_modules directory (for NODE_PATH) with the packages of tests/node's lock
/// file (`@foxglove/ws-protocol`, Foxglove's own client library, and `ws`), installed
/// under the target dir on first use with `npm ci`.
pub fn node_modules_for_tests() -> PathBuf {
    static MODULES: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    MODULES
        .get_or_init(|| {
            let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("node-{}", env!("CARGO_CRATE_NAME")));
            let lock = std::fs::read_to_string(repo().join("tests/node/package-lock.json")).unwrap();
            let stamp = dir.join("lock.installed");
            if std::fs::read_to_string(&stamp).ok().as_deref() != Some(lock.as_str()) {
                std::fs::create_dir_all(&dir).unwrap();
                for f in ["package.json", "package-lock.json"] {
                    std::fs::copy(repo().join("tests/node").join(f), dir.join(f)).unwrap();
                }
                let npm = Command::new("npm")
                    .args(["ci", "--no-audit", "--no-fund", "--loglevel=error"])
                    .current_dir(&dir)
                    .status()
                    .expect("npm runs (Node.js and npm are needed by the live-view test)");
                assert!(npm.success(), "npm ci in {} failed", dir.display());
                std::fs::write(&stamp, lock).unwrap();
            }
            let modules = dir.join("node_modules");
            assert!(
                modules.join("@foxglove/ws-protocol").is_dir(),
                "{} lacks @foxglove/ws-protocol",
                modules.display()
            );
            modules
        })
        .clone()
}

/// The run's certificate directory and its processes' endpoints, from rig's line
/// "this run's certificates are in DIR until it ends; ... listen on E1 E2 E3".
pub fn parse_run_line(line: &str) -> Option<(PathBuf, Vec<String>)> {
    let rest = line.split("certificates are in ").nth(1)?;
    let dir = rest.split(" until").next()?;
    let endpoints = rest.split("listen on ").nth(1)?.split_whitespace().map(str::to_owned).collect();
    Some((PathBuf::from(dir), endpoints))
}

/// Reads `rig`'s stderr up to its line naming the run's certificates (see
/// [`parse_run_line`]); the rest of stderr is read by the returned thread.
pub fn run_identities(child: &mut std::process::Child) -> (PathBuf, Vec<String>, std::thread::JoinHandle<String>) {
    use std::io::BufRead;
    let mut stderr = std::io::BufReader::new(child.stderr.take().expect("stderr piped"));
    loop {
        let mut line = String::new();
        assert!(stderr.read_line(&mut line).unwrap() > 0, "rig ended before naming its certificates");
        if let Some((dir, endpoints)) = parse_run_line(&line) {
            let rest = std::thread::spawn(move || std::io::read_to_string(&mut stderr).unwrap());
            return (dir, endpoints, rest);
        }
    }
}

/// A copy of the run's identity `id` (its certificate and key, and the CA) from the
/// directory `ids` the run wrote them into (`--operator-keys`, with
/// `--export-identities` for others than the operator and observer) into `dir`, with a
/// Zenoh config for it there; the config's path.
pub fn copy_run_identity(ids: &Path, dir: &Path, id: proto::keys::Identity) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    for f in ["ca.pem".to_owned(), format!("{}.pem", id.name()), format!("{}.key", id.name())] {
        std::fs::copy(ids.join(&f), dir.join(&f)).unwrap();
    }
    // The run's own config of the identity, naming the files here.
    let config = dir.join(format!("{}.json5", id.name()));
    let ids = std::path::absolute(ids).unwrap();
    let text = std::fs::read_to_string(ids.join(format!("{}.json5", id.name()))).unwrap();
    let here = std::path::absolute(dir).unwrap();
    std::fs::write(&config, text.replace(&ids.display().to_string(), &here.display().to_string())).unwrap();
    config
}

/// A free TCP port on loopback (free when asked; a test binds it soon after).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Processes a test starts by hand, each logging to DIR/NAME.log, killed when the test
/// ends however it ends.
pub struct Procs {
    dir: PathBuf,
    running: Vec<(String, Child)>,
}

impl Procs {
    pub fn new(dir: &Path) -> Self {
        Self { dir: dir.to_owned(), running: Vec::new() }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn spawn(&mut self, name: &str, cmd: &mut Command) {
        let log = std::fs::File::create(self.dir.join(format!("{name}.log"))).unwrap();
        let child = cmd.stdout(log.try_clone().unwrap()).stderr(log).stdin(Stdio::null()).spawn().unwrap();
        self.running.push((name.to_owned(), child));
    }

    /// What `name` has written to stdout and stderr so far.
    pub fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(format!("{name}.log"))).unwrap_or_default()
    }

    /// Waits until `name`'s log contains `text`.
    pub fn wait_for_log(&self, name: &str, text: &str, within: Duration) {
        let deadline = Instant::now() + within;
        while !self.log(name).contains(text) {
            assert!(Instant::now() < deadline, "{name} never said {text:?}:\n{}", self.log(name));
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// SIGKILLs `name` and reaps it.
    pub fn kill(&mut self, name: &str) {
        let i = self.running.iter().position(|(n, _)| n == name).unwrap();
        let (_, mut child) = self.running.remove(i);
        child.kill().unwrap();
        child.wait().unwrap();
    }

    pub fn signal(&self, name: &str, signal: i32) {
        let (_, child) = self.running.iter().find(|(n, _)| n == name).unwrap();
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(child.id() as i32, signal) };
    }

    /// Waits for `name` to exit by itself; its status.
    pub fn wait(&mut self, name: &str, within: Duration) -> std::process::ExitStatus {
        let deadline = Instant::now() + within;
        let log = self.dir.join(format!("{name}.log"));
        let (_, child) = self.running.iter_mut().find(|(n, _)| n == name).unwrap();
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                return status;
            }
            let said = || std::fs::read_to_string(&log).unwrap_or_default();
            assert!(Instant::now() < deadline, "{name} did not exit within {within:?}:\n{}", said());
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        for (_, c) in &mut self.running {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A Python with the packages of python/requirements-attack.txt (aioquic, a QUIC
/// stack the rig did not write), for the attacks of tests/attack/quic_stall.py.
pub fn python_with_aioquic() -> PathBuf {
    static PYTHON: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    PYTHON
        .get_or_init(|| {
            let python = venv_of("py-attack", "python/requirements-attack.txt");
            let ok = Command::new(&python).args(["-c", "import aioquic"]).status().is_ok_and(|s| s.success());
            assert!(ok, "the venv of {} lacks aioquic", python.display());
            python
        })
        .clone()
}

pub struct RoutedRobot {
    pub procs: Procs,
    pub certs: PathBuf,
    pub port: u16,
}

impl RoutedRobot {
    /// A router for the default robot on loopback QUIC (`rig certs --router` into
    /// DIR/certs) and a real-time plant-sim as its client (a 600 s scenario: it runs until
    /// the test ends, holding zero commands), which confirms e-stops.
    pub fn start(name: &str) -> Self {
        let dir = scratch(name);
        let port = free_udp_port();
        let certs = dir.join("certs");
        run_ok(rig().args(["certs", "--router", &format!("quic/127.0.0.1:{port}"), "--out"]).arg(&certs));
        let scenario = scenario_with(&dir, &[("duration_s", "600.0")]);
        let mut procs = Procs::new(&dir);
        procs.spawn("router", rig().args(["router", "--config"]).arg(certs.join("router.json5")));
        procs.wait_for_log("router", "listening on", Duration::from_secs(30));
        let mut plant = Command::new(sibling_binary("plant-sim"));
        plant.args(["--realtime", "--scenario"]).arg(&scenario);
        plant.arg("--zenoh-config").arg(certs.join("plant.json5"));
        procs.spawn("plant-sim", &mut plant);
        procs.wait_for_log("plant-sim", "plant-sim ready", Duration::from_secs(30));
        Self { procs, certs, port }
    }
}

/// A UDP port on loopback that was free when asked.
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}
