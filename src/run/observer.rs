//! The launcher's own Zenoh session during a run: it listens on a loopback port the
//! nodes connect to, sees their liveliness tokens, and receives every sample of the
//! robot's key space, each decoded once into a [`Sample`].
//!
//! With a tap ([`rig_node::tap`]), the topics its peers copy are not among them:
//! the session subscribes to every other topic, and the copies come over the tap's
//! socket into the same queue, each from a process the launcher started and named
//! ([`TapPeer`]), each on the keys that process may copy: the plant side's states
//! and the commands it got, and the rig's own controller's references and telemetry.

use crate::record::sample::{Rejected, Sample};
use crate::run::procs::{endpoint, Proc};
use anyhow::{anyhow, bail, Context};
use proto::keys::Keys;
use proto::keys::Topic;
use rig_node::tap::{read_frame, TapFrame};
use rig_node::{Insecure, ZenohArgs};
use std::collections::HashSet;
use std::os::unix::net::UnixListener;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc::{channel, error::TrySendError, Receiver, Sender};
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::sample::SampleKind;

/// How long one wait for a sample or a token lasts before the caller checks its
/// processes and deadlines again.
pub const POLL_INTERVAL: Duration = Duration::from_millis(100);
/// Samples buffered between the session and the run loop.
const QUEUE_SAMPLES: usize = 1 << 20;

type SampleSub = zenoh::pubsub::Subscriber<FifoChannelHandler<zenoh::sample::Sample>>;

/// How long the tap's reader waits for a connecting process's id to be named.
const TAP_PID_WAIT: Duration = Duration::from_secs(10);

/// A process allowed on the tap: who it is, and the topics whose copies it brings
/// (the observer does not subscribe to those).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TapPeer {
    pub name: &'static str,
    pub topics: &'static [Topic],
}

/// plant-sim: the states it puts and the commands it gets.
pub const PLANT_TAP: TapPeer = TapPeer { name: "plant side", topics: &[Topic::State, Topic::WheelCmd] };
/// The rig's own controller: the references and telemetry it puts.
pub const CONTROLLER_TAP: TapPeer =
    TapPeer { name: "controller", topics: &[Topic::Reference, Topic::ControllerTelemetry] };

/// A [`TapPeer`] of one run, and how its stream goes.
struct Peer {
    peer: TapPeer,
    /// Its keys, of this robot.
    keys: Arc<HashSet<String>>,
    /// Its process id (0 until it was started).
    pid: u32,
    connected: bool,
    stream: Arc<PeerStream>,
}

/// What a peer's reader thread learnt.
#[derive(Default)]
struct PeerStream {
    /// Copies the peer reported lost.
    lost: AtomicU64,
    /// Its stream ended (it closed the socket, or exited) and all of it was read.
    ended: AtomicBool,
}

/// Samples from the session's subscriptions and from the tap, in one queue.
#[derive(Clone)]
struct Queue {
    tx: Sender<Sample>,
    /// Samples dropped because the queue was full.
    overflowed: Arc<AtomicU64>,
}

impl Queue {
    /// A bounded queue of [`QUEUE_SAMPLES`] (its blocks allocated as it fills) and its
    /// receiving end.
    fn new() -> (Self, Receiver<Sample>) {
        Self::with_capacity(QUEUE_SAMPLES)
    }

    fn with_capacity(samples: usize) -> (Self, Receiver<Sample>) {
        let (tx, rx) = channel(samples);
        (Self { tx, overflowed: Arc::default() }, rx)
    }

    /// Queues `sample`, or counts it overflowed when the queue is full; never blocks.
    fn push(&self, sample: Sample) {
        if let Err(TrySendError::Full(_)) = self.tx.try_send(sample) {
            self.overflowed.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Where the samples come from.
enum Feed {
    /// Every key of the robot, as the session receives it (no tap).
    Wire(SampleSub),
    /// Every topic but the two the tap brings, and the tap, into one queue.
    Tapped { _subscribers: Vec<zenoh::pubsub::Subscriber<()>>, queue: Queue, samples: Receiver<Sample> },
}

/// The launcher's end of the tap.
pub struct TapEnd {
    path: PathBuf,
    /// The private directory made for the socket, removed with it.
    own_dir: Option<PathBuf>,
    /// The processes allowed to connect, one connection each.
    peers: Arc<std::sync::Mutex<Vec<Peer>>>,
    /// A stream broke or carried a frame that does not decode or a key not its
    /// peer's, or another process connected: the recording cannot be complete.
    broken: Arc<std::sync::Mutex<Option<String>>>,
    /// Set when the observer closes: the accepting thread then ends.
    closing: Arc<AtomicBool>,
    /// The accepting thread, kept to be asked whether it ended.
    #[cfg_attr(not(test), allow(dead_code))]
    accepting: std::sync::Mutex<Option<std::thread::JoinHandle<()>>>,
}

/// The observer session of one run.
pub struct Observer {
    session: zenoh::Session,
    keys: Keys,
    feed: Feed,
    tap: Option<TapEnd>,
    alive: SampleSub,
    seen: HashSet<String>,
    pub rejected: Rejected,
    /// `alive/rig`, declared after the subscriptions: a node that has seen it knows
    /// the recorder's subscription too (can-bridge `--wait-for rig` waits for it before
    /// its first state).
    _token: zenoh::liveliness::LivelinessToken,
}

impl Observer {
    /// Opens the session with the Zenoh config `zenoh_config` (the rig's identity),
    /// listening on `port`, subscribed to every key of the robot and to its nodes'
    /// liveliness tokens. With `tap` (a socket in a private directory, and the
    /// processes that will connect to it), the topics those copy come from the tap
    /// instead (see [`Observer::expect_tap_from`]).
    pub async fn open(
        keys: &Keys,
        zenoh_config: &Path,
        private_key_pem: Option<&str>,
        port: u16,
        tap: Option<(TapSocket, &[TapPeer])>,
    ) -> anyhow::Result<Self> {
        let args = ZenohArgs {
            zenoh_config: Some(zenoh_config.to_owned()),
            listen: vec![endpoint(port)],
            connect: vec![],
            private_key_pem: private_key_pem.map(str::to_owned),
            ..Default::default()
        };
        let session = rig_node::open_session(&args, Insecure::Refuse).await?;
        let (feed, tap) = match tap {
            None => {
                let all = session
                    .declare_subscriber(keys.all())
                    .with(FifoChannel::new(QUEUE_SAMPLES))
                    .await
                    .map_err(|e| anyhow!("subscribing to {}: {e}", keys.all()))?;
                (Feed::Wire(all), None)
            }
            Some((socket, peers)) => {
                let (queue, samples) = Queue::new();
                let mut subscribers = Vec::new();
                let tapped = |t: &Topic| peers.iter().any(|p| p.topics.contains(t));
                for topic in Topic::ALL.iter().filter(|t| !tapped(t)) {
                    let (q, key) = (queue.clone(), keys.key(*topic));
                    let sub = session
                        .declare_subscriber(key.clone())
                        .callback(move |s: zenoh::sample::Sample| {
                            q.push(Sample::from_wire(s.key_expr().as_str(), s.payload().to_bytes().into_owned()))
                        })
                        .await
                        .map_err(|e| anyhow!("subscribing to {key}: {e}"))?;
                    subscribers.push(sub);
                }
                let tap = TapEnd::listen(socket, keys, peers, queue.clone())?;
                (Feed::Tapped { _subscribers: subscribers, queue, samples }, Some(tap))
            }
        };
        let alive = rig_node::alive_subscriber(&session, keys).await?;
        let _token = rig_node::declare_alive(&session, keys, "rig").await?;
        Ok(Self {
            session,
            keys: keys.clone(),
            feed,
            tap,
            alive,
            seen: HashSet::new(),
            rejected: Rejected::default(),
            _token,
        })
    }

    /// The tap's socket path, if the run has a tap and `peer` is one of its peers.
    pub fn tap_path_for(&self, peer: TapPeer) -> Option<&Path> {
        let t = self.tap.as_ref()?;
        t.peers().iter().any(|p| p.peer == peer).then_some(t.path.as_path())
    }

    /// The process that may connect to the tap as `peer`: one just started.
    pub fn expect_tap_from(&self, peer: TapPeer, pid: u32) {
        if let Some(t) = &self.tap {
            t.expect(peer, pid);
        }
    }

    /// Why the recording cannot be complete, if it cannot: samples the queue or the
    /// tap lost, a tap that broke or was never connected.
    pub fn lost(&self) -> Option<String> {
        if let Feed::Tapped { queue, .. } = &self.feed {
            let overflowed = queue.overflowed.load(Ordering::Relaxed);
            if overflowed > 0 {
                return Some(format!("the recorder's queue overflowed: {overflowed} samples were not recorded"));
            }
        }
        let t = self.tap.as_ref()?;
        if let Some(why) = t.broken.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone() {
            return Some(why);
        }
        for p in t.peers().iter() {
            let lost = p.stream.lost.load(Ordering::Relaxed);
            if lost > 0 {
                let topics: Vec<&str> = p.peer.topics.iter().map(|t| t.path()).collect();
                return Some(format!("the {}'s tap lost {lost} copies (of {})", p.peer.name, topics.join(", ")));
            }
            if !p.connected {
                return Some(format!("the {} never connected its tap", p.peer.name));
            }
        }
        None
    }

    /// Once the tap's peers have exited: waits (`within` at most) until their
    /// streams have been read to their ends, and returns what is queued, their last
    /// copies among them (read after the final status came by Zenoh, perhaps). A
    /// stream that does not end in time makes the recording incomplete
    /// ([`Observer::lost`]).
    pub async fn rest_of_tap(&mut self, within: Duration) -> Vec<Sample> {
        let Some(t) = &self.tap else { return Vec::new() };
        let until = Instant::now() + within;
        while t.unended().is_some() && Instant::now() < until {
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
        if let Some(name) = t.unended() {
            let mut b = t.broken.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            b.get_or_insert(format!("the {name}'s tap did not end within {within:?} of its exit"));
        }
        let Feed::Tapped { samples, .. } = &mut self.feed else { return Vec::new() };
        let rest: Vec<Sample> = std::iter::from_fn(|| samples.try_recv().ok()).collect();
        for s in &rest {
            self.rejected.count(s);
        }
        rest
    }

    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Waits until the liveliness tokens of all `names` were seen (tokens seen by
    /// earlier calls count), failing early when one of `procs` exits.
    pub async fn wait_alive(&mut self, procs: &mut [Proc], names: &[&str], deadline: Instant) -> anyhow::Result<()> {
        while !names.iter().all(|n| self.seen.contains(*n)) {
            for p in procs.iter_mut() {
                p.check_running("before the run started")?;
            }
            if Instant::now() > deadline {
                let missing: Vec<String> =
                    names.iter().filter(|n| !self.seen.contains(**n)).map(|n| self.keys.alive(n)).collect();
                bail!(
                    "not up in time: no liveliness token {} (a node must declare it once it listens; a controller \
                     program too, docs/src/controller.md)",
                    missing.join(", ")
                );
            }
            if let Ok(Ok(token)) = tokio::time::timeout(POLL_INTERVAL, self.alive.recv_async()).await {
                if token.kind() == SampleKind::Put {
                    if let Some(node) = self.keys.alive_node(token.key_expr().as_str()) {
                        self.seen.insert(node.to_owned());
                    }
                }
            }
        }
        Ok(())
    }

    /// The next sample, or `None` after [`POLL_INTERVAL`] without one. Samples that
    /// are no message of the protocol are counted in [`Observer::rejected`].
    pub async fn next(&mut self) -> anyhow::Result<Option<Sample>> {
        let sample = match &mut self.feed {
            Feed::Wire(all) => {
                let Ok(s) = tokio::time::timeout(POLL_INTERVAL, all.recv_async()).await else { return Ok(None) };
                let s = s.map_err(|e| anyhow!("recorder subscription closed: {e}"))?;
                Sample::from_wire(s.key_expr().as_str(), s.payload().to_bytes().into_owned())
            }
            Feed::Tapped { samples, .. } => {
                let Ok(s) = tokio::time::timeout(POLL_INTERVAL, samples.recv()).await else { return Ok(None) };
                s.ok_or_else(|| anyhow!("recorder subscription closed"))?
            }
        };
        self.rejected.count(&sample);
        Ok(Some(sample))
    }

    /// Reports what was rejected and closes the session.
    pub async fn close(self) -> anyhow::Result<()> {
        self.rejected.report();
        drop(self._token);
        drop(self.feed);
        drop(self.alive);
        if let Some(t) = &self.tap {
            t.close();
        }
        rig_node::close_session(self.session).await
    }
}

impl TapEnd {
    /// Listens at `path` for `peers`; a thread of its own accepts each (the process
    /// [`Observer::expect_tap_from`] names, by the socket's peer credentials) and puts
    /// its copies, on its own keys only, into `queue`. Any other process that
    /// connects is turned away and noted.
    fn listen(socket: TapSocket, keys: &Keys, peers: &[TapPeer], queue: Queue) -> anyhow::Result<Self> {
        let TapSocket { path, own_dir } = socket;
        let _ = std::fs::remove_file(&path);
        let listener =
            UnixListener::bind(&path).with_context(|| format!("listening for the tap at {}", path.display()))?;
        let peers = peers
            .iter()
            .map(|&peer| Peer {
                peer,
                keys: Arc::new(peer.topics.iter().map(|t| keys.key(*t)).collect()),
                pid: 0,
                connected: false,
                stream: Arc::default(),
            })
            .collect();
        let end = Self {
            path,
            own_dir,
            peers: Arc::new(std::sync::Mutex::new(peers)),
            broken: Arc::default(),
            closing: Arc::default(),
            accepting: std::sync::Mutex::default(),
        };
        let (peers, broken, closing) = (end.peers.clone(), end.broken.clone(), end.closing.clone());
        let note = Arc::new(move |why: String| {
            let mut b = broken.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            b.get_or_insert(why);
        });
        let accepting = std::thread::Builder::new()
            .name("tap".into())
            .spawn(move || {
                for conn in listener.incoming() {
                    if closing.load(Ordering::Relaxed) {
                        return;
                    }
                    let Ok(conn) = conn else { continue };
                    let Some(pid) = peer_pid(&conn) else {
                        note("a process of unknown id connected to the tap".to_owned());
                        continue;
                    };
                    let Some((peer, keys, stream)) = claim(&peers, pid) else {
                        let expected: Vec<String> =
                            lock_peers(&peers).iter().map(|p| format!("the {} ({})", p.peer.name, p.pid)).collect();
                        note(format!(
                            "a process (pid {pid}) that is not {} connected to the tap",
                            expected.join(" or ")
                        ));
                        continue;
                    };
                    // Read on a thread of its own, so a later connection is seen too.
                    let (queue, note) = (queue.clone(), note.clone());
                    std::thread::spawn(move || {
                        let mut r = std::io::BufReader::with_capacity(1 << 16, conn);
                        loop {
                            match read_frame(&mut r) {
                                Ok(Some(TapFrame::Copy { key, .. })) if !keys.contains(&key) => {
                                    note(format!("the {}'s tap brought a copy on {key}, not its to copy", peer.name));
                                    break;
                                }
                                Ok(Some(TapFrame::Copy { key, time_ns, payload })) => {
                                    queue.push(Sample::received_at(&key, payload, time_ns))
                                }
                                Ok(Some(TapFrame::Lost(n))) => stream.lost.store(n, Ordering::Relaxed),
                                Ok(None) => break,
                                Err(e) => {
                                    note(format!("the {}'s tap: {e}", peer.name));
                                    break;
                                }
                            }
                        }
                        stream.ended.store(true, Ordering::Release);
                    });
                }
            })
            .context("starting the tap's reader")?;
        *end.accepting.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some(accepting);
        Ok(end)
    }

    /// `pid` is the process that connects as `peer`.
    fn expect(&self, peer: TapPeer, pid: u32) {
        if let Some(p) = self.peers().iter_mut().find(|p| p.peer == peer) {
            p.pid = pid;
        }
    }

    fn peers(&self) -> std::sync::MutexGuard<'_, Vec<Peer>> {
        lock_peers(&self.peers)
    }

    /// A peer that connected and whose stream has not ended, if any.
    fn unended(&self) -> Option<&'static str> {
        self.peers().iter().find(|p| p.connected && !p.stream.ended.load(Ordering::Acquire)).map(|p| p.peer.name)
    }
}

fn lock_peers(peers: &std::sync::Mutex<Vec<Peer>>) -> std::sync::MutexGuard<'_, Vec<Peer>> {
    peers.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The peer that process `pid` connects as, marked connected: the first named
/// `pid` that has not connected yet, waiting (a while) for the launcher to name the
/// process it just started. None for any other process.
fn claim(peers: &std::sync::Mutex<Vec<Peer>>, pid: u32) -> Option<(TapPeer, Arc<HashSet<String>>, Arc<PeerStream>)> {
    let waited = Instant::now();
    loop {
        {
            let mut peers = lock_peers(peers);
            if let Some(p) = peers.iter_mut().find(|p| p.pid == pid && !p.connected) {
                p.connected = true;
                return Some((p.peer, p.keys.clone(), p.stream.clone()));
            }
            let all_named = peers.iter().all(|p| p.pid != 0);
            if all_named || waited.elapsed() >= TAP_PID_WAIT {
                return None;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

impl TapEnd {
    /// Ends the accepting thread (woken by a connection of this process's own) and
    /// removes the socket.
    fn close(&self) {
        self.closing.store(true, Ordering::Relaxed);
        let _ = std::os::unix::net::UnixStream::connect(&self.path);
        self.remove_socket();
    }

    fn remove_socket(&self) {
        let _ = std::fs::remove_file(&self.path);
        if let Some(dir) = &self.own_dir {
            let _ = std::fs::remove_dir(dir);
        }
    }

    /// Whether the accepting thread has ended.
    #[cfg(test)]
    fn accepting_ended(&self) -> bool {
        self.accepting
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .as_ref()
            .is_some_and(|t| t.is_finished())
    }
}

impl Drop for TapEnd {
    fn drop(&mut self) {
        self.remove_socket();
    }
}

/// Where the tap's socket is made.
#[derive(Debug)]
pub struct TapSocket {
    path: PathBuf,
    own_dir: Option<PathBuf>,
}

impl TapSocket {
    /// A socket in a private directory (mode 0700) of its own under `runtime_dir`
    /// (`$XDG_RUNTIME_DIR`, the user's own tmpfs for sockets) when that is a
    /// directory, else in `fallback` (the run's private identity directory). A Unix
    /// socket cannot be made on every file system (9p, some network ones), and the
    /// temporary directory may be one of those.
    pub fn new(runtime_dir: Option<&Path>, fallback: &Path) -> anyhow::Result<Self> {
        let Some(runtime) = runtime_dir.filter(|d| d.is_absolute() && d.is_dir()) else {
            return Ok(Self { path: fallback.join("tap.sock"), own_dir: None });
        };
        static MADE: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = MADE.fetch_add(1, Ordering::Relaxed);
        let dir = runtime.join(format!("rig-tap-{}-{n}", std::process::id()));
        let _ = std::fs::remove_file(dir.join("tap.sock"));
        let _ = std::fs::remove_dir(&dir);
        use std::os::unix::fs::DirBuilderExt;
        std::fs::DirBuilder::new()
            .mode(0o700)
            .create(&dir)
            .with_context(|| format!("making the tap's directory {}", dir.display()))?;
        Ok(Self { path: dir.join("tap.sock"), own_dir: Some(dir) })
    }

    /// As [`TapSocket::new`] with `$XDG_RUNTIME_DIR`.
    pub fn in_runtime_dir_or(fallback: &Path) -> anyhow::Result<Self> {
        let runtime = std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from);
        Self::new(runtime.as_deref(), fallback)
    }
}

/// The process id at the other end of a Unix socket (SO_PEERCRED).
fn peer_pid(conn: &std::os::unix::net::UnixStream) -> Option<u32> {
    use std::os::fd::AsRawFd;
    let mut cred = libc::ucred { pid: 0, uid: 0, gid: 0 };
    let mut len = std::mem::size_of::<libc::ucred>() as libc::socklen_t;
    // SAFETY: getsockopt writes at most `len` bytes into the ucred it is given.
    let rc = unsafe {
        libc::getsockopt(
            conn.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_PEERCRED,
            (&mut cred as *mut libc::ucred).cast(),
            &mut len,
        )
    };
    (rc == 0 && cred.pid > 0).then_some(cred.pid as u32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_node::tap::Tap;

    fn tap_end(name: &str) -> (TapEnd, Receiver<Sample>, PathBuf) {
        let dir = std::env::temp_dir().join(format!("rig-observer-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (queue, rx) = Queue::new();
        let keys = Keys::new("tapbot").unwrap();
        let end =
            TapEnd::listen(TapSocket::new(None, &dir).unwrap(), &keys, &[PLANT_TAP, CONTROLLER_TAP], queue).unwrap();
        (end, rx, dir)
    }

    /// The stream of the peer named `name`.
    fn stream(end: &TapEnd, peer: TapPeer) -> Arc<PeerStream> {
        end.peers().iter().find(|p| p.peer == peer).unwrap().stream.clone()
    }

    fn connected(end: &TapEnd, peer: TapPeer) -> bool {
        end.peers().iter().any(|p| p.peer == peer && p.connected)
    }

    fn broken(end: &TapEnd) -> Option<String> {
        end.broken.lock().unwrap().clone()
    }

    /// Waits (a while, on a loaded machine) for `f` to hold.
    fn eventually(what: &str, f: impl Fn() -> bool) {
        let until = Instant::now() + Duration::from_secs(30);
        while !f() {
            assert!(Instant::now() < until, "{what}");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    #[test]
    fn the_plant_side_s_copies_become_samples_at_their_own_times() {
        let (end, mut rx, dir) = tap_end("copies");
        end.expect(PLANT_TAP, std::process::id());
        end.expect(CONTROLLER_TAP, 1);
        let tap = Tap::connect(&end.path).unwrap();
        let keys = Keys::new("tapbot").unwrap();
        // A state's exact bytes: the protocol's golden payload.
        let golden: serde_json::Value =
            serde_json::from_str(include_str!("../../proto/tests/golden/RobotState.json")).unwrap();
        let hex = golden["hex"].as_str().unwrap();
        let bytes: Vec<u8> =
            (0..hex.len()).step_by(2).map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap()).collect();
        let state: proto::RobotState = proto::decode(&bytes).unwrap();
        tap.for_key(&keys.state()).copy(123_456, bytes.clone());
        tap.for_key(&keys.wheel_cmd()).copy(123_999, vec![0xff, 0x00]);
        tap.flush(Duration::from_secs(30)).unwrap();
        let first = rx.blocking_recv().unwrap();
        assert_eq!(
            (first.key.as_str(), first.payload.as_slice(), first.received_ns),
            (keys.state().as_str(), bytes.as_slice(), 123_456)
        );
        assert!(matches!(first.message(), Some(proto::AnyMessage::State(s)) if *s == state));
        let second = rx.blocking_recv().unwrap();
        assert_eq!(second.received_ns, 123_999);
        assert!(matches!(second.decoded, crate::record::sample::Decoded::Malformed(_)), "{:?}", second.decoded);
        assert!(connected(&end, PLANT_TAP) && broken(&end).is_none());
        assert!(!stream(&end, PLANT_TAP).ended.load(Ordering::Acquire));
        assert_eq!(end.unended(), Some("plant side"));
        // The plant side goes: its stream ends, and the launcher knows it has all.
        drop(tap);
        eventually("the tap's stream ended", || stream(&end, PLANT_TAP).ended.load(Ordering::Acquire));
        assert_eq!(end.unended(), None, "a peer that never connected has no stream to wait for");
        // A second connection, even from the same process, is turned away and noted.
        let _other = std::os::unix::net::UnixStream::connect(&end.path).unwrap();
        eventually("the second connection noted", || broken(&end).is_some());
        assert!(broken(&end).unwrap().contains("not the plant side"), "{:?}", broken(&end));
        assert!(!end.accepting_ended());
        end.close();
        eventually("the accepting thread ended", || end.accepting_ended());
        assert!(std::os::unix::net::UnixStream::connect(&end.path).is_err(), "the tap still listens");
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn the_tap_s_socket_goes_to_a_private_directory_of_the_runtime_dir_and_leaves_with_it() {
        let dir = std::env::temp_dir().join(format!("rig-observer-runtime-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (runtime, fallback) = (dir.join("runtime"), dir.join("ids"));
        std::fs::create_dir_all(&runtime).unwrap();
        std::fs::create_dir_all(&fallback).unwrap();
        // No runtime directory, or one that is not there: the fallback.
        for r in [None, Some(dir.join("absent").as_path()), Some(Path::new("relative"))] {
            let s = TapSocket::new(r, &fallback).unwrap();
            assert_eq!((s.path.as_path(), s.own_dir.is_none()), (fallback.join("tap.sock").as_path(), true), "{r:?}");
        }
        let s = TapSocket::new(Some(&runtime), &fallback).unwrap();
        let own = s.own_dir.clone().unwrap();
        assert_eq!(own.parent(), Some(runtime.as_path()));
        use std::os::unix::fs::PermissionsExt;
        assert_eq!(std::fs::metadata(&own).unwrap().permissions().mode() & 0o777, 0o700);
        let (queue, _rx) = Queue::new();
        let end = TapEnd::listen(s, &Keys::new("tapbot").unwrap(), &[PLANT_TAP], queue).unwrap();
        assert!(std::os::unix::net::UnixStream::connect(&end.path).is_ok());
        end.close();
        drop(end);
        assert!(!own.exists(), "the tap's directory is left behind");
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_full_queue_counts_what_it_drops_and_keeps_what_it_had() {
        let (queue, mut rx) = Queue::with_capacity(3);
        for seq in 0..5u8 {
            queue.push(Sample::received_at("rig/v3/q/state", vec![seq], u64::from(seq)));
        }
        assert_eq!(queue.overflowed.load(Ordering::Relaxed), 2);
        let kept: Vec<u64> = std::iter::from_fn(|| rx.try_recv().ok()).map(|s| s.received_ns).collect();
        assert_eq!(kept, [0, 1, 2]);
        queue.push(Sample::received_at("rig/v3/q/state", vec![5], 5));
        assert_eq!((rx.try_recv().unwrap().received_ns, queue.overflowed.load(Ordering::Relaxed)), (5, 2));
    }

    #[test]
    fn another_process_on_the_tap_or_lost_copies_are_noted() {
        let (end, _rx, dir) = tap_end("impostor");
        // The plant side and the controller are other processes: this one is an impostor.
        end.expect(PLANT_TAP, 1);
        end.expect(CONTROLLER_TAP, 2);
        let mut conn = std::os::unix::net::UnixStream::connect(&end.path).unwrap();
        let mut frame = Vec::new();
        TapFrame::<String>::Lost(3).encode_into(&mut frame);
        let _ = std::io::Write::write_all(&mut conn, &frame);
        eventually("the impostor noted", || broken(&end).is_some());
        let why = broken(&end).unwrap();
        assert!(why.contains("is not the plant side (1) or the controller (2)"), "{why}");
        assert_eq!(stream(&end, PLANT_TAP).lost.load(Ordering::Relaxed), 0, "an impostor's frames are not read");
        let _ = std::fs::remove_dir_all(dir);

        let (end, _rx, dir) = tap_end("lost");
        end.expect(PLANT_TAP, std::process::id());
        let mut conn = std::os::unix::net::UnixStream::connect(&end.path).unwrap();
        std::io::Write::write_all(&mut conn, &frame).unwrap();
        eventually("the loss counted", || stream(&end, PLANT_TAP).lost.load(Ordering::Relaxed) == 3);
        // A frame that does not decode breaks the stream.
        std::io::Write::write_all(&mut conn, &[2, 0, 0, 0, 7, 7]).unwrap();
        eventually("the bad frame noted", || broken(&end).is_some());
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn each_peer_copies_its_own_topics_only_and_each_stream_is_waited_for() {
        let (end, mut rx, dir) = tap_end("peers");
        let keys = Keys::new("tapbot").unwrap();
        // Both peers are this process here: each connection takes the next name.
        end.expect(PLANT_TAP, std::process::id());
        end.expect(CONTROLLER_TAP, std::process::id());
        let plant = Tap::connect(&end.path).unwrap();
        eventually("the plant side connected", || connected(&end, PLANT_TAP));
        let controller = Tap::connect(&end.path).unwrap();
        eventually("the controller connected", || connected(&end, CONTROLLER_TAP));
        plant.for_key(&keys.state()).copy(1, vec![3]);
        controller.for_key(&keys.controller_telemetry()).copy(2, vec![3]);
        controller.for_key(&keys.reference()).copy(3, vec![3]);
        plant.flush(Duration::from_secs(30)).unwrap();
        controller.flush(Duration::from_secs(30)).unwrap();
        let mut got: Vec<(String, u64)> =
            (0..3).map(|_| rx.blocking_recv().unwrap()).map(|s| (s.key, s.received_ns)).collect();
        got.sort_by_key(|g| g.1);
        assert_eq!(got, [(keys.state(), 1), (keys.controller_telemetry(), 2), (keys.reference(), 3)]);
        assert!(broken(&end).is_none());
        // One stream ends: the other is still waited for.
        drop(plant);
        eventually("the plant side's stream ended", || stream(&end, PLANT_TAP).ended.load(Ordering::Acquire));
        assert_eq!(end.unended(), Some("controller"));
        // A copy on a key that is not the controller's (a state) breaks the recording.
        controller.for_key(&keys.state()).copy(4, vec![3]);
        controller.flush(Duration::from_secs(30)).unwrap();
        eventually("the foreign copy noted", || broken(&end).is_some());
        let why = broken(&end).unwrap();
        assert!(why.contains("controller's tap brought a copy on rig/v3/tapbot/state"), "{why}");
        assert!(rx.try_recv().is_err(), "the copy was queued");
        eventually("the controller's stream ended", || end.unended().is_none());
        let _ = std::fs::remove_dir_all(dir);
    }
}
