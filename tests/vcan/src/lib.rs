//! Helpers of the vcan test suite (see `tests/vcan/run`).

/// SO_RCVBUF on a socket (the kernel doubles it and caps it at rmem_max).
pub fn set_recv_buffer(fd: i32, bytes: i32) -> std::io::Result<()> {
    // SAFETY: setsockopt with a valid fd and a pointer to an i32 of the stated size.
    let rc = unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            (&bytes as *const i32).cast(),
            std::mem::size_of::<i32>() as libc::socklen_t,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().expect("repo root")
}

/// A workspace binary built beside this test (target/<profile>/NAME); tests/vcan/run
/// builds them before the suite.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    let dir = exe.parent().and_then(Path::parent).expect("target/<profile>/deps/..");
    let p = dir.join(name);
    assert!(p.is_file(), "{} not built: run `cargo build --release --workspace` (tests/vcan/run does)", p.display());
    p
}

/// `N` distinct free UDP ports on loopback for QUIC endpoints (all bound at once,
/// then released).
pub fn free_ports<const N: usize>() -> [u16; N] {
    let held: Vec<std::net::UdpSocket> = (0..N).map(|_| std::net::UdpSocket::bind("127.0.0.1:0").unwrap()).collect();
    std::array::from_fn(|i| held[i].local_addr().unwrap().port())
}

/// A child process whose stderr goes to DIR/NAME.log, killed when dropped.
pub struct Proc {
    pub child: Child,
    pub log: PathBuf,
}

impl Proc {
    pub fn spawn(dir: &Path, name: &str, args: &[String]) -> Proc {
        Self::spawn_program(dir, name, &bin(name), args)
    }

    /// `program` (not a workspace binary), its output in DIR/NAME.log.
    pub fn spawn_program(dir: &Path, name: &str, program: &Path, args: &[String]) -> Proc {
        let log = dir.join(format!("{name}.log"));
        let f = std::fs::File::create(&log).unwrap();
        let child = Command::new(program)
            .args(args)
            .current_dir(repo())
            .stdin(Stdio::null())
            .stdout(f.try_clone().unwrap())
            .stderr(f)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Proc { child, log }
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// SIGTERM, and up to 10 s to exit (SIGKILL then): a node's graceful stop.
    pub fn terminate(&mut self) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let t0 = std::time::Instant::now();
        while t0.elapsed() < std::time::Duration::from_secs(10) {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        self.kill9();
    }

    pub fn kill9(&mut self) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGKILL) };
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A CA, certificates and Zenoh configs for every identity of `robot` in
/// DIR/identities, made by `rig certs` as a deployment would; returns the directory.
pub fn identities(dir: &Path, robot: &str) -> PathBuf {
    let ids = dir.join("identities");
    let out = Command::new(bin("rig"))
        .args(["certs", "--robot", robot, "--out"])
        .arg(&ids)
        .output()
        .expect("running rig certs");
    assert!(out.status.success(), "rig certs failed: {}", String::from_utf8_lossy(&out.stderr));
    ids
}
