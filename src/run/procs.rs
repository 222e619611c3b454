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
    /// What it is, for messages: the binary, or the program's command line.
    what: String,
    /// The process group it leads (a program of the user's own): signals go to the
    /// whole group, and the group is killed when the run ends.
    group: Option<libc::pid_t>,
}

/// How [`Proc::start`] starts a child.
struct Start<'a> {
    /// The node's private key, handed over on fd [`KEY_FD`].
    key_pem: Option<&'a str>,
    /// A program of the user's own: its own process group, no capabilities.
    program: bool,
}

/// The file descriptor a node reads its key from.
const KEY_FD: i32 = 3;

/// A pipe holding `pem` (far below a pipe's capacity), its write end closed: the read
/// end, close-on-exec (only the node it is meant for gets it, on fd [`KEY_FD`]).
fn key_pipe(pem: &str) -> std::io::Result<std::os::fd::OwnedFd> {
    use std::os::fd::FromRawFd;
    let mut fds = [0; 2];
    // SAFETY: pipe2(2) fills the two descriptors, which are then owned here.
    if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: fresh descriptors from pipe2, owned by nothing else.
    let (read, write) =
        unsafe { (std::os::fd::OwnedFd::from_raw_fd(fds[0]), std::os::fd::OwnedFd::from_raw_fd(fds[1])) };
    std::io::Write::write_all(&mut std::fs::File::from(write), pem.as_bytes())?;
    Ok(read)
}

/// In a child before exec: no capability at all, now or after exec (the bounding set
/// emptied and, for root, SECBIT_NOROOT so exec grants none), and no way to gain one
/// (no_new_privs). A launcher that is not root has none to drop: the calls it may not
/// make (emptying the bounding set needs CAP_SETPCAP) are skipped.
///
/// # Safety
/// Async-signal-safe system calls only.
unsafe fn drop_privileges() -> std::io::Result<()> {
    const SECBIT_NOROOT: libc::c_ulong = 1 << 0;
    const SECBIT_NOROOT_LOCKED: libc::c_ulong = 1 << 1;
    const SECBIT_NO_SETUID_FIXUP: libc::c_ulong = 1 << 2;
    const SECBIT_NO_SETUID_FIXUP_LOCKED: libc::c_ulong = 1 << 3;
    const SECBIT_KEEP_CAPS_LOCKED: libc::c_ulong = 1 << 5;
    if libc::geteuid() == 0 {
        let bits = SECBIT_NOROOT
            | SECBIT_NOROOT_LOCKED
            | SECBIT_NO_SETUID_FIXUP
            | SECBIT_NO_SETUID_FIXUP_LOCKED
            | SECBIT_KEEP_CAPS_LOCKED;
        if libc::prctl(libc::PR_SET_SECUREBITS, bits) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        for cap in 0..64 {
            // Past the last capability the kernel knows: EINVAL, and done.
            if libc::prctl(libc::PR_CAPBSET_DROP, cap as libc::c_ulong) != 0 {
                break;
            }
        }
    }
    libc::prctl(libc::PR_CAP_AMBIENT, libc::PR_CAP_AMBIENT_CLEAR_ALL as libc::c_ulong, 0, 0, 0);
    // capset(2), version 3: effective, permitted and inheritable all empty.
    #[repr(C)]
    struct Header {
        version: u32,
        pid: i32,
    }
    #[repr(C)]
    struct Data {
        effective: u32,
        permitted: u32,
        inheritable: u32,
    }
    let header = Header { version: 0x2008_0522, pid: 0 };
    let data =
        [Data { effective: 0, permitted: 0, inheritable: 0 }, Data { effective: 0, permitted: 0, inheritable: 0 }];
    if libc::syscall(libc::SYS_capset, &header as *const Header, data.as_ptr()) != 0 {
        return Err(std::io::Error::last_os_error());
    }
    if libc::prctl(libc::PR_SET_NO_NEW_PRIVS, 1 as libc::c_ulong, 0, 0, 0) != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

/// Every pid this process started as a node or program ([`Proc`]).
fn spawned() -> &'static std::sync::Mutex<Vec<u32>> {
    static SPAWNED: std::sync::OnceLock<std::sync::Mutex<Vec<u32>>> = std::sync::OnceLock::new();
    SPAWNED.get_or_init(Default::default)
}

/// Makes this process the reaper of its descendants' orphans (PR_SET_CHILD_SUBREAPER):
/// a process a controller program started that left its parent (a double fork, a
/// setsid) becomes a child of the launcher, found and stopped by [`reap_strays`].
pub fn become_subreaper() {
    // SAFETY: prctl(2) with a constant argument.
    unsafe {
        libc::prctl(libc::PR_SET_CHILD_SUBREAPER, 1 as libc::c_ulong, 0, 0, 0);
    }
}

/// Kills (SIGKILL) and reaps every child of this process that it did not start as a
/// node and that left this process's group: what a run's programs left behind
/// (reparented here by [`become_subreaper`]), until none is left. Returns their pids.
pub fn reap_strays() -> Vec<u32> {
    let me = std::process::id();
    // SAFETY: getpgrp(2) takes nothing.
    let my_group = unsafe { libc::getpgrp() } as u32;
    let mut reaped = Vec::new();
    for _ in 0..100 {
        let known = spawned().lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone();
        let strays: Vec<u32> = children_of(me)
            .into_iter()
            .filter(|(pid, group)| !known.contains(pid) && *group != my_group)
            .map(|(pid, _)| pid)
            .collect();
        if strays.is_empty() {
            break;
        }
        for &pid in &strays {
            // SAFETY: kill(2) and waitpid(2) on a child of this process that no
            // runtime waits for (it was not started through tokio).
            unsafe {
                libc::kill(pid as libc::pid_t, libc::SIGKILL);
                libc::waitpid(pid as libc::pid_t, std::ptr::null_mut(), 0);
            }
        }
        reaped.extend(strays);
    }
    reaped
}

/// The children of `parent` with their process group, from /proc.
fn children_of(parent: u32) -> Vec<(u32, u32)> {
    let Ok(entries) = std::fs::read_dir("/proc") else { return Vec::new() };
    entries
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter_map(|pid| {
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
            // After the parenthesised name: state, ppid, pgrp.
            let rest = stat.rsplit_once(") ")?.1;
            let mut f = rest.split_whitespace().skip(1);
            let (ppid, pgrp) = (f.next()?.parse::<u32>().ok()?, f.next()?.parse::<u32>().ok()?);
            (ppid == parent).then_some((pid, pgrp))
        })
        .collect()
}

impl Proc {
    /// A node of the rig (through `wrapper`'s command, when given: `chrt -f 50 BIN
    /// ARGS…`) that gets its private key (PEM), if any, through a pipe on fd 3
    /// ([`rig_node::security::KEY_FD_ENV`]): the key is never a file.
    pub fn spawn_with_key(
        name: &'static str,
        wrapper: &[String],
        bin: &Path,
        args: &[String],
        log_dir: &Path,
        key_pem: Option<&str>,
    ) -> anyhow::Result<Self> {
        let (mut cmd, what) = match wrapper.split_first() {
            None => (Command::new(bin), bin.display().to_string()),
            Some((first, rest)) => {
                let mut c = Command::new(first);
                c.args(rest).arg(bin);
                (c, format!("{} {}", wrapper.join(" "), bin.display()))
            }
        };
        cmd.args(args);
        Self::start(name, cmd, &what, log_dir, Start { key_pem, program: false })
    }

    /// A command line of the user's own, run as `sh -c LINE` (so it may set variables,
    /// `cd` or chain commands; the shell's signals reach the program too, as the whole
    /// group is signalled) with `env` added to the environment, in a process group of
    /// its own (signalled as a whole), without any capability (a launcher run as root
    /// gives it none: it cannot read another process's memory or keys) and unable to
    /// gain privileges (no_new_privs).
    /// It starts in `cwd`, else in this process's directory.
    pub fn spawn_shell(
        name: &'static str,
        line: &str,
        env: &[(&str, String)],
        log_dir: &Path,
        cwd: Option<&Path>,
    ) -> anyhow::Result<Self> {
        let mut cmd = Command::new("/bin/sh");
        cmd.arg("-c").arg(line);
        if let Some(dir) = cwd {
            cmd.current_dir(dir);
        }
        cmd.envs(env.iter().map(|(k, v)| (*k, v)));
        cmd.process_group(0);
        Self::start(name, cmd, &format!("`{line}`"), log_dir, Start { key_pem: None, program: true })
    }

    fn start(name: &'static str, mut cmd: Command, what: &str, log_dir: &Path, how: Start<'_>) -> anyhow::Result<Self> {
        let log = log_dir.join(format!("{name}.log"));
        let file = std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
        let parent = std::process::id();
        let key_fd = match how.key_pem {
            Some(pem) => {
                cmd.env(rig_node::security::KEY_FD_ENV, KEY_FD.to_string());
                Some(key_pipe(pem).context("handing a node its key")?)
            }
            None => None,
        };
        let key_raw = key_fd.as_ref().map(std::os::fd::AsRawFd::as_raw_fd);
        let program = how.program;
        // SAFETY: between fork and exec only async-signal-safe calls (prctl, getppid,
        // dup2, fcntl, capset).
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
                if let Some(fd) = key_raw {
                    // On fd 3, without close-on-exec (dup2's copy has none).
                    let ok = if fd == KEY_FD {
                        libc::fcntl(fd, libc::F_SETFD, 0) == 0
                    } else {
                        libc::dup2(fd, KEY_FD) == KEY_FD
                    };
                    if !ok {
                        return Err(std::io::Error::last_os_error());
                    }
                }
                if program {
                    drop_privileges()?;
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
        drop(key_fd);
        if let Some(pid) = child.id() {
            spawned().lock().unwrap_or_else(std::sync::PoisonError::into_inner).push(pid);
        }
        let group = child.id().filter(|_| program).map(|pid| pid as libc::pid_t);
        Ok(Self { name, child, log, term_is_clean: program, group, what: what.to_owned() })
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

    /// What it said as it failed (its log's last `Error: …` line, without the prefix),
    /// once it has exited; it is given up to `within` to exit.
    pub fn last_error(&mut self, within: Duration) -> Option<String> {
        let deadline = std::time::Instant::now() + within;
        while self.exited().is_none() && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        let text = std::fs::read_to_string(&self.log).ok()?;
        text.lines().rev().find_map(|l| l.strip_prefix("Error: ")).map(str::to_owned)
    }

    /// Its exit status, if it has exited: a program once its shell and everything
    /// else of its process group has (`sh -c LINE` may leave LINE's program running).
    pub fn exited(&mut self) -> Option<ExitStatus> {
        let status = self.child.try_wait().ok().flatten()?;
        (!self.group_lives()).then_some(status)
    }

    /// Whether a program's process group still has a live member (not a zombie).
    fn group_lives(&self) -> bool {
        let Some(g) = self.group else { return false };
        let Ok(entries) = std::fs::read_dir("/proc") else { return false };
        entries.flatten().any(|e| {
            let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else { return false };
            // After the parenthesised name: state, ppid, pgrp.
            let Some((_, rest)) = stat.rsplit_once(") ") else { return false };
            let mut f = rest.split_whitespace();
            let (state, pgrp) = (f.next(), f.nth(1));
            state != Some("Z") && pgrp.and_then(|p| p.parse::<libc::pid_t>().ok()) == Some(g)
        })
    }

    /// Asks it to stop (SIGTERM, then SIGCONT so a stopped node wakes to handle it):
    /// nodes leave the wheels stopped and exit cleanly.
    pub fn terminate(&self) {
        if let Some(pid) = self.child.id() {
            // A program's whole group (its children too); a node alone.
            let target = self.group.map_or(pid as libc::pid_t, |g| -g);
            // SAFETY: kill(2) with a pid (or group) we own and valid signal numbers.
            unsafe {
                libc::kill(target, libc::SIGTERM);
                libc::kill(target, libc::SIGCONT);
            }
        }
    }

    /// A program's process group, killed (SIGKILL): what it started goes with it.
    pub fn kill_group(&self) {
        if let Some(g) = self.group {
            // SAFETY: kill(2) on the group this program led (its pid, which stays
            // the group's id while any member is left).
            unsafe { libc::kill(-g, libc::SIGKILL) };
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

    /// Waits for it to exit (a program: its whole process group); kills it after `within`.
    pub async fn wait(&mut self, within: Duration) -> anyhow::Result<ExitStatus> {
        let until = tokio::time::Instant::now() + within;
        let waited = match tokio::time::timeout(within, self.child.wait()).await {
            Ok(Ok(status)) => {
                // What the shell started may outlive it (a program deaf to SIGTERM).
                while self.group_lives() && tokio::time::Instant::now() < until {
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                if self.group_lives() {
                    Err(())
                } else {
                    Ok(status)
                }
            }
            Ok(Err(e)) => return Err(e.into()),
            Err(_) => Err(()),
        };
        match waited {
            Ok(status) => Ok(status),
            Err(()) => {
                self.kill_group();
                // Its shell may have exited already: nothing more to kill there.
                let _ = self.child.start_kill();
                if self.term_is_clean {
                    bail!(
                        "the controller program {} did not exit within {:.0} s of the launcher's SIGTERM and was killed",
                        self.what,
                        within.as_secs_f64()
                    );
                }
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

impl Drop for Proc {
    /// A program's process group ends with its handle: on a path that drops it without
    /// waiting for it (a run that never started: no liveliness token), what its shell
    /// started would otherwise run on, orphaned.
    fn drop(&mut self) {
        if self.group_lives() {
            self.kill_group();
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
