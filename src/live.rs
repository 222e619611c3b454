//! The live view: `--live` serves a run over the Foxglove WebSocket protocol (the
//! `foxglove` crate's server), with exactly the channels, schemas and messages the
//! run's MCAP gets, as they are written. Open Foxglove, "Open connection", "Foxglove
//! WebSocket", `ws://HOST:PORT` (README.md, "Foxglove").

use anyhow::{anyhow, Context as _};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};
use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Messages queued per client; a client slower than the run loses the oldest (the
/// run itself never waits for a viewer).
pub const LIVE_BACKLOG_MESSAGES: usize = 1 << 15;

/// `--live`: serve the run to Foxglove as it happens.
#[derive(Debug, Clone, clap::Args)]
pub struct LiveArgs {
    /// Serve the run over the Foxglove WebSocket protocol while it runs (Foxglove:
    /// Open connection, Foxglove WebSocket, ws://HOST:PORT).
    #[arg(long)]
    pub live: bool,
    /// Address the live view listens on (0.0.0.0 for other hosts: it needs no login,
    /// and it only shows, never sends).
    #[arg(long, default_value = "127.0.0.1", value_name = "HOST")]
    pub live_host: String,
    /// Port of the live view (0: any free one, printed).
    #[arg(long, default_value_t = 8765, value_name = "PORT")]
    pub live_port: u16,
    /// Wait up to this many seconds for a Foxglove client before the run starts (a
    /// lockstep run is over in seconds).
    #[arg(long, default_value_t = 0.0, value_parser = rig_node::number_in(0.0, 3600.0), value_name = "S")]
    pub live_wait_s: f64,
    /// After the run, keep serving this many seconds while a client is connected (so
    /// it gets what is still queued for it, and the nodes' logs).
    #[arg(long, default_value_t = 10.0, value_parser = rig_node::number_in(0.0, 3600.0), value_name = "S")]
    pub live_linger_s: f64,
}

/// A running live view.
pub struct LiveView {
    context: Arc<Context>,
    server: WebSocketServerHandle,
    linger: Duration,
}

impl LiveView {
    /// Starts the server when `--live` was given.
    pub async fn start(args: &LiveArgs) -> anyhow::Result<Option<Self>> {
        if !args.live {
            return Ok(None);
        }
        let context = Context::new();
        let server = WebSocketServer::new()
            .name("rig")
            .bind(args.live_host.clone(), args.live_port)
            .context(&context)
            .message_backlog_size(LIVE_BACKLOG_MESSAGES)
            .start()
            .await
            .map_err(|e| anyhow!("starting the live view on {}:{}: {e}", args.live_host, args.live_port))?;
        eprintln!(
            "rig: live view on ws://{}:{} (Foxglove: Open connection, Foxglove WebSocket)",
            args.live_host,
            server.port()
        );
        let view = Self { context, server, linger: Duration::from_secs_f64(args.live_linger_s) };
        if args.live_wait_s > 0.0 {
            let until = Instant::now() + Duration::from_secs_f64(args.live_wait_s);
            while view.server.client_count() == 0 && Instant::now() < until {
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            match view.server.client_count() {
                0 => eprintln!("rig: no live client within {:.0} s; running without one", args.live_wait_s),
                n => eprintln!("rig: {n} live client(s) connected"),
            }
        }
        Ok(Some(view))
    }

    pub fn port(&self) -> u16 {
        self.server.port()
    }

    /// The channels of one recording, for its writer thread.
    pub(crate) fn channels(&self) -> LiveChannels {
        LiveChannels { context: self.context.clone(), channels: HashMap::new() }
    }

    /// Stops serving once no client is connected or `--live-linger-s` has passed
    /// (clients then see the connection close), and waits for the server.
    pub async fn stop(self) {
        let until = Instant::now() + self.linger;
        while self.server.client_count() > 0 && Instant::now() < until {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        self.server.stop().wait().await;
    }
}

/// The live channels of a recording, keyed like its MCAP channels.
pub(crate) struct LiveChannels {
    context: Arc<Context>,
    channels: HashMap<u16, Arc<RawChannel>>,
}

impl LiveChannels {
    /// Advertises the MCAP channel `id` (topic, message encoding, schema) to clients.
    pub(crate) fn add(
        &mut self,
        id: u16,
        topic: &str,
        encoding: &str,
        schema: Option<(&str, &str, Vec<u8>)>,
    ) -> anyhow::Result<()> {
        let schema = schema.map(|(name, enc, data)| Schema::new(name, enc, data));
        let channel = ChannelBuilder::new(topic)
            .message_encoding(encoding)
            .schema(schema)
            .context(&self.context)
            .build_raw()
            .with_context(|| format!("advertising {topic} on the live view"))?;
        self.channels.insert(id, channel);
        Ok(())
    }

    /// Sends a message of channel `id` to the clients subscribed to it.
    pub(crate) fn log(&self, id: u16, log_ns: u64, data: &[u8]) {
        if let Some(c) = self.channels.get(&id) {
            c.log_with_meta(data, PartialMetadata { log_time: Some(log_ns) });
        }
    }
}

impl Drop for LiveChannels {
    fn drop(&mut self) {
        for c in self.channels.values() {
            c.close();
        }
    }
}
