//! The launcher's own Zenoh session during a run: it listens on a loopback port the
//! nodes connect to, sees their liveliness tokens, and receives every sample of the
//! robot's key space, each decoded once into a [`Sample`].

use crate::record::sample::{Rejected, Sample};
use crate::run::procs::{endpoint, Proc};
use anyhow::{anyhow, bail};
use proto::keys::Keys;
use rig_node::{Insecure, ZenohArgs};
use std::collections::HashSet;
use std::path::Path;
use std::time::{Duration, Instant};
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::sample::SampleKind;

/// How long one wait for a sample or a token lasts before the caller checks its
/// processes and deadlines again.
pub const POLL_INTERVAL: Duration = Duration::from_millis(100);
/// Samples buffered between the session and the run loop.
const QUEUE_SAMPLES: usize = 1 << 20;

type SampleSub = zenoh::pubsub::Subscriber<FifoChannelHandler<zenoh::sample::Sample>>;

/// The observer session of one run.
pub struct Observer {
    session: zenoh::Session,
    keys: Keys,
    all: SampleSub,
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
    /// liveliness tokens.
    pub async fn open(keys: &Keys, zenoh_config: &Path, port: u16) -> anyhow::Result<Self> {
        let args = ZenohArgs {
            zenoh_config: Some(zenoh_config.to_owned()),
            listen: vec![endpoint(port)],
            connect: vec![],
            ..Default::default()
        };
        let session = rig_node::open_session(&args, Insecure::Refuse).await?;
        let all = session
            .declare_subscriber(keys.all())
            .with(FifoChannel::new(QUEUE_SAMPLES))
            .await
            .map_err(|e| anyhow!("subscribing to {}: {e}", keys.all()))?;
        let alive = rig_node::alive_subscriber(&session, keys).await?;
        let _token = rig_node::declare_alive(&session, keys, "rig").await?;
        Ok(Self {
            session,
            keys: keys.clone(),
            all,
            alive,
            seen: HashSet::new(),
            rejected: Rejected::default(),
            _token,
        })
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
                     program too, README \"Your own controller\")",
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
        let Ok(s) = tokio::time::timeout(POLL_INTERVAL, self.all.recv_async()).await else { return Ok(None) };
        let s = s.map_err(|e| anyhow!("recorder subscription closed: {e}"))?;
        let sample = Sample::from_wire(s.key_expr().as_str(), s.payload().to_bytes().into_owned());
        self.rejected.count(&sample);
        Ok(Some(sample))
    }

    /// Reports what was rejected and closes the session.
    pub async fn close(self) -> anyhow::Result<()> {
        self.rejected.report();
        drop(self._token);
        drop(self.all);
        drop(self.alive);
        rig_node::close_session(self.session).await
    }
}
