//! The rig's processes as the launcher starts them: finding the binaries, free
//! loopback ports, the arguments every node gets, and a child with its log.

use anyhow::{anyhow, bail, Context};
use std::path::{Path, PathBuf};
use std::process::{ExitStatus, Stdio};
use std::time::Duration;
use tokio::process::{Child, Command};

/// How long a node has to exit once told to (or once its run is over).
pub const EXIT_TIMEOUT: Duration = Duration::from_secs(10);
/// Lines of a node's log shown when it failed.
const LOG_TAIL_LINES: usize = 15;

/// Where the other binaries are: `explicit`, else `$RIG_BIN_DIR`, else next to rig.
pub fn bin_dir(explicit: Option<&Path>) -> anyhow::Result<PathBuf> {
    if let Some(d) = explicit {
        return Ok(d.to_owned());
    }
    if let Some(d) = std::env::var_os("RIG_BIN_DIR") {
        return Ok(PathBuf::from(d));
    }
    let exe = std::env::current_exe().context("locating the rig executable")?;
    Ok(exe.parent().ok_or_else(|| anyhow!("rig executable has no directory"))?.to_owned())
}

/// The binary `name` in `dir`, which must exist.
pub fn binary(dir: &Path, name: &str) -> anyhow::Result<PathBuf> {
    let p = dir.join(name);
    if !p.is_file() {
        bail!(
            "{name} not found at {} (build all binaries with `cargo build --release --workspace`, or pass --bin-dir)",
            p.display()
        );
    }
    Ok(p)
}

/// `N` distinct free UDP ports on loopback (for [`endpoint`]): all bound at once (so
/// the kernel cannot hand out one twice), then released for the children to take.
pub fn free_ports<const N: usize>() -> anyhow::Result<[u16; N]> {
    let mut held = Vec::with_capacity(N);
    let mut ports = [0; N];
    for port in &mut ports {
        let l = std::net::UdpSocket::bind("127.0.0.1:0").context("finding a free loopback port")?;
        *port = l.local_addr()?.port();
        held.push(l);
    }
    Ok(ports)
}

/// The Zenoh endpoint of a loopback UDP port: QUIC, whose TLS with mutual
/// certificates proves the run's processes' identities to each other.
pub fn endpoint(port: u16) -> String {
    format!("quic/127.0.0.1:{port}")
}

/// The arguments every node gets from the launcher: robot, instance 0, the Zenoh
/// config of its identity, and its Zenoh endpoints on loopback.
pub fn node_args(robot: &str, zenoh_config: &Path, listen: u16, connect: &[u16]) -> Vec<String> {
    let mut a = ["--robot", robot, "--instance", "0", "--zenoh-config"].map(str::to_owned).to_vec();
    a.extend([zenoh_config.display().to_string(), "--listen".to_owned()]);
    a.push(endpoint(listen));
    for &p in connect {
        a.extend(["--connect".to_owned(), endpoint(p)]);
    }
    a
}

/// A node the launcher started, logging to `DIR/<name>.log`.
pub struct Proc {
    pub name: &'static str,
    child: Child,
    log: PathBuf,
    /// A program of the user's own: ending on the launcher's SIGTERM is a clean exit
    /// (the rig's nodes exit 0 on it).
    term_is_clean: bool,
}

impl Proc {
    pub fn spawn(name: &'static str, bin: &Path, args: &[String], log_dir: &Path) -> anyhow::Result<Self> {
        let mut cmd = Command::new(bin);
        cmd.args(args);
        Self::start(name, cmd, &bin.display().to_string(), log_dir, false)
    }

    /// A command line of the user's own, run as `sh -c 'exec LINE'` (so signals reach
    /// the program itself) with `env` added to the environment.
    pub fn spawn_shell(name: &'static str, line: &str, env: &[(&str, String)], log_dir: &Path) -> anyhow::Result<Self> {
        let mut cmd = Command::new("/bin/sh");
        cmd.arg("-c").arg(format!("exec {line}"));
        cmd.envs(env.iter().map(|(k, v)| (*k, v)));
        Self::start(name, cmd, &format!("`{line}`"), log_dir, true)
    }

    fn start(
        name: &'static str,
        mut cmd: Command,
        what: &str,
        log_dir: &Path,
        term_is_clean: bool,
    ) -> anyhow::Result<Self> {
        let log = log_dir.join(format!("{name}.log"));
        let file = std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
        let parent = std::process::id();
        // SAFETY: between fork and exec only async-signal-safe calls (prctl, getppid).
        // The child is sent SIGTERM when the thread that started it ends: a runtime
        // worker, which lives as long as rig (so a SIGKILLed rig leaves no node
        // running; the nodes stop cleanly on SIGTERM, can-bridge with zero then idle).
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // rig died before the prctl took effect.
                if libc::getppid() as u32 != parent {
                    return Err(std::io::Error::other("rig exited while starting its node"));
                }
                Ok(())
            });
        }
        let child = cmd
            .stdin(Stdio::null())
            .stdout(file.try_clone()?)
            .stderr(file)
            .kill_on_drop(true)
            .spawn()
            .with_context(|| format!("starting {what}"))?;
        Ok(Self { name, child, log, term_is_clean })
    }

    /// The last lines of its log.
    /// The child's process id, while it has not been waited for.
    pub fn pid(&self) -> Option<u32> {
        self.child.id()
    }

    pub fn tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(LOG_TAIL_LINES)..].join("\n")
    }

    /// Its exit status, if it has exited.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Asks it to stop (SIGTERM, then SIGCONT so a stopped node wakes to handle it):
    /// nodes leave the wheels stopped and exit cleanly.
    pub fn terminate(&self) {
        if let Some(pid) = self.child.id() {
            // SAFETY: kill(2) with a pid we own and valid signal numbers.
            unsafe {
                libc::kill(pid as libc::pid_t, libc::SIGTERM);
                libc::kill(pid as libc::pid_t, libc::SIGCONT);
            }
        }
    }

    /// Whether it is stopped (SIGSTOP, a debugger): state `T` or `t` in /proc.
    pub fn is_stopped(&self) -> bool {
        let Some(pid) = self.child.id() else { return false };
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        // The state follows the parenthesised command name, which may hold spaces.
        let state = stat.rsplit_once(") ").and_then(|(_, rest)| rest.chars().next());
        matches!(state, Some('T' | 't'))
    }

    /// Waits for it to exit; kills it after `within`.
    pub async fn wait(&mut self, within: Duration) -> anyhow::Result<ExitStatus> {
        match tokio::time::timeout(within, self.child.wait()).await {
            Ok(status) => Ok(status?),
            Err(_) => {
                self.child.start_kill()?;
                bail!(
                    "{} did not exit within {:.0} s and was killed; its log:\n{}",
                    self.name,
                    within.as_secs_f64(),
                    self.tail()
                )
            }
        }
    }

    /// Waits for it to exit and fails unless it exited successfully.
    pub async fn wait_success(&mut self) -> anyhow::Result<()> {
        let status = self.wait(EXIT_TIMEOUT).await?;
        let termed = std::os::unix::process::ExitStatusExt::signal(&status) == Some(libc::SIGTERM);
        if !(status.success() || self.term_is_clean && termed) {
            bail!("{} failed ({status}); its log:\n{}", self.name, self.tail());
        }
        Ok(())
    }

    /// Fails if it has exited: it must run for the whole run.
    pub fn check_running(&mut self, when: &str) -> anyhow::Result<()> {
        match self.exited() {
            Some(status) => bail!("{} exited {when} ({status}); its log:\n{}", self.name, self.tail()),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn free_ports_are_distinct() {
        for _ in 0..200 {
            let ports: [u16; 3] = super::free_ports().unwrap();
            assert!(ports[0] != ports[1] && ports[1] != ports[2] && ports[0] != ports[2], "{ports:?}");
        }
    }
}
