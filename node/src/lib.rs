//! The rig's processes and their I/O. The binaries in `src/bin/` — `controller`,
//! `plant-sim`, `can-bridge`, `virtual-drive` — wrap the sans-IO libraries; this
//! library is what they (and the `rig` launcher) share: opening a Zenoh session from
//! the embedded default or a config file, typed publishers and subscribers over
//! [`proto`] messages, detection of peers that speak another protocol version, the
//! configuration files read for the libraries ([`config`]), SocketCAN frames
//! ([`can`]), logging, and the process's monotonic clock.
//!
//! Everything here does I/O; the sans-IO libraries never depend on this crate.

pub mod can;
pub mod cli;
pub mod config;
pub mod estop;
pub mod law;
pub mod rt;
pub mod security;
pub mod tap;

use anyhow::{anyhow, bail, Context};
use proto::{decode, encode, keys::Keys, DecodeError, Message};
use std::collections::HashSet;
use std::marker::PhantomData;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::Session;

/// The default Zenoh configuration: peer mode on loopback, no multicast, no router.
pub const DEFAULT_ZENOH_CONFIG: &str = include_str!("../../deploy/zenoh/peer-loopback.json5");

/// The command-line parser of a controller kind: the names of
/// [`proto::ControllerKind::name`], listed in `--help`.
pub fn controller_kind_parser() -> impl clap::builder::TypedValueParser<Value = proto::ControllerKind> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(proto::ControllerKind::ALL.map(proto::ControllerKind::name))
        .map(|name| proto::ControllerKind::from_name(&name).expect("the parser admits only the kinds' names"))
}

/// A command-line parser of a finite number in [lo, hi]: every numeric flag of the
/// rig's binaries is checked (`Duration::from_secs_f64` panics on NaN, infinity and
/// negatives, and an absurd period would allocate without bound).
pub fn number_in(lo: f64, hi: f64) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |text: &str| {
        let v: f64 = text.trim().parse().map_err(|e| format!("{text:?} is not a number: {e}"))?;
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(format!("{} is not in [{}, {}]", shortest(v), shortest(lo), shortest(hi)))
        }
    }
}

pub use params::shortest;

/// A float for a person: `decimals` places, or from 10⁹ on 4 significant digits in
/// exponent form (`1.000e300`, not 301 digits).
pub fn fixed(v: f64, decimals: usize) -> String {
    if v.is_finite() && v.abs() >= 1e9 {
        format!("{v:.3e}")
    } else {
        format!("{v:.decimals$}")
    }
}

/// Zenoh options common to every binary of the rig.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh configuration file (JSON5); the embedded default is peer mode on loopback.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Endpoint to listen on, e.g. tcp/127.0.0.1:7447 (replaces the file's list).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Endpoint of a peer to connect to (replaces the file's list).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Run with a Zenoh config that lacks QUIC with mutual certificates or access
    /// control: anyone who reaches the network can then put on every key.
    #[arg(long)]
    pub insecure: bool,
    /// A client (a config of mode "client", e.g. one of `rig certs --router`) gives up,
    /// naming the router, when no link to it is up within this many seconds (0: wait
    /// for ever). Default: the command's own timeout, or 30 s for the nodes.
    #[arg(long, value_name = "S", value_parser = number_in(0.0, 86400.0))]
    pub connect_timeout_s: Option<f64>,
    /// The private key (PEM) to put into the config inline, in place of the key files
    /// it names (a run's own sessions: the key is held in memory, never a file).
    #[arg(skip)]
    pub private_key_pem: Option<String>,
}

/// How long a node's client session waits for its router when `--connect-timeout-s`
/// is not given; a service restarted on failure then says why every half minute.
pub const DEFAULT_CONNECT_TIMEOUT_S: f64 = 30.0;

/// What a process does with a Zenoh config that does not protect the rig's keys
/// ([`security::insecurities`]) and no `--insecure`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Insecure {
    /// Refuse to open the session: the process can move a wheel.
    Refuse,
    /// Open it with a warning.
    Warn,
}

/// A Zenoh error without the " at /…/src/lib.rs:1507." its errors end with.
fn without_source_location(e: &str) -> String {
    match e.rfind(" at ") {
        Some(i) if e[i..].trim_end_matches('.').ends_with(|c: char| c.is_ascii_digit()) && e[i..].contains(".rs:") => {
            e[..i].to_owned()
        }
        _ => e.to_owned(),
    }
}

/// Builds the Zenoh configuration from the arguments.
pub fn zenoh_config(args: &ZenohArgs) -> anyhow::Result<zenoh::Config> {
    let mut config = match &args.zenoh_config {
        Some(path) => {
            // Zenoh's own error for a file it cannot read names its source line, not the file.
            std::fs::metadata(path).with_context(|| format!("Zenoh config {}", path.display()))?;
            zenoh::Config::from_file(path)
                .map_err(|e| anyhow!("{}", without_source_location(&e.to_string())))
                .with_context(|| format!("loading Zenoh config {}", path.display()))?
        }
        None => zenoh::Config::from_json5(DEFAULT_ZENOH_CONFIG).map_err(|e| anyhow!("embedded Zenoh config: {e}"))?,
    };
    let list = |v: &[String]| serde_json::to_string(v).expect("a list of strings serialises");
    if !args.listen.is_empty() {
        config
            .insert_json5("listen/endpoints", &list(&args.listen))
            .map_err(|e| anyhow!("--listen {:?}: {e}", args.listen))?;
    }
    if !args.connect.is_empty() {
        config
            .insert_json5("connect/endpoints", &list(&args.connect))
            .map_err(|e| anyhow!("--connect {:?}: {e}", args.connect))?;
    }
    if let Some(pem) = args.private_key_pem.clone().or(inherited_private_key()?) {
        security::insert_private_key(&mut config, &pem).map_err(|e| anyhow!("the private key: {e}"))?;
    }
    Ok(config)
}

/// The private key the launcher handed this process through the file descriptor
/// [`security::KEY_FD_ENV`] names, read to its end once (the descriptor is closed).
fn inherited_private_key() -> anyhow::Result<Option<String>> {
    use std::os::fd::FromRawFd;
    static KEY: std::sync::OnceLock<Result<Option<String>, String>> = std::sync::OnceLock::new();
    let key = KEY.get_or_init(|| {
        let Ok(fd) = std::env::var(security::KEY_FD_ENV) else { return Ok(None) };
        let fd: i32 = fd.parse().map_err(|_| format!("{}={fd}: not a file descriptor", security::KEY_FD_ENV))?;
        if fd < 3 {
            return Err(format!("{}={fd}: not a file descriptor of its own", security::KEY_FD_ENV));
        }
        // SAFETY: the launcher passes this descriptor to this process alone, for this
        // read; nothing else in the process uses it.
        let mut f = unsafe { std::fs::File::from_raw_fd(fd) };
        let mut pem = String::new();
        std::io::Read::read_to_string(&mut f, &mut pem)
            .map_err(|e| format!("reading the private key from {}={fd}: {e}", security::KEY_FD_ENV))?;
        Ok(Some(pem))
    });
    key.clone().map_err(|e| anyhow!(e))
}

/// Opens a Zenoh session as the arguments say; a config that does not protect the
/// rig's keys is refused or warned about, as `insecure` says, unless `--insecure`.
///
/// It returns within its bound whatever the config and the network: every TLS file the
/// config names is checked first (an error names the key and the file); a client's
/// wait for its router is bounded by `--connect-timeout-s` (else
/// [`DEFAULT_CONNECT_TIMEOUT_S`]), after which the error names the router and the config.
pub async fn open_session(args: &ZenohArgs, insecure: Insecure) -> anyhow::Result<Session> {
    // Its key is about to be in memory: closed to other processes of the same user.
    security::not_dumpable();
    let mut config = zenoh_config(args)?;
    let source = config_source(args);
    security::check_tls_files(&config).with_context(|| format!("in {source}"))?;
    let why = security::insecurities(&config);
    if !why.is_empty() && !args.insecure {
        match insecure {
            Insecure::Refuse => bail!(
                "{source} is not secure ({}); use a config made by `rig certs`, or pass --insecure",
                why.join("; ")
            ),
            Insecure::Warn => tracing::warn!(
                config = %source,
                "insecure Zenoh config ({}): anyone who reaches the network can put on every key",
                why.join("; ")
            ),
        }
    }
    let mode = config.get_json("mode").unwrap_or_default();
    let client = mode.trim_matches('"') == "client";
    let bound_s = args.connect_timeout_s.unwrap_or(DEFAULT_CONNECT_TIMEOUT_S);
    let endpoints = config.get_json("connect/endpoints").unwrap_or_default();
    let endpoints = match serde_json::from_str::<Vec<String>>(&endpoints) {
        Ok(list) if !list.is_empty() => list.join(", "),
        _ => endpoints,
    };
    if client && bound_s > 0.0 {
        // Zenoh's own wait gives up at the bound (a router config waits for ever)...
        let ms = (bound_s * 1000.0).round().max(1.0);
        config.insert_json5("connect/timeout_ms", &format!("{ms}")).map_err(|e| anyhow!("connect/timeout_ms: {e}"))?;
        config.insert_json5("connect/exit_on_failure", "true").map_err(|e| anyhow!("connect/exit_on_failure: {e}"))?;
        tracing::info!("connecting to the router at {endpoints} ({source}), for at most {bound_s} s");
    } else if client {
        tracing::info!("connecting to the router at {endpoints} ({source}), waiting for it for ever");
    }
    let no_link = || {
        format!(
            "no link to the router at {endpoints} within {bound_s} s ({source}): is it running and reachable from \
             here, and are its certificates of the same `rig certs` set? (--connect-timeout-s waits longer)"
        )
    };
    let open = zenoh::open(config);
    let opened = if client && bound_s > 0.0 {
        // ... and this one holds whatever else a handshake may wait on.
        let hard = std::time::Duration::from_secs_f64(bound_s + 2.0);
        match tokio::time::timeout(hard, open).await {
            Ok(r) => r,
            Err(_) => bail!("{}", no_link()),
        }
    } else {
        open.await
    };
    opened.map_err(|e| match client {
        // Zenoh's own words add only where in its source it gave up.
        true => anyhow!("{}", no_link()),
        false => anyhow!("opening Zenoh session ({source}; listen {:?}, connect {:?}): {e}", args.listen, args.connect),
    })
}

/// [`open_session`] for a process of the robot `keys` names: a config made for an
/// identity of another robot (`rig certs --robot`, its `metadata/rig_robot`) is
/// refused, naming that robot, since the others would drop every put of this process.
pub async fn open_robot_session(
    args: &ZenohArgs,
    insecure: Insecure,
    keys: &proto::keys::Keys,
) -> anyhow::Result<Session> {
    let config = zenoh_config(args)?;
    if let Some(robot) = security::config_robot(&config) {
        if robot != keys.robot() {
            bail!(
                "{} holds an identity of robot {robot}, not {}: give this node the config made for {} \
                 (`rig certs --robot {}`), or --robot {robot}",
                config_source(args),
                keys.robot(),
                keys.robot(),
                keys.robot()
            );
        }
    }
    open_session(args, insecure).await
}

/// The config's name in messages: its file, or the embedded default.
fn config_source(args: &ZenohArgs) -> String {
    args.zenoh_config.as_ref().map_or("the embedded Zenoh config".to_owned(), |p| p.display().to_string())
}

/// How long closing a session may take. Closing a QUIC link waits for the peer to
/// acknowledge; a peer that already exited never does, and the session would wait for
/// QUIC's idle timeout.
pub const SESSION_CLOSE_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(1);

/// Closes a session, giving up after [`SESSION_CLOSE_TIMEOUT`] (the process exits
/// next; the kernel closes its sockets).
pub async fn close_session(session: Session) -> anyhow::Result<()> {
    match tokio::time::timeout(SESSION_CLOSE_TIMEOUT, session.close()).await {
        Ok(r) => r.map_err(|e| anyhow!("closing session: {e}")),
        Err(_) => {
            tracing::debug!("closing the Zenoh session timed out (a peer already gone)");
            Ok(())
        }
    }
}

/// Logs to stderr, filtered by RUST_LOG (default `info`, Zenoh's own at `warn`).
pub fn init_tracing() {
    // The access control warns at every link on loopback that it matches no
    // interfaces; the rig's subjects are certificates, not interfaces.
    // Zenoh's orchestrator warns at every start that "Scouting delay elapsed before
    // start conditions are met" (its wait for the peers' declarations, which the rig's
    // processes do not need: the launcher waits for their liveliness tokens), and on a
    // failed connect, which `open_session` reports itself, naming router and config.
    init_tracing_with(
        "info,zenoh=warn,zenoh::net::routing::interceptor::access_control=error,zenoh::net::runtime::orchestrator=error",
    );
}

/// Logs to stderr, filtered by RUST_LOG, else by `default_filter`.
pub fn init_tracing_with(default_filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    use std::io::IsTerminal;
    let ansi = std::io::stderr().is_terminal();
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_ansi(ansi).with_writer(std::io::stderr).try_init();
}

/// Nanoseconds of the host's monotonic clock (CLOCK_MONOTONIC as the kernel gives
/// it, not an epoch of this process): stamps of processes on one host compare; stamps
/// of two hosts do not (ARCHITECTURE.md, "Clocks").
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec through a valid pointer; CLOCK_MONOTONIC
    // exists on every Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_MONOTONIC) failed");
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Nanoseconds since the Unix epoch on this host's wall clock (what ROS 2 stamps and
/// log lines carry; 0 before 1970).
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Declares the liveliness token `alive/<node>` of `keys`' robot: the node is up
/// while the token lives (`rig router --stats-every-s` and the launcher watch them).
pub async fn declare_alive(
    session: &Session,
    keys: &Keys,
    node: &str,
) -> anyhow::Result<zenoh::liveliness::LivelinessToken> {
    session.liveliness().declare_token(keys.alive(node)).await.map_err(|e| anyhow!("liveliness token: {e}"))
}

/// A subscriber to the liveliness tokens of this robot's nodes, those already declared
/// included.
pub async fn alive_subscriber(
    session: &Session,
    keys: &Keys,
) -> anyhow::Result<Subscriber<FifoChannelHandler<Sample>>> {
    session
        .liveliness()
        .declare_subscriber(keys.alive("*"))
        .history(true)
        .await
        .map_err(|e| anyhow!("liveliness subscriber: {e}"))
}

/// Waits until the liveliness tokens of all `nodes` of this robot are seen, for at most
/// `within`. A token comes over the same link as its node's earlier declarations, so
/// a node seen here has its subscriptions known here too: what is published next
/// reaches it.
pub async fn wait_for_alive(session: &Session, keys: &Keys, nodes: &[String], within: Duration) -> anyhow::Result<()> {
    let sub = alive_subscriber(session, keys).await?;
    let mut seen = HashSet::new();
    let deadline = tokio::time::Instant::now() + within;
    while !nodes.iter().all(|n| seen.contains(n)) {
        match tokio::time::timeout_at(deadline, sub.recv_async()).await {
            Ok(Ok(token)) if token.kind() == zenoh::sample::SampleKind::Put => {
                if let Some(node) = keys.alive_node(token.key_expr().as_str()) {
                    seen.insert(node.to_owned());
                }
            }
            Ok(Ok(_)) => {}
            Ok(Err(e)) => bail!("liveliness subscriber closed: {e}"),
            Err(_) => {
                let missing: Vec<&String> = nodes.iter().filter(|n| !seen.contains(*n)).collect();
                bail!("no liveliness token of {missing:?} on {} within {} s", keys.alive("*"), within.as_secs_f64());
            }
        }
    }
    Ok(())
}

/// A header stamped now on this host's monotonic clock (see [`monotonic_ns`]).
pub fn monotonic_header(seq: u64, sender: proto::SenderId) -> proto::Header {
    proto::Header { seq, stamp_ns: monotonic_ns(), clock: proto::ClockKind::Monotonic, sender }
}

/// Publishes one message type on one key, reliable, blocking on congestion (no
/// sample of a run is dropped), express (not batched), with the Zenoh encoding
/// `application/octet-stream;rig.v3.<Message>` ([`proto::encoding_schema`]).
pub struct Pub<M> {
    publisher: Publisher<'static>,
    /// Where a copy of each message goes after its put, if anywhere ([`tap`]).
    tap: Option<tap::KeyTap>,
    _m: PhantomData<M>,
}

impl<M: Message> Pub<M> {
    pub async fn declare(session: &Session, key: String) -> anyhow::Result<Self> {
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .express(true)
            .encoding(zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema(proto::encoding_schema::<M>()))
            .await
            .map_err(|e| anyhow!("declaring publisher on {key}: {e}"))?;
        Ok(Self { publisher, tap: None, _m: PhantomData })
    }

    /// The same publisher, handing a copy of each message to `tap` after its put.
    pub fn tapped(mut self, tap: Option<tap::Tap>) -> Self {
        self.tap = tap.map(|t| t.for_key(self.publisher.key_expr().as_str()));
        self
    }

    pub async fn put(&self, msg: &M) -> anyhow::Result<()> {
        let bytes = encode(msg);
        let copy = self.tap.as_ref().map(|_| bytes.clone());
        self.publisher
            .put(bytes)
            .await
            .map_err(|e| anyhow!("publishing {} on {}: {e}", M::NAME, self.publisher.key_expr()))?;
        self.copy(copy);
        Ok(())
    }

    /// Publishes from any thread, without the async runtime: for the real-time loops,
    /// which run on their own threads and answer from Zenoh's receive path.
    pub fn put_now(&self, msg: &M) -> anyhow::Result<()> {
        use zenoh::Wait;
        let bytes = encode(msg);
        let copy = self.tap.as_ref().map(|_| bytes.clone());
        self.publisher
            .put(bytes)
            .wait()
            .map_err(|e| anyhow!("publishing {} on {}: {e}", M::NAME, self.publisher.key_expr()))?;
        self.copy(copy);
        Ok(())
    }

    /// The tap's copy of a message just put.
    fn copy(&self, bytes: Option<Vec<u8>>) {
        if let (Some(tap), Some(bytes)) = (&self.tap, bytes) {
            tap.copy(monotonic_ns(), bytes);
        }
    }

    pub fn key(&self) -> &str {
        self.publisher.key_expr().as_str()
    }
}

/// Copies to `tap` every message that another process puts on `key` (this one's
/// own are copied by its publisher, [`Pub::tapped`]): the launcher takes the key from
/// the tap alone, so a message of anyone else on it reaches the recording this way.
/// Nothing of this process's own comes back through it (a remote-only subscription).
pub async fn tap_others(session: &Session, key: String, tap: &tap::Tap) -> anyhow::Result<Subscriber<()>> {
    let tap = tap.for_key(&key);
    session
        .declare_subscriber(key.clone())
        .allowed_origin(zenoh::sample::Locality::Remote)
        .callback(move |sample: Sample| {
            tap.copy(monotonic_ns(), sample.payload().to_bytes().into_owned());
        })
        .await
        .map_err(|e| anyhow!("declaring subscriber on {key}: {e}"))
}

/// A subscription whose messages are handled where Zenoh receives them, with no
/// channel and no task in between (the real-time paths). Payloads that do not decode
/// are counted and dropped, as by [`Sub`]. Dropping it undeclares the subscription.
pub struct CallbackSub {
    _subscribers: Vec<Subscriber<()>>,
    malformed: Arc<AtomicU64>,
}

impl CallbackSub {
    /// Calls `handle` with every message of type `M` on `key`, on Zenoh's receive
    /// thread: it must be short and must not block on the async runtime.
    pub async fn declare<M: Message>(
        session: &Session,
        key: String,
        handle: impl Fn(M) + Send + Sync + 'static,
    ) -> anyhow::Result<Self> {
        Self::declare_many(session, &[key], handle).await
    }

    /// As [`CallbackSub::declare`], for messages of type `M` on any of `keys`.
    pub async fn declare_many<M: Message>(
        session: &Session,
        keys: &[String],
        handle: impl Fn(M) + Send + Sync + 'static,
    ) -> anyhow::Result<Self> {
        Self::declare_tapped(session, keys, None, handle).await
    }

    /// As [`CallbackSub::declare_many`]; what arrives on `tap`'s key (the first of the
    /// pair) is also copied to its tap, undecodable payloads too, stamped with the time
    /// it arrived. The copy is queued before `handle` runs (a copy and a queue push,
    /// no send), so whatever `handle` sets off, the end of a run included, comes after
    /// it in the tap.
    pub async fn declare_tapped<M: Message>(
        session: &Session,
        keys: &[String],
        tap: Option<(String, tap::Tap)>,
        handle: impl Fn(M) + Send + Sync + 'static,
    ) -> anyhow::Result<Self> {
        let malformed: Arc<AtomicU64> = Arc::default();
        let handle = Arc::new(handle);
        let mut subscribers = Vec::new();
        for key in keys {
            let (counter, handle) = (malformed.clone(), handle.clone());
            let tap = tap.as_ref().filter(|(k, _)| k == key).map(|(k, t)| t.for_key(k));
            let subscriber = session
                .declare_subscriber(key.clone())
                .callback(move |sample: Sample| {
                    let payload = sample.payload().to_bytes();
                    if let Some(tap) = &tap {
                        tap.copy(monotonic_ns(), payload.to_vec());
                    }
                    if let Ok(m) = decode_payload_counted::<M>(&payload, &sample, &counter) {
                        handle(m);
                    }
                })
                .await
                .map_err(|e| anyhow!("declaring subscriber on {key}: {e}"))?;
            subscribers.push(subscriber);
        }
        Ok(Self { _subscribers: subscribers, malformed })
    }

    /// How many payloads were dropped as malformed.
    pub fn malformed(&self) -> u64 {
        self.malformed.load(Ordering::Relaxed)
    }
}

/// Decodes a sample's payload; a failure is counted in `malformed` (and logged the
/// first time).
fn decode_counted<M: Message>(sample: &Sample, malformed: &AtomicU64) -> Result<M, DecodeError> {
    decode_payload_counted(&sample.payload().to_bytes(), sample, malformed)
}

/// As [`decode_counted`], of the sample's payload already in one piece.
fn decode_payload_counted<M: Message>(
    payload: &[u8],
    sample: &Sample,
    malformed: &AtomicU64,
) -> Result<M, DecodeError> {
    let result = decode::<M>(payload);
    if let Err(e) = &result {
        let n = malformed.fetch_add(1, Ordering::Relaxed);
        if n == 0 {
            let key = sample.key_expr();
            tracing::warn!(%key, error = %e, "dropping malformed {} (further ones are counted)", M::NAME);
        }
    }
    result
}

/// Subscribes to one message type on one key. Payloads that do not decode are
/// counted and dropped, with a warning the first time.
pub struct Sub<M> {
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    malformed: Arc<AtomicU64>,
    _m: PhantomData<M>,
}

impl<M: Message> Sub<M> {
    pub async fn declare(session: &Session, key: String) -> anyhow::Result<Self> {
        let subscriber = session
            .declare_subscriber(key.clone())
            .with(FifoChannel::new(65_536))
            .await
            .map_err(|e| anyhow!("declaring subscriber on {key}: {e}"))?;
        Ok(Self { subscriber, malformed: Arc::default(), _m: PhantomData })
    }

    /// The next message that decodes; `None` when the session closed.
    pub async fn recv(&self) -> Option<M> {
        loop {
            let sample = self.subscriber.recv_async().await.ok()?;
            match self.decode(&sample) {
                Ok(m) => return Some(m),
                Err(_) => continue,
            }
        }
    }

    /// The next message that decodes if one is waiting, without blocking (for loops
    /// on their own threads); `None` when none is.
    pub fn try_recv(&self) -> Option<M> {
        while let Ok(Some(sample)) = self.subscriber.try_recv() {
            if let Ok(m) = self.decode(&sample) {
                return Some(m);
            }
        }
        None
    }

    fn decode(&self, sample: &Sample) -> Result<M, DecodeError> {
        decode_counted(sample, &self.malformed)
    }

    /// How many payloads were dropped as malformed.
    pub fn malformed(&self) -> u64 {
        self.malformed.load(Ordering::Relaxed)
    }
}

/// Watches a robot's keys in every other protocol version
/// ([`Keys::other_versions`]) and reports, once per version, a peer that speaks
/// another major version than this node. Its samples are never decoded, and no
/// message of this version reaches the watch. The returned watch must be kept alive.
pub async fn watch_foreign_versions(session: &Session, keys: &Keys) -> anyhow::Result<VersionWatch> {
    let seen = Arc::new(std::sync::Mutex::new(HashSet::new()));
    let mut subscribers = Vec::new();
    for expr in keys.other_versions() {
        let seen = seen.clone();
        let sub = session
            .declare_subscriber(expr.clone())
            .callback(move |sample: Sample| {
                let key = sample.key_expr().as_str();
                if let Some(v) = proto::keys::version_of(key) {
                    if v != proto::PROTOCOL_MAJOR as u32 && seen.lock().map(|mut s| s.insert(v)).unwrap_or(false) {
                        tracing::error!(
                            key,
                            peer_version = v,
                            our_version = proto::PROTOCOL_MAJOR,
                            "a peer speaks another protocol version; its messages are ignored"
                        );
                    }
                }
            })
            .await
            .map_err(|e| anyhow!("declaring version watch on {expr}: {e}"))?;
        subscribers.push(sub);
    }
    Ok(VersionWatch { _subscribers: subscribers })
}

/// The subscriptions of [`watch_foreign_versions`]; dropping it ends the watch.
pub struct VersionWatch {
    _subscribers: Vec<Subscriber<()>>,
}

/// Resolves when the process gets SIGINT, SIGTERM or SIGHUP (a closed terminal or a
/// dropped SSH session ends a node as an operator's Ctrl-C does: can-bridge zeroes and
/// idles its axes, `rig record` closes its file).
pub async fn shutdown_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    let mut term = signal(SignalKind::terminate()).expect("installing a SIGTERM handler");
    let mut hup = signal(SignalKind::hangup()).expect("installing a SIGHUP handler");
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
        _ = hup.recv() => {}
    }
}

#[cfg(test)]
mod version_watch_tests {
    use zenoh::key_expr::KeyExpr;

    /// Whether one of the watch's expressions matches `key`.
    fn watched(keys: &proto::keys::Keys, key: &str) -> bool {
        let key = KeyExpr::try_from(key).unwrap();
        keys.other_versions().iter().any(|e| KeyExpr::try_from(e.as_str()).unwrap().intersects(&key))
    }

    #[test]
    fn the_version_watch_sees_every_other_version_and_none_of_this_one() {
        let keys = proto::keys::Keys::new("bot").unwrap();
        for topic in proto::keys::Topic::ALL {
            let ours = keys.key(topic);
            assert!(!watched(&keys, &ours), "{ours} is this version's");
            for v in (0..=1000).filter(|&v| v != u32::from(proto::PROTOCOL_MAJOR)) {
                let theirs = ours.replacen(&format!("/v{}/", proto::PROTOCOL_MAJOR), &format!("/v{v}/"), 1);
                assert!(watched(&keys, &theirs), "{theirs} is not watched");
            }
        }
        assert!(!watched(&keys, &format!("rig/v{}/bot/alive/controller", proto::PROTOCOL_MAJOR)));
        assert!(!watched(&keys, "rig/v9/other-bot/state"), "another robot's keys");
    }
}

#[cfg(test)]
mod number_tests {
    use super::*;

    #[test]
    fn numbers_print_short_and_read_back() {
        for v in [0.0, 0.1, -2.5, 1e300, -1e-300, 123456789.0, 1e22, f64::MAX, f64::MIN_POSITIVE] {
            let t = shortest(v);
            assert!(t.len() <= 24, "{t}");
            assert_eq!(t.parse::<f64>().unwrap().to_bits(), v.to_bits(), "{t}");
        }
        assert_eq!(shortest(0.25), "0.25", "the plain form while it is short");
        assert_eq!(shortest(1e300), "1e300");
        assert_eq!(fixed(0.00694, 4), "0.0069");
        assert_eq!(fixed(186.46, 1), "186.5");
        assert_eq!(fixed(1e300, 1), "1.000e300");
        assert_eq!(fixed(-2.5e12, 0), "-2.500e12");
        let e = number_in(0.0, 3600.0)("1e300").unwrap_err();
        assert_eq!(e, "1e300 is not in [0, 3600]");
    }
}

#[cfg(test)]
mod zenoh_config_tests {
    use super::*;

    fn with_file(path: &str) -> ZenohArgs {
        ZenohArgs { zenoh_config: Some(PathBuf::from(path)), ..ZenohArgs::default() }
    }

    #[test]
    fn a_missing_or_bad_zenoh_config_is_named_and_no_source_path_is_printed() {
        let said = format!("{:?}", zenoh_config(&with_file("/nonexistent/robot.json5")).unwrap_err());
        assert!(said.contains("Zenoh config /nonexistent/robot.json5") && said.contains("os error 2"), "{said}");
        assert!(!said.contains(".rs:"), "{said}");
        let dir = std::env::temp_dir().join(format!("rig-zenoh-config-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("bad.json5");
        std::fs::write(&bad, "{ mode: \"peer\", no_such_key: 1 }").unwrap();
        let said = format!("{:?}", zenoh_config(&with_file(bad.to_str().unwrap())).unwrap_err());
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(said.contains("loading Zenoh config") && !said.contains(".rs:"), "{said}");
        assert_eq!(without_source_location("x at /a/src/lib.rs:1507."), "x");
        assert_eq!(without_source_location("a user at home"), "a user at home");
    }
}
