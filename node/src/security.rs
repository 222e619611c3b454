//! Who may put on the rig's keys, and the Zenoh security that proves it.
//!
//! Every process of the rig holds one certificate of an [`Identity`] (its common name
//! is the identity's name), signed by the run's or the deployment's own CA. Links are
//! QUIC (TLS 1.3) with mutual certificates, so a process without a certificate of that CA cannot
//! connect at all. On top, every process enforces the same Zenoh access control on
//! what arrives from each link: deny by default, and puts on a topic are accepted only
//! from the identities of [`proto::Topic::writers`] (ARCHITECTURE.md, "Trust").
//!
//! [`IdentitySet`] makes a CA and one certificate per identity into a directory and
//! writes one Zenoh config per identity beside them; [`insecurities`] says why a Zenoh
//! config does not give that protection.
//!
//! A run's own set ([`IdentitySet::ephemeral`]) keeps each process to its own key: no
//! CA key is ever written, and a private key is a file only for a program of the user's
//! own (a controller or a plant program needs it for its Zenoh config:
//! [`IdentitySet::write_key_file`]). The others stay in the launcher's memory and reach each node through an inherited pipe
//! ([`KEY_FD_ENV`], read once by [`crate::zenoh_config`] and put into the config
//! inline), and every process holding a key is not dumpable ([`not_dumpable`]: its
//! memory and file descriptors are closed to other processes of the same user). The
//! operator's and observer's keys of a run exist only where `--operator-keys DIR` asks
//! for them ([`IdentitySet::write_for`]).

use proto::keys::{Identity, Keys};
use proto::Topic;
use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair,
    KeyUsagePurpose,
};
use serde_json::{json, Value};
use std::io::Write;
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

/// Why an identity set could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SecurityError {
    #[error("making a certificate: {0}")]
    Cert(#[from] rcgen::Error),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("the install directory {0} is relative: the configs name their files by absolute paths")]
    RelativeInstallDir(PathBuf),
    #[error("{0}")]
    RobotName(#[from] proto::keys::InvalidRobotName),
    #[error("a set of identities is for at least one robot")]
    NoRobot,
    #[error("robot {0:?} is named twice")]
    RobotTwice(String),
    #[error("the Unix socket {0} is relative: give an absolute path, e.g. /run/rig/router.sock")]
    RelativeSocket(PathBuf),
    #[error("a fleet's set ({0} robots) has no one robot's services: make the robot's set with one --robot")]
    FleetServices(usize),
}

/// The robot's services, each the identity it proves and the systemd unit it runs as
/// (deploy/systemd): each unit loads its identity's files as systemd credentials, into
/// `/run/credentials/UNIT`, which only that unit's user can read.
pub const ROBOT_SERVICES: [(Identity, &str); 3] = [
    (Identity::Router, "rig-router.service"),
    (Identity::Plant, "rig-can-bridge.service"),
    (Identity::Controller, "rig-controller.service"),
];

/// The folder of a routed set ([`IdentitySet::create_routed`] with a robot install
/// directory) that holds what goes on the robot, and nothing else.
pub const ROBOT_DIR: &str = "robot";

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SecurityError + '_ {
    move |source| SecurityError::Io { path: path.to_owned(), source }
}

/// What the certificates of an [`IdentitySet`] are valid for.
#[derive(Debug, Clone)]
pub struct CertOptions {
    /// Host names and IP addresses the processes are reached at (subject alternative
    /// names; a connecting process checks the one it dialled).
    pub hosts: Vec<String>,
    /// Days from now until the certificates expire.
    pub valid_days: u32,
    /// The robots the set is for (valid robot names, at least one): each gets its own
    /// identities, whose puts the access control accepts on that robot's keys only
    /// (`rig/*/<robot>/…`). One robot: the files are flat in the set's directory;
    /// several (a fleet): each robot's are in `<dir>/<robot>/`.
    pub robots: Vec<String>,
}

impl CertOptions {
    /// For processes on this host only (`localhost` and `127.0.0.1`), for the robot
    /// [`proto::keys::DEFAULT_ROBOT`].
    pub fn loopback(valid_days: u32) -> Self {
        Self {
            hosts: vec!["localhost".into(), "127.0.0.1".into()],
            valid_days,
            robots: vec![proto::keys::DEFAULT_ROBOT.to_owned()],
        }
    }

    /// The same, for the robots `robots`.
    pub fn for_robots(mut self, robots: &[&str]) -> Self {
        self.robots = robots.iter().map(|r| (*r).to_owned()).collect();
        self
    }
}

/// The robot `id` acts for when made for `robot`: none for a fleet-wide identity.
pub fn own_robot(id: Identity, robot: &str) -> Option<&str> {
    (!id.fleet_wide()).then_some(robot)
}

/// The certificate common name and access-control subject of `id` on `robot`:
/// `<identity>.<robot>` (`controller.wheelbot`) for the identities that act for one
/// robot, the identity's own name for the fleet-wide ones ([`Identity::fleet_wide`]:
/// the router and the read-only observer).
pub fn subject_name(id: Identity, robot: &str) -> String {
    if id.fleet_wide() {
        id.name().to_owned()
    } else {
        format!("{}.{robot}", id.name())
    }
}

/// Every identity of a set for `robots`, with the robot it is made for: each robot's
/// own identities, and the fleet-wide ones once (with the first robot).
fn identities_of(robots: &[String]) -> impl Iterator<Item = (&str, Identity)> {
    robots.iter().enumerate().flat_map(|(i, robot)| {
        Identity::ALL.into_iter().filter(move |id| i == 0 || !id.fleet_wide()).map(move |id| (robot.as_str(), id))
    })
}

/// A CA and one certificate and key per identity, in one directory: `ca.pem`,
/// `<identity>.pem`, `<identity>.key` (mode 0600), and `<identity>.json5`, the Zenoh
/// config of a process of that identity.
pub struct IdentitySet {
    dir: PathBuf,
    /// Removed when dropped (the per-run set of `rig sim` and `rig hil`).
    ephemeral: bool,
    /// An ephemeral set's certificates and private keys (PEM), by identity; a key is
    /// also a file only once [`IdentitySet::write_key_file`] wrote it.
    held: Vec<(Identity, String, String)>,
    /// The robots the set is for ([`CertOptions::robots`]).
    robots: Vec<String>,
}

/// The environment variable naming the file descriptor a node reads its private key
/// from (PEM, to its end): the launcher's pipe, so that the key is never a file.
pub const KEY_FD_ENV: &str = "RIG_ZENOH_KEY_FD";

/// Makes this process not dumpable (`PR_SET_DUMPABLE` 0): no core dump, and its
/// `/proc/PID/mem`, `environ` and `fd`, and ptrace, are closed to every process
/// without CAP_SYS_PTRACE, the same user's included. Every process of the rig that
/// holds a private key calls it before it reads one.
pub fn not_dumpable() {
    // SAFETY: prctl(2) with PR_SET_DUMPABLE and a constant argument.
    unsafe {
        libc::prctl(
            libc::PR_SET_DUMPABLE,
            0 as libc::c_ulong,
            0 as libc::c_ulong,
            0 as libc::c_ulong,
            0 as libc::c_ulong,
        );
    }
}

/// Whether this process is dumpable (`PR_GET_DUMPABLE`).
pub fn is_dumpable() -> bool {
    // SAFETY: prctl(2) with PR_GET_DUMPABLE takes no pointer.
    unsafe { libc::prctl(libc::PR_GET_DUMPABLE) == 1 }
}

/// Puts the private key `pem` into `config` inline (base64), for both ends of a link,
/// in place of the key files it names.
pub fn insert_private_key(config: &mut zenoh::Config, pem: &str) -> Result<(), String> {
    let b64 = format!("\"{}\"", base64(pem.as_bytes()));
    for end in ["listen", "connect"] {
        config
            .insert_json5(&format!("transport/link/tls/{end}_private_key"), "null")
            .map_err(|e| format!("transport/link/tls/{end}_private_key: {e}"))?;
        config
            .insert_json5(&format!("transport/link/tls/{end}_private_key_base64"), &b64)
            .map_err(|e| format!("transport/link/tls/{end}_private_key_base64: {e}"))?;
    }
    Ok(())
}

/// Standard base64 with padding (RFC 4648 section 4), as Zenoh's `*_base64` keys take it.
fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(A[((n >> (18 - 6 * i)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

impl IdentitySet {
    /// Makes the set into `dir`, which must not exist (it is created with mode 0700).
    /// The configs name the files under `files_at` (where they will be installed;
    /// `dir` itself if `None`), listen on `listen` and connect to `connect`.
    pub fn create(
        dir: &Path,
        options: &CertOptions,
        files_at: Option<&Path>,
        listen: &[String],
        connect: &[String],
    ) -> Result<Self, SecurityError> {
        let files_at = files_at_absolute(dir, files_at)?;
        let robots = &options.robots;
        Self::create_with(dir, options, |robot, id, stem| {
            zenoh_config_text(&files_at, stem, own_robot(id, robot), robots, listen, connect)
        })
    }

    /// Makes the set into `dir` for processes linked through one router at
    /// `router` (e.g. `quic/robot.local:7447`): `router.json5` is the router's config,
    /// every other identity's config is a client of it.
    ///
    /// With `socket` (an absolute path), the router also listens on a Unix stream socket
    /// there, for the processes on its own host: every identity but the router's gets a
    /// second config, `NAME.unix.json5`, a client of that socket, and a password of its
    /// own ([`LocalSocket`]). Those passwords are in every client config (Zenoh asks
    /// every link of a router that has a dictionary for one, QUIC too), so every config
    /// of such a set is mode 0600, and in the router's dictionary, `router.passwords`.
    ///
    /// With `robot_install` (where the robot's files will be, e.g. /etc/rig/certs), the
    /// set also has [`ROBOT_DIR`]: what the robot's services ([`ROBOT_SERVICES`]) load
    /// as systemd credentials, and nothing of the other identities. Each of their
    /// configs names its files in its unit's credentials directory, and the router's
    /// dictionary is there too (empty without a socket). The other configs name the
    /// files where the set is made (the bench PC's).
    pub fn create_routed(
        dir: &Path,
        options: &CertOptions,
        robot_install: Option<&Path>,
        router: &str,
        socket: Option<&Path>,
    ) -> Result<Self, SecurityError> {
        files_at_absolute(dir, robot_install)?;
        if robot_install.is_some() && options.robots.len() > 1 {
            return Err(SecurityError::FleetServices(options.robots.len()));
        }
        let files_at = files_at_absolute(dir, None)?;
        let robots = &options.robots;
        let local = match socket {
            None => None,
            Some(path) if !path.is_absolute() => return Err(SecurityError::RelativeSocket(path.to_owned())),
            Some(path) => Some(LocalSocket::new(path, robots, &files_at)?),
        };
        let mode = if local.is_some() { 0o600 } else { 0o644 };
        let set = Self::create_keeping(
            dir,
            options,
            |robot, id, stem| {
                routed_config_text(&files_at, stem, id, own_robot(id, robot), robots, router, local.as_ref(), false)
            },
            false,
            mode,
        )?;
        if let Some(local) = &local {
            write_file(&set.dir.join(LocalSocket::DICTIONARY), local.dictionary().as_bytes(), 0o600)?;
            for (robot, id) in identities_of(&set.robots).filter(|&(_, id)| id != Identity::Router) {
                let stem = set.stem(robot, id);
                let text =
                    routed_config_text(&files_at, &stem, id, own_robot(id, robot), robots, router, Some(local), true);
                write_file(&set.dir.join(format!("{}.unix.json5", stem.display())), text.as_bytes(), 0o600)?;
            }
        }
        if robot_install.is_some() {
            set.write_robot_services(router, local.as_ref())?;
        }
        Ok(set)
    }

    /// [`ROBOT_DIR`]: for each of [`ROBOT_SERVICES`], its certificate, key and config
    /// (through the router's socket where the set has one), naming its credentials; the
    /// CA; and the router's dictionary. All 0600: systemd reads them as root.
    fn write_robot_services(&self, router: &str, local: Option<&LocalSocket>) -> Result<(), SecurityError> {
        let out = self.dir.join(ROBOT_DIR);
        std::fs::DirBuilder::new().mode(0o700).create(&out).map_err(io(&out))?;
        let copy = |name: &str| -> Result<(), SecurityError> {
            let from = self.dir.join(name);
            let bytes = std::fs::read(&from).map_err(io(&from))?;
            write_file(&out.join(name), &bytes, 0o600)
        };
        copy("ca.pem")?;
        let robot = self.robots[0].as_str();
        for (id, unit) in ROBOT_SERVICES {
            let credentials = Path::new("/run/credentials").join(unit);
            let stem = PathBuf::from(id.name());
            copy(&format!("{}.pem", id.name()))?;
            copy(&format!("{}.key", id.name()))?;
            let socket =
                local.map(|s| LocalSocket { dictionary_at: credentials.join(LocalSocket::DICTIONARY), ..s.clone() });
            let over_socket = socket.is_some() && id != Identity::Router;
            let text = routed_config_text(
                &credentials,
                &stem,
                id,
                own_robot(id, robot),
                &self.robots,
                router,
                socket.as_ref(),
                over_socket,
            );
            write_file(&out.join(format!("{}.json5", id.name())), text.as_bytes(), 0o600)?;
        }
        let dictionary = local.map(LocalSocket::dictionary).unwrap_or_default();
        write_file(&out.join(LocalSocket::DICTIONARY), dictionary.as_bytes(), 0o600)
    }

    /// The path of the config of `id` (of the set's first robot) that links through the
    /// router's Unix socket (`create_routed` with a socket).
    pub fn unix_config_path(&self, id: Identity) -> PathBuf {
        self.file(&self.robots[0], id, "unix.json5")
    }

    fn create_with(
        dir: &Path,
        options: &CertOptions,
        config_of: impl Fn(&str, Identity, &Path) -> String,
    ) -> Result<Self, SecurityError> {
        Self::create_keeping(dir, options, config_of, false, 0o644)
    }

    /// Makes the set; `hold` keeps the private keys in memory, writing only the
    /// controller's (an ephemeral set); the configs are written with mode `config_mode`.
    fn create_keeping(
        dir: &Path,
        options: &CertOptions,
        config_of: impl Fn(&str, Identity, &Path) -> String,
        hold: bool,
        config_mode: u32,
    ) -> Result<Self, SecurityError> {
        if options.robots.is_empty() {
            return Err(SecurityError::NoRobot);
        }
        for (i, r) in options.robots.iter().enumerate() {
            proto::keys::Keys::new(r)?;
            if options.robots[..i].contains(r) {
                return Err(SecurityError::RobotTwice(r.clone()));
            }
        }
        std::fs::DirBuilder::new().mode(0o700).create(dir).map_err(io(dir))?;
        let dir = &std::path::absolute(dir).map_err(io(dir))?;
        let mut set = Self { dir: dir.to_owned(), ephemeral: false, held: Vec::new(), robots: options.robots.clone() };
        let ca = certificate_authority(options)?;
        write_file(&set.ca_path(), ca.pem().as_bytes(), 0o644)?;
        if set.is_fleet() {
            for r in &set.robots {
                let sub = dir.join(r);
                std::fs::DirBuilder::new().mode(0o700).create(&sub).map_err(io(&sub))?;
            }
        }
        for (robot, id) in identities_of(&options.robots) {
            let (cert, key) = leaf(&ca, &subject_name(id, robot), options)?;
            let stem = set.stem(robot, id);
            write_file(&set.dir.join(format!("{}.pem", stem.display())), cert.as_bytes(), 0o644)?;
            if !hold {
                write_file(&set.dir.join(format!("{}.key", stem.display())), key.as_bytes(), 0o600)?;
            }
            let config = config_of(robot, id, &stem);
            write_file(&set.dir.join(format!("{}.json5", stem.display())), config.as_bytes(), config_mode)?;
            if hold {
                set.held.push((id, cert, key));
            }
        }
        Ok(set)
    }

    /// Whether the set is for several robots (files in a directory per robot).
    fn is_fleet(&self) -> bool {
        self.robots.len() > 1
    }

    /// The path, relative to the set's directory and without extension, of the files
    /// of `id` on `robot`: `controller`, or in a fleet `alpha/controller` (the
    /// fleet-wide identities stay at the top).
    fn stem(&self, robot: &str, id: Identity) -> PathBuf {
        match self.is_fleet() && !id.fleet_wide() {
            true => Path::new(robot).join(id.name()),
            false => PathBuf::from(id.name()),
        }
    }

    /// The robots the set is for.
    pub fn robots(&self) -> &[String] {
        &self.robots
    }

    /// The private key (PEM) of `id` held in memory (an ephemeral set).
    pub fn key_pem(&self, id: Identity) -> Option<&str> {
        self.held.iter().find(|(i, ..)| *i == id).map(|(_, _, k)| k.as_str())
    }

    /// Writes the identities `ids` of an ephemeral set into `dir` (made with mode 0700;
    /// it must not exist): the CA's certificate and, per identity, its certificate, key
    /// and Zenoh config (no endpoints: give `--connect`), for the operator's tools
    /// against a running run (`rig sim --operator-keys DIR`).
    pub fn write_for(&self, dir: &Path, ids: &[Identity]) -> Result<(), SecurityError> {
        std::fs::DirBuilder::new().mode(0o700).create(dir).map_err(io(dir))?;
        let abs = std::path::absolute(dir).map_err(io(dir))?;
        let ca = std::fs::read(self.ca_path()).map_err(io(&self.ca_path()))?;
        write_file(&abs.join("ca.pem"), &ca, 0o644)?;
        for &id in ids {
            let Some((_, cert, key)) = self.held.iter().find(|(i, ..)| *i == id) else { continue };
            write_file(&abs.join(format!("{}.pem", id.name())), cert.as_bytes(), 0o644)?;
            write_file(&abs.join(format!("{}.key", id.name())), key.as_bytes(), 0o600)?;
            let config =
                zenoh_config_text(&abs, Path::new(id.name()), own_robot(id, &self.robots[0]), &self.robots, &[], &[]);
            write_file(&abs.join(format!("{}.json5", id.name())), config.as_bytes(), 0o644)?;
        }
        Ok(())
    }

    /// A fresh set for one run on this host, in a new directory under the system's
    /// temporary directory, removed when the set is dropped. Its name holds this
    /// process's pid namespace ([`pid_space`]), pid and start time (and the set's
    /// number in this process), so that the sets of
    /// launchers that were killed before they could remove theirs (SIGKILL) are
    /// removed here, by the next one; a set of another kernel or pid namespace sharing
    /// the directory (a VM, a container) is never taken for a dead one.
    pub fn ephemeral(robot: &str) -> Result<Self, SecurityError> {
        let tmp = std::env::temp_dir();
        remove_dead_ephemeral_sets(&tmp);
        let pid = std::process::id();
        let start = process_start_ticks(pid).unwrap_or(0);
        // A process may hold several (a benchmark beside the runs it launches).
        static MADE: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = MADE.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = tmp.join(format!("{EPHEMERAL_PREFIX}{}-{pid}-{start}-{n}", pid_space()));
        let files_at = files_at_absolute(&dir, None)?;
        let robots = [robot.to_owned()];
        let config_of =
            |_: &str, id, stem: &Path| zenoh_config_text(&files_at, stem, own_robot(id, robot), &robots, &[], &[]);
        let options = CertOptions::loopback(2).for_robots(&[robot]);
        let mut set = Self::create_keeping(&dir, &options, config_of, true, 0o644)?;
        set.ephemeral = true;
        Ok(set)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The private key of `id` as its file ([`Self::key_path`], mode 0600), for a
    /// program of the user's own whose Zenoh config names it: written from the held
    /// key of an ephemeral set (once), already there in any other.
    pub fn write_key_file(&self, id: Identity) -> Result<PathBuf, SecurityError> {
        let path = self.key_path(id);
        match self.key_pem(id) {
            Some(pem) if !path.exists() => write_file(&path, pem.as_bytes(), 0o600)?,
            _ => {}
        }
        Ok(path)
    }
    pub fn ca_path(&self) -> PathBuf {
        self.dir.join("ca.pem")
    }
    /// The certificate of `id` on the set's (first) robot.
    pub fn cert_path(&self, id: Identity) -> PathBuf {
        self.file(&self.robots[0], id, "pem")
    }
    /// The private key of `id` on the set's (first) robot.
    pub fn key_path(&self, id: Identity) -> PathBuf {
        self.file(&self.robots[0], id, "key")
    }
    /// The Zenoh config of a process of identity `id` on the set's (first) robot.
    pub fn config_path(&self, id: Identity) -> PathBuf {
        self.config_path_of(&self.robots[0], id)
    }
    /// The Zenoh config of a process of identity `id` on `robot` (one of the set's).
    pub fn config_path_of(&self, robot: &str, id: Identity) -> PathBuf {
        self.file(robot, id, "json5")
    }
    fn file(&self, robot: &str, id: Identity, ext: &str) -> PathBuf {
        self.dir.join(format!("{}.{ext}", self.stem(robot, id).display()))
    }
}

/// The directory names of the per-run sets:
/// `rig-identities-<pid space>-<pid>-<start ticks>`.
pub const EPHEMERAL_PREFIX: &str = "rig-identities-";

/// This process's space of pids: the kernel's boot id (its first 8 hex digits) and
/// the pid namespace's inode, e.g. `3586c5c7.4026531836`. Only there do a pid and a
/// start time name one process.
pub fn pid_space() -> String {
    let boot = std::fs::read_to_string("/proc/sys/kernel/random/boot_id").unwrap_or_default();
    let boot: String = boot.chars().filter(char::is_ascii_hexdigit).take(8).collect();
    let ns = std::fs::read_link("/proc/self/ns/pid").map(|p| p.display().to_string()).unwrap_or_default();
    let ns: String = ns.chars().filter(char::is_ascii_digit).collect();
    format!("{}.{}", if boot.is_empty() { "0" } else { &boot }, if ns.is_empty() { "0" } else { &ns })
}

/// When process `pid` started, in clock ticks after boot (field 22 of
/// /proc/PID/stat): with the pid, it names one process, even after the pid is reused.
pub fn process_start_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces.
    let after = &stat[stat.rfind(')')? + 1..];
    after.split_whitespace().nth(19)?.parse().ok()
}

/// Removes, from `tmp`, the per-run identity sets of this user and pid space whose
/// launcher is no longer running (no process with that pid and start time). Returns
/// how many.
pub fn remove_dead_ephemeral_sets(tmp: &Path) -> usize {
    use std::os::unix::fs::MetadataExt;
    let Ok(entries) = std::fs::read_dir(tmp) else { return 0 };
    // SAFETY: geteuid has no preconditions and cannot fail.
    let uid = unsafe { libc::geteuid() };
    let ours = format!("{EPHEMERAL_PREFIX}{}-", pid_space());
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(rest) = name.to_str().and_then(|n| n.strip_prefix(ours.as_str())) else { continue };
        // `<pid>-<start>`, then the set's number in its process, if any.
        let mut parts = rest.split('-');
        let (Some(pid), Some(start)) = (parts.next(), parts.next()) else { continue };
        let (Ok(pid), Ok(start)) = (pid.parse::<u32>(), start.parse::<u64>()) else { continue };
        let path = entry.path();
        let ours = std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_dir() && m.uid() == uid);
        if ours && process_start_ticks(pid) != Some(start) && std::fs::remove_dir_all(&path).is_ok() {
            tracing::info!("removed {}, the identities of a launcher that is gone (pid {pid})", path.display());
            removed += 1;
        }
    }
    removed
}

impl Drop for IdentitySet {
    fn drop(&mut self) {
        if self.ephemeral {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Where the configs say the files are, as an absolute path, so that a process reads
/// them from whatever directory it starts in: `files_at` (which must be absolute: it
/// names a place on the host the files are installed on) or `dir` made absolute.
fn files_at_absolute(dir: &Path, files_at: Option<&Path>) -> Result<PathBuf, SecurityError> {
    match files_at {
        Some(p) if p.is_absolute() => Ok(p.to_owned()),
        Some(p) => Err(SecurityError::RelativeInstallDir(p.to_owned())),
        None => std::path::absolute(dir).map_err(io(dir)),
    }
}

fn write_file(path: &Path, bytes: &[u8], mode: u32) -> Result<(), SecurityError> {
    let mut f = std::fs::OpenOptions::new().write(true).create_new(true).mode(mode).open(path).map_err(io(path))?;
    f.write_all(bytes).map_err(io(path))
}

fn validity(params: &mut CertificateParams, options: &CertOptions) {
    let now = time::OffsetDateTime::now_utc();
    // A day back, so a host whose clock is a little behind accepts a fresh set.
    params.not_before = now - time::Duration::days(1);
    params.not_after = now + time::Duration::days(i64::from(options.valid_days));
}

fn certificate_authority(options: &CertOptions) -> Result<CertifiedIssuer<'static, KeyPair>, rcgen::Error> {
    let mut p = CertificateParams::new(Vec::<String>::new())?;
    p.distinguished_name.push(DnType::CommonName, "rig CA");
    p.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
    validity(&mut p, options);
    CertifiedIssuer::self_signed(p, KeyPair::generate()?)
}

/// The certificate and key (PEM) of `id`, signed by `ca`; good for both ends of a
/// link (every process listens and connects).
fn leaf(
    ca: &CertifiedIssuer<'_, KeyPair>,
    common_name: &str,
    options: &CertOptions,
) -> Result<(String, String), rcgen::Error> {
    let mut p = CertificateParams::new(options.hosts.clone())?;
    p.distinguished_name.push(DnType::CommonName, common_name);
    p.is_ca = IsCa::ExplicitNoCa;
    p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    p.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
    validity(&mut p, options);
    let key = KeyPair::generate()?;
    let cert = p.signed_by(&key, ca)?;
    Ok((cert.pem(), key.serialize_pem()))
}

/// The Zenoh access control every process of the rig enforces, for the robots
/// `robots`: deny by default; every identity may subscribe and is delivered samples;
/// puts are accepted from the writers of each topic only ([`proto::Topic::writers`]),
/// liveliness tokens from the run's processes only, and each of those only on the keys
/// of its own robot (`rig/*/<robot>/…`, any protocol version): robot A's controller
/// cannot drive robot B.
pub fn access_control(robots: &[String]) -> Value {
    access_control_with(robots, None, Forwarded::Accepted)
}

/// Whether a config accepts what the router (a peer proving the router's certificate)
/// forwards.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Forwarded {
    /// Every process behind a router: what it forwards was checked where it entered
    /// the router, against the certificate of the process that put it.
    Accepted,
    /// The router itself. Nothing links to it as a router, so a client proving the
    /// router's certificate (its key stolen) has only what the table gives every
    /// subject: it may subscribe, and put nothing.
    Refused,
}

/// Which side of a router's Unix socket ([`LocalSocket`]) a config is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SocketSide {
    /// The router: each client on the socket is the identity whose user name and
    /// password it proved (Zenoh's user/password authentication), and only over that
    /// link (`link_protocols`: a QUIC link is known by its certificate alone).
    Router,
    /// A client linked through the socket: its one Unix link is to the router, whose
    /// socket is in a directory only the router's user may write (docs/src/security.md,
    /// "The router's Unix socket"), so what arrives over it is the router's.
    Client,
}

/// [`access_control`], with the subjects of one side of a router's Unix socket.
pub fn access_control_with(robots: &[String], socket: Option<SocketSide>, forwarded: Forwarded) -> Value {
    let scoped = |id: Identity| -> Vec<(String, &str)> {
        match id.fleet_wide() {
            true => vec![(id.name().to_owned(), "")],
            false => robots.iter().map(|r| (subject_name(id, r), r.as_str())).collect(),
        }
    };
    let all: Vec<String> = Identity::ALL.into_iter().flat_map(scoped).map(|(n, _)| n).collect();
    let mut rules = vec![
        json!({
            "id": "subscribe",
            "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": [Keys::everything()],
        }),
        json!({
            "id": "deliver",
            "messages": ["put", "liveliness_token"],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [Keys::everything()],
        }),
    ];
    let mut policies = vec![json!({ "id": "everyone", "rules": ["subscribe", "deliver"], "subjects": all })];
    // What a router forwards was checked where it entered the router, against the
    // certificate of the process that put it.
    if forwarded == Forwarded::Accepted {
        rules.push(json!({
            "id": "forwarded",
            "messages": ["put", "liveliness_token"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [Keys::everything()],
        }));
        let router_subjects = match socket {
            Some(SocketSide::Client) => json!([Identity::Router.name(), UNIX_ROUTER_SUBJECT]),
            _ => json!([Identity::Router.name()]),
        };
        policies.push(json!({ "id": "router", "rules": ["forwarded"], "subjects": router_subjects }));
    }
    for id in Identity::ALL.into_iter().filter(|id| !id.fleet_wide()) {
        for (subject, robot) in scoped(id) {
            let mut own = Vec::new();
            let topics: Vec<String> = Topic::ALL
                .into_iter()
                .filter(|t| t.writers().contains(&id))
                .map(|t| Keys::robot_any_version(robot, t))
                .collect();
            if !topics.is_empty() {
                let rule = format!("{subject}-puts");
                rules.push(ingress_allow(&rule, "put", topics));
                own.push(rule);
            }
            if id.declares_liveliness() {
                let rule = format!("{subject}-liveliness");
                rules.push(ingress_allow(&rule, "liveliness_token", vec![Keys::alive_any_version(robot)]));
                own.push(rule);
            }
            if !own.is_empty() {
                let mut who = vec![subject.clone()];
                if socket == Some(SocketSide::Router) {
                    who.push(unix_subject(&subject));
                }
                policies.push(json!({ "id": subject, "rules": own, "subjects": who }));
            }
        }
    }
    let mut subjects: Vec<Value> = all.iter().map(|n| json!({ "id": n, "cert_common_names": [n] })).collect();
    match socket {
        Some(SocketSide::Router) => {
            // Every identity but the router's, which never links to itself.
            let clients: Vec<&String> = all.iter().filter(|n| n.as_str() != Identity::Router.name()).collect();
            policies[0]["subjects"]
                .as_array_mut()
                .expect("a list")
                .extend(clients.iter().map(|n| json!(unix_subject(n))));
            subjects.extend(
                clients
                    .iter()
                    .map(|n| json!({ "id": unix_subject(n), "usernames": [n], "link_protocols": ["unixsock-stream"] })),
            );
        }
        Some(SocketSide::Client) => {
            // Subscribing and delivery (egress) towards the router, and what it forwards.
            policies[0]["subjects"].as_array_mut().expect("a list").push(json!(UNIX_ROUTER_SUBJECT));
            subjects.push(json!({ "id": UNIX_ROUTER_SUBJECT, "link_protocols": ["unixsock-stream"] }));
        }
        None => {}
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// The subject of a client of the router's Unix socket: identity `name`, proven by its
/// user name and password, over that link only.
fn unix_subject(name: &str) -> String {
    format!("{name}@unixsock")
}

/// A client's subject for the router at the other end of its Unix socket.
const UNIX_ROUTER_SUBJECT: &str = "router@unixsock";

/// The router's Unix stream socket for the processes on its host, and each identity's
/// password on it: `rig certs --router … --unix-socket PATH`.
///
/// Zenoh's user/password authentication proves the connecting side only (an HMAC of
/// the password over the acceptor's nonce), so the socket is sound only where no
/// other process can take its place: in a directory only the router's user may write
/// (`RuntimeDirectory=rig` of rig-router.service). Each identity's password is its own
/// and is held by that identity and the router alone, so a process that knows one can
/// prove nothing but that identity, as with its certificate.
#[derive(Debug, Clone)]
pub struct LocalSocket {
    path: PathBuf,
    /// (subject name, password), every identity but the router.
    passwords: Vec<(String, String)>,
    /// Where the dictionary will be: the set's install directory.
    dictionary_at: PathBuf,
}

impl LocalSocket {
    /// The router's dictionary file, in the set's directory.
    pub const DICTIONARY: &'static str = "router.passwords";

    fn new(path: &Path, robots: &[String], files_at: &Path) -> Result<Self, SecurityError> {
        let passwords = identities_of(robots)
            .filter(|&(_, id)| id != Identity::Router)
            .map(|(robot, id)| Ok((subject_name(id, robot), random_password()?)))
            .collect::<Result<_, SecurityError>>()?;
        Ok(Self { path: path.to_owned(), passwords, dictionary_at: files_at.join(Self::DICTIONARY) })
    }

    /// The socket's Zenoh endpoint.
    pub fn endpoint(&self) -> String {
        format!("unixsock-stream/{}", self.path.display())
    }

    fn password(&self, subject: &str) -> Option<&str> {
        self.passwords.iter().find(|(s, _)| s == subject).map(|(_, p)| p.as_str())
    }

    /// Zenoh's dictionary file: `user:password`, a line each.
    fn dictionary(&self) -> String {
        self.passwords.iter().map(|(u, p)| format!("{u}:{p}\n")).collect()
    }
}

/// 32 random bytes from the kernel, in hex.
fn random_password() -> Result<String, SecurityError> {
    use std::io::Read;
    let path = Path::new("/dev/urandom");
    let mut bytes = [0u8; 32];
    std::fs::File::open(path).and_then(|mut f| f.read_exact(&mut bytes)).map_err(io(path))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

fn ingress_allow(id: &str, message: &str, key_exprs: Vec<String>) -> Value {
    json!({ "id": id, "messages": [message], "flows": ["ingress"], "permission": "allow", "key_exprs": key_exprs })
}

/// The Zenoh config (JSON5) of a process of identity `id` whose certificate files are
/// in `files_at`: the embedded default's settings, QUIC with mutual certificates on
/// every link, and [`access_control`].
pub fn zenoh_config_text(
    files_at: &Path,
    stem: &Path,
    robot: Option<&str>,
    robots: &[String],
    listen: &[String],
    connect: &[String],
) -> String {
    let listen = if listen.is_empty() { vec!["quic/127.0.0.1:0".to_owned()] } else { listen.to_vec() };
    let links = json!({
        "mode": "peer",
        "listen": { "endpoints": listen },
        "connect": { "endpoints": connect },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": true } },
    });
    // Zenoh's 10 s lease: a loaded or emulated host must not lose the links of its
    // loopback mesh over a pause.
    let note = "--listen and --connect replace the lists below";
    config_text(files_at, stem, robot, robots, Links { value: links, lease_ms: None, socket: None, auth: None, note })
}

/// The Zenoh config (JSON5) of a process of identity `id` linked through the router at
/// `router`: the router listens on its port on every address; the others are its
/// clients, waiting for it and reconnecting when it restarts. Leases of 1 s, so a dead
/// process or router is noticed within 1 s (deploy/zenoh/router.json5).
///
/// With `socket`, the router listens on it too and takes each client's password from its
/// dictionary; every client proves its identity's password; and with `over_socket` the
/// client connects through the socket instead of `router`.
#[allow(clippy::too_many_arguments)]
pub fn routed_config_text(
    files_at: &Path,
    stem: &Path,
    id: Identity,
    robot: Option<&str>,
    robots: &[String],
    router: &str,
    socket: Option<&LocalSocket>,
    over_socket: bool,
) -> String {
    let port = router.rsplit(':').next().unwrap_or("7447");
    let links = if id == Identity::Router {
        let mut listen = vec![format!("quic/0.0.0.0:{port}")];
        listen.extend(socket.map(LocalSocket::endpoint));
        json!({
            "mode": "router",
            "listen": { "endpoints": listen },
            "scouting": { "multicast": { "enabled": false } },
        })
    } else {
        let mut connect = robot_client()["connect"].clone();
        connect["endpoints"] = match (socket, over_socket) {
            (Some(s), true) => json!([s.endpoint()]),
            _ => json!([router]),
        };
        json!({
            "mode": "client",
            "listen": { "endpoints": [] },
            "connect": connect,
            "scouting": { "multicast": { "enabled": false } },
        })
    };
    let side = match (socket, id, over_socket) {
        (None, ..) => None,
        (Some(_), Identity::Router, _) => Some(SocketSide::Router),
        (Some(_), _, true) => Some(SocketSide::Client),
        // A client over QUIC proves its password too, but its link is known by the
        // router's certificate.
        (Some(_), _, false) => None,
    };
    let auth = socket.and_then(|s| {
        let subject = robot.map_or_else(|| id.name().to_owned(), |r| subject_name(id, r));
        match (id, s.password(&subject)) {
            (Identity::Router, _) => {
                Some(json!({ "usrpwd": { "dictionary_file": s.dictionary_at.display().to_string() } }))
            }
            (_, Some(p)) => Some(json!({ "usrpwd": { "user": subject, "password": p } })),
            (_, None) => None,
        }
    });
    // Between hosts, the robot config's lease (1 s): a dead process or router is
    // noticed within it.
    let lease_ms = robot_client()["transport"]["link"]["tx"]["lease"].as_u64().unwrap_or(1000);
    let note = "--connect (clients) and --listen (the router) replace the lists below";
    config_text(
        files_at,
        stem,
        robot,
        robots,
        Links { value: links, lease_ms: Some(lease_ms), socket: side, auth, note },
    )
}

/// deploy/zenoh/robot.json5 (a node's plain client config for a router), the one source
/// of the client settings a routed secure config takes: how it waits for and retries the
/// router (`connect`: timeout, exit_on_failure, retry) and its link lease.
fn robot_client() -> Value {
    let text = crate::config::EMBEDDED
        .iter()
        .find(|(rel, _)| *rel == "zenoh/robot.json5")
        .map(|(_, text)| *text)
        .expect("deploy/zenoh/robot.json5 is embedded");
    json5::from_str(text).expect("deploy/zenoh/robot.json5 parses (checked by the config tests)")
}

/// How a config links: what [`config_text`] adds the rig's settings to.
struct Links<'a> {
    /// mode, listen, connect, scouting.
    value: Value,
    /// The link lease (4 keep-alives per lease), if not Zenoh's.
    lease_ms: Option<u64>,
    /// The side of a router's Unix socket the config is on, if any.
    socket: Option<SocketSide>,
    /// `transport/auth` (user/password), if any.
    auth: Option<Value>,
    /// What the header says of the endpoints.
    note: &'a str,
}

/// `links` with the rig's transport, TLS and access control settings.
fn config_text(files_at: &Path, stem: &Path, robot: Option<&str>, robots: &[String], links: Links) -> String {
    let file = |name: String| files_at.join(name).display().to_string();
    let stem = stem.display();
    let Links { value: mut config, lease_ms, socket, auth, note: endpoints_note } = links;
    config["transport"] = json!({
            // Zenoh's low-latency transport: no batching (QoS must be off with it). It
            // took a fifth off the round trip here (docs/src/timing.md, "Real time"); every peer
            // must use it alike.
            "unicast": { "lowlatency": true, "qos": { "enabled": false } },
            // Every link is a network link: no shared memory. A client built with it
            // (eclipse-zenoh's Python wheel) would otherwise map a POSIX segment at
            // start-up, which fails where there is no /dev/shm (the vcan guest).
            "shared_memory": { "enabled": false },
            "link": {
                "tls": {
                "root_ca_certificate": file("ca.pem".into()),
                "listen_certificate": file(format!("{stem}.pem")),
                "listen_private_key": file(format!("{stem}.key")),
                "connect_certificate": file(format!("{stem}.pem")),
                "connect_private_key": file(format!("{stem}.key")),
                "enable_mtls": true,
                "verify_name_on_connect": true,
            },
        },
    });
    if let Some(ms) = lease_ms {
        config["transport"]["link"]["tx"] = json!({ "lease": ms, "keep_alive": 4 });
    }
    if let Some(auth) = auth {
        config["transport"]["auth"] = auth;
    }
    let forwarded = match config["mode"].as_str() {
        Some("router") => Forwarded::Refused,
        _ => Forwarded::Accepted,
    };
    config["access_control"] = access_control_with(robots, socket, forwarded);
    // Whose config this is (Zenoh's free-form metadata, seen in its admin space): a
    // node started for another robot refuses it ([`config_robot`]).
    config["metadata"] = json!({ "rig_identity": stem.to_string().rsplit('/').next(), "rig_robot": robot });
    let body = serde_json::to_string_pretty(&config).expect("a JSON value serialises");
    let socket_note = match socket {
        None => "",
        Some(SocketSide::Router) => {
            "// The router also listens on its host's Unix socket: each client there proves its\n\
             // identity's password (transport/auth/usrpwd/dictionary_file); keep this file 0600.\n"
        }
        Some(SocketSide::Client) => {
            "// This process links through the router's Unix socket on this host and proves its\n\
             // identity with its password (transport/auth/usrpwd): keep this file 0600.\n"
        }
    };
    format!(
        "// Zenoh config of a rig process of identity `{stem}`, robots {robots:?} (made by `rig certs`).\n\
         // Every link is QUIC (TLS 1.3) with mutual certificates of one CA (ca.pem); the\n\
         // access control drops every put not from the topic's writers (docs/src/security.md).\n\
         {socket_note}\
         // Endpoints must be quic/...; {endpoints_note}.\n{body}\n"
    )
}

/// The TLS files a Zenoh config may name, and whether each is a certificate (else a
/// private key).
const TLS_FILES: [(&str, bool); 5] = [
    ("root_ca_certificate", true),
    ("listen_certificate", true),
    ("listen_private_key", false),
    ("connect_certificate", true),
    ("connect_private_key", false),
];

/// What is wrong with a TLS file a Zenoh config names.
#[derive(Debug, thiserror::Error)]
pub enum TlsFileError {
    /// The I/O error is said in the message, so it is no `source` too (a chain would
    /// say it twice).
    #[error("transport/link/tls/{key} names {path}{relative}: {error}")]
    Unreadable { key: &'static str, path: PathBuf, relative: String, error: std::io::Error },
    #[error("transport/link/tls/{key} names {path}, which holds no PEM {expected}")]
    NotPem { key: &'static str, path: PathBuf, expected: &'static str },
}

/// Checks every TLS file `config` names: it can be read and holds a PEM certificate
/// or private key as its key says. Zenoh itself reports a bad file without its
/// name, or (a client) retries for ever. A relative path is read from the current
/// directory, as Zenoh does; the error says so (`rig certs` writes absolute paths).
pub fn check_tls_files(config: &zenoh::Config) -> Result<(), TlsFileError> {
    for (key, is_cert) in TLS_FILES {
        let Ok(text) = config.get_json(&format!("transport/link/tls/{key}")) else { continue };
        let Ok(Value::String(name)) = serde_json::from_str::<Value>(&text) else { continue };
        if name.is_empty() {
            continue;
        }
        let path = PathBuf::from(&name);
        let relative = match (path.is_relative(), std::env::current_dir()) {
            (true, Ok(cwd)) => format!(" (relative to the current directory, {})", cwd.display()),
            _ => String::new(),
        };
        let bytes = std::fs::read(&path).map_err(|error| TlsFileError::Unreadable {
            key,
            path: path.clone(),
            relative: relative.clone(),
            error,
        })?;
        let text = String::from_utf8_lossy(&bytes);
        let (marker, expected) = match is_cert {
            true => ("-----BEGIN CERTIFICATE-----", "certificate"),
            false => ("PRIVATE KEY-----", "private key"),
        };
        if !text.contains(marker) {
            return Err(TlsFileError::NotPem { key, path, expected });
        }
    }
    Ok(())
}

/// The Zenoh link protocols the rig accepts as secure: QUIC, whose TLS 1.3 with
/// mutual certificates proves each peer's identity. Not Zenoh's TLS-over-TCP link:
/// in zenoh 1.10 it reads and writes one rustls connection from two tasks at once
/// (zenoh issue #2557), which corrupted memory within a second of a lockstep run;
/// QUIC's send and receive streams are separate objects. That link is not built.
///
/// And a router's Unix stream socket (`unixsock-stream/`) where the user/password
/// authentication is configured (a dictionary to listen, a user and password to
/// connect): [`LocalSocket`].
pub const SECURE_PROTOCOLS: [&str; 1] = ["quic/"];

/// The link protocol of a router's Unix socket, secure with user/password authentication.
pub const SOCKET_PROTOCOL: &str = "unixsock-stream/";

/// Why `config` does not protect the rig's keys: access control off or not deny by
/// default, TLS without mutual certificates, or an endpoint that is not TLS. Empty
/// when it does.
pub fn insecurities(config: &zenoh::Config) -> Vec<String> {
    let get = |key: &str| config.get_json(key).ok().and_then(|s| serde_json::from_str::<Value>(&s).ok());
    let mut why = Vec::new();
    if get("access_control/enabled") != Some(Value::Bool(true)) {
        why.push("access control is not enabled".to_owned());
    }
    if get("access_control/default_permission").as_ref().and_then(Value::as_str) != Some("deny") {
        why.push("access control does not deny by default".to_owned());
    }
    if get("transport/link/tls/enable_mtls") != Some(Value::Bool(true)) {
        why.push("mutual certificates are not required (transport/link/tls/enable_mtls)".to_owned());
    }
    let has = |key: &str| get(key).as_ref().and_then(Value::as_str).is_some_and(|v| !v.is_empty());
    for (list, authenticated) in [
        ("listen/endpoints", has("transport/auth/usrpwd/dictionary_file")),
        ("connect/endpoints", has("transport/auth/usrpwd/user") && has("transport/auth/usrpwd/password")),
    ] {
        for ep in endpoints(get(list)) {
            if ep.starts_with(SOCKET_PROTOCOL) {
                if !authenticated {
                    why.push(format!(
                        "{list} has {ep}, a Unix socket without user/password authentication (transport/auth/usrpwd)"
                    ));
                }
            } else if !SECURE_PROTOCOLS.iter().any(|p| ep.starts_with(p)) {
                why.push(format!("{list} has {ep}, which is not QUIC"));
            }
        }
    }
    why
}

/// The robot whose identity `config` holds (its `metadata/rig_robot`, written by
/// [`IdentitySet`]), or `None` for a fleet-wide identity (router, observer) or a
/// config made elsewhere.
pub fn config_robot(config: &zenoh::Config) -> Option<String> {
    let text = config.get_json("metadata").ok()?;
    serde_json::from_str::<Value>(&text).ok()?["rig_robot"].as_str().map(str::to_owned)
}

/// The endpoints of a `listen/endpoints` or `connect/endpoints` value: a list, or a
/// list per mode.
fn endpoints(value: Option<Value>) -> Vec<String> {
    match value {
        Some(Value::Array(a)) => a.into_iter().filter_map(|v| v.as_str().map(str::to_owned)).collect(),
        Some(Value::Object(m)) => m.into_values().flat_map(|v| endpoints(Some(v))).collect(),
        _ => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_tls_file_is_named_with_its_error_once() {
        let config = parse(r#"{ transport: { link: { tls: { listen_certificate: "/nonexistent/plant.pem" } } } }"#);
        let err = anyhow::Error::from(check_tls_files(&config).unwrap_err());
        let said = format!("{err:?}");
        assert!(said.contains("listen_certificate names /nonexistent/plant.pem"), "{said}");
        assert_eq!(said.matches("os error 2").count(), 1, "{said}");
    }

    fn parse(text: &str) -> zenoh::Config {
        zenoh::Config::from_json5(text).unwrap_or_else(|e| panic!("{e}\n{text}"))
    }

    /// A routed client waits for and retries the router as the plain robot config does
    /// (one source: deploy/zenoh/robot.json5), over QUIC to the router given.
    #[test]
    fn a_routed_client_connects_and_retries_as_the_robot_config_does() {
        let robots = ["r".to_owned()];
        let text = routed_config_text(
            Path::new("/c"),
            Path::new("plant"),
            Identity::Plant,
            Some("r"),
            &robots,
            "quic/10.0.0.1:7447",
            None,
            false,
        );
        let made: Value = json5::from_str(&text).unwrap();
        let robot = robot_client();
        assert_eq!(made["connect"]["endpoints"], json!(["quic/10.0.0.1:7447"]));
        for key in ["timeout_ms", "exit_on_failure", "retry"] {
            assert!(!robot["connect"][key].is_null(), "robot.json5 sets connect.{key}");
            assert_eq!(made["connect"][key], robot["connect"][key], "connect.{key}");
        }
        assert_eq!(made["transport"]["link"]["tx"], robot["transport"]["link"]["tx"]);
        parse(&text);
    }

    #[test]
    fn a_made_config_is_secure_and_the_default_is_not() {
        let robots = ["r".to_owned()];
        let text =
            zenoh_config_text(Path::new("/etc/rig/certs"), Path::new("controller"), Some("r"), &robots, &[], &[]);
        assert_eq!(insecurities(&parse(&text)), Vec::<String>::new());
        assert!(text.contains("/etc/rig/certs/controller.key"), "{text}");
        let why = insecurities(&parse(crate::DEFAULT_ZENOH_CONFIG));
        assert!(why.iter().any(|w| w.contains("access control is not enabled")), "{why:?}");
        assert!(why.iter().any(|w| w.contains("tcp/127.0.0.1:0")), "{why:?}");
        let tcp = zenoh_config_text(
            Path::new("/c"),
            Path::new("plant"),
            Some("r"),
            &robots,
            &["tcp/127.0.0.1:7447".into()],
            &[],
        );
        assert_eq!(insecurities(&parse(&tcp)), ["listen/endpoints has tcp/127.0.0.1:7447, which is not QUIC"]);
    }

    #[test]
    fn the_rules_let_each_topic_be_put_by_its_writers_only_and_on_their_own_robots_keys_only() {
        let robots = ["alpha".to_owned(), "beta".to_owned()];
        let acl = access_control(&robots);
        let policies = acl["policies"].as_array().unwrap();
        let rules = acl["rules"].as_array().unwrap();
        let allowed = |who: &str, key: &str, message: &str| {
            policies.iter().filter(|p| p["subjects"].as_array().unwrap().iter().any(|s| s == who)).any(|p| {
                p["rules"].as_array().unwrap().iter().any(|r| {
                    let rule = rules.iter().find(|x| &x["id"] == r).expect("a policy names a defined rule");
                    rule["flows"].as_array().unwrap().iter().any(|f| f == "ingress")
                        && rule["messages"].as_array().unwrap().iter().any(|m| m == message)
                        && rule["key_exprs"]
                            .as_array()
                            .unwrap()
                            .iter()
                            .any(|k| k.as_str() == Some(key) || k.as_str() == Some(&Keys::everything()))
                })
            })
        };
        for t in Topic::ALL {
            for id in Identity::ALL {
                for robot in &robots {
                    let key = Keys::robot_any_version(robot, t);
                    // The router forwards what it let in (checked there against the writer).
                    let expected = t.writers().contains(&id) || id == Identity::Router;
                    for (subject, own) in [(subject_name(id, "alpha"), "alpha"), (subject_name(id, "beta"), "beta")] {
                        let expected = expected && (own == robot || id.fleet_wide());
                        assert_eq!(allowed(&subject, &key, "put"), expected, "{subject} put {key}");
                    }
                }
                // No identity of a run may put on every robot's keys.
                assert!(!allowed(&subject_name(id, "alpha"), &Keys::any_robot(t), "put") || id == Identity::Router);
            }
        }
        assert!(!allowed("observer", &Keys::alive_any_version("alpha"), "liveliness_token"));
        assert!(allowed("plant.alpha", &Keys::alive_any_version("alpha"), "liveliness_token"));
        assert!(!allowed("plant.alpha", &Keys::alive_any_version("beta"), "liveliness_token"));
        assert!(!allowed("plant.alpha", &Keys::any_alive(), "liveliness_token"));
        assert_eq!(acl["default_permission"], "deny");
        // Every subject is one certificate's common name.
        for subject in acl["subjects"].as_array().unwrap() {
            assert_eq!(subject["cert_common_names"], json!([subject["id"]]));
        }
    }

    #[test]
    fn a_set_has_a_private_key_per_identity_and_an_ephemeral_one_writes_only_the_keys_asked_for_and_goes_away() {
        let set = IdentitySet::ephemeral("r1").unwrap();
        // A second one beside it (a benchmark holds one while it launches runs).
        let other = IdentitySet::ephemeral("r1").unwrap();
        assert_ne!(set.dir(), other.dir());
        drop(other);
        assert!(set.dir().exists());
        let dir = set.dir().to_owned();
        use std::os::unix::fs::PermissionsExt;
        assert_eq!(std::fs::metadata(&dir).unwrap().permissions().mode() & 0o777, 0o700);
        // On disk only the key a program was given (here the plant's); the others are
        // held, for the launcher to hand over by pipe.
        for id in Identity::ALL {
            assert!(!set.key_path(id).exists(), "{} key on disk", id.name());
        }
        let written = set.write_key_file(Identity::Plant).unwrap();
        assert_eq!(written, set.key_path(Identity::Plant));
        assert_eq!(set.write_key_file(Identity::Plant).unwrap(), written, "written once, then there");
        for id in Identity::ALL {
            let pem = set.key_pem(id).expect("every key held");
            assert!(pem.contains("PRIVATE KEY-----"), "{}", id.name());
            if id == Identity::Plant {
                let key = std::fs::metadata(set.key_path(id)).unwrap();
                assert_eq!(key.permissions().mode() & 0o777, 0o600, "{}", id.name());
                assert_eq!(std::fs::read_to_string(set.key_path(id)).unwrap(), pem);
            } else {
                assert!(!set.key_path(id).exists(), "{} key on disk", id.name());
            }
            let cert = std::fs::read_to_string(set.cert_path(id)).unwrap();
            assert!(cert.starts_with("-----BEGIN CERTIFICATE-----"), "{cert}");
            let config = std::fs::read_to_string(set.config_path(id)).unwrap();
            assert!(insecurities(&parse(&config)).is_empty());
        }
        assert!(IdentitySet::create(&dir, &CertOptions::loopback(1), None, &[], &[]).is_err(), "an existing dir");
        // The operator's tools get theirs only where asked.
        let tmp = std::env::temp_dir().join(format!("rig-operator-keys-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        set.write_for(&tmp, &[Identity::Operator, Identity::Observer]).unwrap();
        assert_eq!(std::fs::metadata(&tmp).unwrap().permissions().mode() & 0o777, 0o700);
        assert_eq!(
            std::fs::read_to_string(tmp.join("operator.key")).unwrap(),
            set.key_pem(Identity::Operator).unwrap()
        );
        assert!(!tmp.join("plant.key").exists() && !tmp.join("rig.key").exists());
        assert!(insecurities(&parse(&std::fs::read_to_string(tmp.join("observer.json5")).unwrap())).is_empty());
        std::fs::remove_dir_all(&tmp).unwrap();
        drop(set);
        assert!(!dir.exists());
    }

    #[test]
    fn a_key_put_inline_replaces_the_key_files_and_is_the_pem_in_base64() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy", "RFC 4648's test vectors");
        let dir = std::env::temp_dir().join(format!("rig-inline-key-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let set = IdentitySet::create(&dir, &CertOptions::loopback(1), None, &[], &[]).unwrap();
        let mut config = parse(&std::fs::read_to_string(set.config_path(Identity::Plant)).unwrap());
        insert_private_key(&mut config, "-----BEGIN PRIVATE KEY-----\nfoo\n").unwrap();
        for end in ["listen", "connect"] {
            assert_eq!(config.get_json(&format!("transport/link/tls/{end}_private_key")).unwrap(), "null");
            let b64 = config.get_json(&format!("transport/link/tls/{end}_private_key_base64")).unwrap();
            assert!(b64.contains(&base64(b"-----BEGIN PRIVATE KEY-----\nfoo\n")) || b64.contains("***"), "{b64}");
        }
        check_tls_files(&config).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_sets_of_dead_launchers_are_removed_and_live_ones_kept() {
        let tmp = std::env::temp_dir().join(format!("rig-security-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp).unwrap();
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let me = std::process::id();
        let start = process_start_ticks(me).expect("this process's start time");
        let space = pid_space();
        let keep = [
            format!("{EPHEMERAL_PREFIX}{space}-{me}-{start}"),
            format!("{EPHEMERAL_PREFIX}{space}-{me}-{start}-3"),
            "other-dir".into(),
            format!("{EPHEMERAL_PREFIX}junk"),
            // Another kernel's or pid namespace's (a VM sharing /tmp): its pids are not ours.
            format!("{EPHEMERAL_PREFIX}0badb00t.1-{dead}-{start}"),
            format!("{EPHEMERAL_PREFIX}{dead}-{start}"),
        ];
        let gone = [
            format!("{EPHEMERAL_PREFIX}{space}-{dead}-{start}"),
            format!("{EPHEMERAL_PREFIX}{space}-{me}-{}", start + 1),
            format!("{EPHEMERAL_PREFIX}{space}-{dead}-{start}-1"),
        ];
        for name in keep.iter().chain(&gone) {
            std::fs::create_dir(tmp.join(name)).unwrap();
            std::fs::write(tmp.join(name).join("controller.key"), "secret").unwrap();
        }
        assert_eq!(remove_dead_ephemeral_sets(&tmp), gone.len());
        for name in &keep {
            assert!(tmp.join(name).exists(), "{name} was removed");
        }
        for name in &gone {
            assert!(!tmp.join(name).exists(), "{name} was kept");
        }
        std::fs::remove_dir_all(&tmp).unwrap();
    }

    #[test]
    fn a_set_names_its_files_by_absolute_paths_and_a_bad_file_is_named() {
        let tmp = std::env::temp_dir().join(format!("rig-security-abs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp).unwrap();
        // A relative directory, in the current one (the crate's), made absolute.
        let rel = PathBuf::from(format!("rig-security-rel-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&rel);
        let set =
            IdentitySet::create_routed(&rel, &CertOptions::loopback(1), None, "quic/127.0.0.1:7447", None).unwrap();
        let text = std::fs::read_to_string(set.config_path(Identity::Rig)).unwrap();
        let abs = std::path::absolute(&rel).unwrap();
        assert!(text.contains(&format!("{:?}", abs.join("rig.key").display().to_string())), "{text}");
        assert!(check_tls_files(&parse(&text)).is_ok());
        std::fs::remove_file(set.key_path(Identity::Rig)).unwrap();
        let e = check_tls_files(&parse(&text)).unwrap_err().to_string();
        assert!(e.contains(&abs.join("rig.key").display().to_string()) && e.contains("No such file"), "{e}");
        std::fs::write(set.key_path(Identity::Rig), "not a key").unwrap();
        let e = check_tls_files(&parse(&text)).unwrap_err().to_string();
        assert!(e.contains("rig.key, which holds no PEM private key"), "{e}");
        let relative = text.replace(&abs.display().to_string(), "nowhere/certs");
        let e = check_tls_files(&parse(&relative)).unwrap_err().to_string();
        assert!(e.contains("nowhere/certs/ca.pem (relative to the current directory"), "{e}");
        let err = IdentitySet::create(&tmp.join("x"), &CertOptions::loopback(1), Some(Path::new("etc/rig")), &[], &[]);
        assert!(err.is_err_and(|e| e.to_string().contains("etc/rig is relative")));
        std::fs::remove_dir_all(&rel).unwrap();
        std::fs::remove_dir_all(&tmp).unwrap();
    }

    /// A set with the router's Unix socket: the router listens on it with a dictionary
    /// of every other identity's password, takes a socket client by user name over that
    /// link only, and never takes an unnamed socket link as the router; a socket client
    /// names its password and takes its one socket link as the router's; every config
    /// is secure and 0600, and a socket without a password is not.
    #[test]
    fn a_socket_set_proves_each_client_by_its_own_password_and_only_the_client_trusts_the_socket() {
        use std::os::unix::fs::PermissionsExt;
        let tmp = std::env::temp_dir().join(format!("rig-security-socket-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp).unwrap();
        let socket = Path::new("/run/rig/router.sock");
        let options = CertOptions::loopback(1).for_robots(&["alpha", "beta"]);
        let err = IdentitySet::create_routed(&tmp.join("r"), &options, None, "quic/h:7447", Some(Path::new("r.sock")));
        assert!(err.is_err_and(|e| e.to_string().contains("r.sock is relative")));
        let set = IdentitySet::create_routed(&tmp.join("s"), &options, None, "quic/h:7447", Some(socket)).unwrap();
        let json = |p: PathBuf| -> Value { json5::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap() };
        let dictionary = std::fs::read_to_string(set.dir().join(LocalSocket::DICTIONARY)).unwrap();
        let users: Vec<&str> = dictionary.lines().map(|l| l.split(':').next().unwrap()).collect();
        assert_eq!(users.len(), 2 * 5 + 1, "each robot's five identities and the observer: {users:?}");
        assert!(!users.contains(&"router"), "{users:?}");

        let router = json(set.config_path(Identity::Router));
        assert_eq!(router["listen"]["endpoints"], json!(["quic/0.0.0.0:7447", "unixsock-stream//run/rig/router.sock"]));
        let dict_file = router["transport"]["auth"]["usrpwd"]["dictionary_file"].as_str().unwrap();
        assert_eq!(Path::new(dict_file), set.dir().join(LocalSocket::DICTIONARY));
        for subject in router["access_control"]["subjects"].as_array().unwrap() {
            if subject["link_protocols"] == json!(["unixsock-stream"]) {
                let name = subject["usernames"][0].as_str().unwrap_or_else(|| panic!("unnamed: {subject}"));
                assert!(users.contains(&name), "{subject}");
            }
        }
        let find = |c: &Value, id: &str| -> Option<Value> {
            c["access_control"]["policies"].as_array().unwrap().iter().find(|p| p["id"] == id).cloned()
        };
        let policy = |c: &Value, id: &str| -> Value { find(c, id).unwrap_or_else(|| panic!("no policy {id}")) };
        let who = policy(&router, "controller.beta")["subjects"].clone();
        assert_eq!(who, json!(["controller.beta", "controller.beta@unixsock"]));
        // The router forwards nothing for a client proving the router's certificate: a
        // stolen router key puts nothing through it.
        assert_eq!(find(&router, "router"), None, "the router's own config trusts a router subject");
        let rules = router["access_control"]["rules"].as_array().unwrap();
        assert!(rules.iter().all(|r| r["id"] != "forwarded"), "{rules:?}");

        for robot in ["alpha", "beta"] {
            let stem = set.dir().join(robot).join("plant");
            let unix = json(stem.with_extension("unix.json5"));
            let quic = json(stem.with_extension("json5"));
            assert_eq!(unix["connect"]["endpoints"], json!(["unixsock-stream//run/rig/router.sock"]));
            assert_eq!(quic["connect"]["endpoints"], json!(["quic/h:7447"]));
            let user = format!("plant.{robot}");
            let password = unix["transport"]["auth"]["usrpwd"]["password"].as_str().unwrap();
            assert_eq!(unix["transport"]["auth"]["usrpwd"]["user"], json!(user));
            assert_eq!(quic["transport"]["auth"]["usrpwd"], unix["transport"]["auth"]["usrpwd"]);
            assert!(dictionary.lines().any(|l| l == format!("{user}:{password}")), "{user}");
            assert_eq!(password.len(), 64);
            assert_eq!(policy(&unix, "router")["subjects"], json!(["router", "router@unixsock"]));
            assert_eq!(policy(&quic, "router")["subjects"], json!(["router"]));
        }
        let passwords: std::collections::BTreeSet<&str> =
            dictionary.lines().map(|l| l.split(':').nth(1).unwrap()).collect();
        assert_eq!(passwords.len(), users.len(), "every identity's password is its own");

        let mut files = vec![set.dir().join(LocalSocket::DICTIONARY), set.config_path(Identity::Router)];
        files.push(set.config_path(Identity::Observer));
        files.push(set.dir().join("observer.unix.json5"));
        files.push(set.dir().join("alpha/controller.unix.json5"));
        files.push(set.dir().join("beta/controller.json5"));
        for f in files {
            let mode = std::fs::metadata(&f).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o600, "{}", f.display());
            if f.extension().is_some_and(|e| e == "json5") {
                let text = std::fs::read_to_string(&f).unwrap();
                assert_eq!(insecurities(&parse(&text)), Vec::<String>::new(), "{}", f.display());
            }
        }
        let mut bare = json(set.dir().join("alpha/controller.unix.json5"));
        bare["transport"].as_object_mut().unwrap().remove("auth");
        let why = insecurities(&parse(&bare.to_string()));
        assert_eq!(
            why,
            ["connect/endpoints has unixsock-stream//run/rig/router.sock, a Unix socket without user/password \
              authentication (transport/auth/usrpwd)"]
        );
        std::fs::remove_dir_all(&tmp).unwrap();
    }

    /// A fleet's set: one CA, a directory of identities per robot, the router and the
    /// observer once; every config names its own robot's files and admits each
    /// robot's identities on that robot's keys only.
    #[test]
    fn a_fleet_set_gives_each_robot_its_own_identities_and_a_bad_robot_list_is_refused() {
        let tmp = std::env::temp_dir().join(format!("rig-security-fleet-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp).unwrap();
        let options = CertOptions::loopback(1).for_robots(&["alpha", "beta"]);
        let set = IdentitySet::create(&tmp.join("fleet"), &options, None, &[], &[]).unwrap();
        assert_eq!(set.robots(), ["alpha", "beta"]);
        for robot in ["alpha", "beta"] {
            let config = set.config_path_of(robot, Identity::Controller);
            assert_eq!(config, set.dir().join(robot).join("controller.json5"));
            let text = std::fs::read_to_string(&config).unwrap();
            assert!(text.contains(&set.dir().join(robot).join("controller.key").display().to_string()), "{text}");
            let parsed = parse(&text);
            assert!(insecurities(&parsed).is_empty());
            assert_eq!(config_robot(&parsed).as_deref(), Some(robot));
            check_tls_files(&parsed).unwrap();
        }
        assert_eq!(set.config_path_of("beta", Identity::Router), set.dir().join("router.json5"));
        assert!(!set.dir().join("alpha").join("router.pem").exists());
        // One robot: flat, as before.
        let one = IdentitySet::create(&tmp.join("one"), &CertOptions::loopback(1), None, &[], &[]).unwrap();
        assert_eq!(one.config_path(Identity::Plant), one.dir().join("plant.json5"));
        let text = std::fs::read_to_string(one.config_path(Identity::Plant)).unwrap();
        assert_eq!(config_robot(&parse(&text)).as_deref(), Some(proto::keys::DEFAULT_ROBOT));
        let router = std::fs::read_to_string(one.config_path(Identity::Router)).unwrap();
        assert_eq!(config_robot(&parse(&router)), None, "the router is the fleet's");
        for (robots, why) in
            [(&[][..], "at least one robot"), (&["a", "a"][..], "\"a\" is named twice"), (&["A B"][..], "robot name")]
        {
            let e = IdentitySet::create(&tmp.join("bad"), &CertOptions::loopback(1).for_robots(robots), None, &[], &[]);
            assert!(e.is_err_and(|e| e.to_string().contains(why)), "{robots:?}");
            assert!(!tmp.join("bad").exists(), "nothing written for {robots:?}");
        }
        std::fs::remove_dir_all(&tmp).unwrap();
    }
}
