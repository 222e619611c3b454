//! The live view: `--live` serves a run over the Foxglove WebSocket protocol (the
//! `foxglove` crate's server), with exactly the channels, schemas and messages the
//! run's MCAP gets, as they are written. Open Foxglove, "Open connection", "Foxglove
//! WebSocket", `ws://HOST:PORT` (docs/src/recordings.md).
//!
//! The crate's server speaks the subprotocol `foxglove.sdk.v1` only; clients built on
//! `@foxglove/ws-protocol` (Lichtblick among them) offer `foxglove.websocket.v1`, which
//! carries the same messages. So the port clients reach is a small proxy
//! ([`negotiate`]): it names `foxglove.sdk.v1` in such a client's handshake request,
//! the older name in the server's answer, and then passes the bytes both ways.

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

/// The subprotocol of the foxglove crate's server, and the older name of the same
/// protocol that `@foxglove/ws-protocol` clients offer.
pub const SUBPROTOCOL_SDK: &str = "foxglove.sdk.v1";
pub const SUBPROTOCOL_LEGACY: &str = "foxglove.websocket.v1";
/// The longest HTTP handshake head the proxy reads.
const MAX_HANDSHAKE_BYTES: usize = 16 * 1024;

/// A channel the live view advertises before it lets its first client in.
///
/// The foxglove server (0.30) advertises a channel made while a client is connected
/// before it notes the channel for that client; a client that subscribes at once (as
/// `@foxglove/ws-protocol` clients do) can be told "unknown channel" and then never
/// gets its messages. The channels a client finds at connecting are noted before the
/// server reads the client's first message, so the live view makes every channel a
/// run is known to write up front (`run_channels` of the recorder).
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelSpec {
    pub topic: String,
    pub encoding: &'static str,
    /// Schema name, schema encoding, schema text.
    pub schema: Option<(String, &'static str, Vec<u8>)>,
}

/// A running live view.
pub struct LiveView {
    context: Arc<Context>,
    /// The channels made up front ([`ChannelSpec`]), by topic.
    preset: Arc<HashMap<String, foxglove::ChannelId>>,
    /// Topics a recording advertised that were not made up front.
    late: Arc<std::sync::Mutex<Vec<String>>>,
    server: WebSocketServerHandle,
    linger: Duration,
    port: u16,
    proxy: tokio::task::JoinHandle<()>,
}

/// The value of header `name` in an HTTP head, and the byte range of that value.
fn header<'a>(head: &'a str, name: &str) -> Option<(&'a str, std::ops::Range<usize>)> {
    let mut at = 0;
    for line in head.split_inclusive("\r\n") {
        if let Some((k, v)) = line.split_once(':') {
            if k.trim().eq_ignore_ascii_case(name) {
                let start = at + k.len() + 1;
                let value = v.trim_end_matches("\r\n");
                let lead = value.len() - value.trim_start().len();
                let value = value.trim();
                return Some((value, start + lead..start + lead + value.len()));
            }
        }
        at += line.len();
    }
    None
}

/// The handshake request as the server gets it: a client that offers only the older
/// subprotocol name offers the server's instead. True when it did.
pub fn negotiate(request: &str) -> (String, bool) {
    let Some((value, range)) = header(request, "Sec-WebSocket-Protocol") else { return (request.to_owned(), false) };
    let offered: Vec<&str> = value.split(',').map(str::trim).collect();
    if !offered.contains(&SUBPROTOCOL_LEGACY) || offered.iter().any(|p| p.starts_with("foxglove.sdk.")) {
        return (request.to_owned(), false);
    }
    let mut out = request.to_owned();
    out.replace_range(range, SUBPROTOCOL_SDK);
    (out, true)
}

/// The server's handshake answer as a client that offered the older name gets it.
pub fn answer(response: &str, legacy: bool) -> String {
    match header(response, "Sec-WebSocket-Protocol") {
        Some((SUBPROTOCOL_SDK, range)) if legacy => {
            let mut out = response.to_owned();
            out.replace_range(range, SUBPROTOCOL_LEGACY);
            out
        }
        _ => response.to_owned(),
    }
}

/// Reads an HTTP head (up to and including the blank line) from `from`; returns it
/// and whatever came after it in the same reads.
async fn read_head(from: &mut tokio::net::TcpStream) -> std::io::Result<(String, Vec<u8>)> {
    use tokio::io::AsyncReadExt;
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            return Ok((String::from_utf8_lossy(&buf).into_owned(), rest));
        }
        if buf.len() > MAX_HANDSHAKE_BYTES {
            return Err(std::io::Error::new(std::io::ErrorKind::InvalidData, "handshake head too long"));
        }
        let n = from.read(&mut chunk).await?;
        if n == 0 {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// One client through the proxy to the server at `server`.
async fn proxy_one(mut client: tokio::net::TcpStream, server: std::net::SocketAddr) -> std::io::Result<()> {
    use tokio::io::AsyncWriteExt;
    client.set_nodelay(true)?;
    let (request, early) = read_head(&mut client).await?;
    let (request, legacy) = negotiate(&request);
    let mut upstream = tokio::net::TcpStream::connect(server).await?;
    upstream.set_nodelay(true)?;
    upstream.write_all(request.as_bytes()).await?;
    upstream.write_all(&early).await?;
    let (response, early) = read_head(&mut upstream).await?;
    client.write_all(answer(&response, legacy).as_bytes()).await?;
    client.write_all(&early).await?;
    tokio::io::copy_bidirectional(&mut client, &mut upstream).await?;
    Ok(())
}

impl LiveView {
    /// Starts the server when `--live` was given, with the channels of `known` made
    /// before any client can connect ([`ChannelSpec`]).
    pub async fn start(args: &LiveArgs, known: &[ChannelSpec]) -> anyhow::Result<Option<Self>> {
        if !args.live {
            return Ok(None);
        }
        let context = Context::new();
        let mut preset = HashMap::new();
        for spec in known {
            let channel = build_channel(&context, &spec.topic, spec.encoding, spec.schema.clone())?;
            preset.insert(spec.topic.clone(), channel.id());
        }
        let listener = tokio::net::TcpListener::bind((args.live_host.as_str(), args.live_port))
            .await
            .with_context(|| format!("starting the live view on {}:{}", args.live_host, args.live_port))?;
        let port = listener.local_addr()?.port();
        let server = WebSocketServer::new()
            .name("rig")
            .bind("127.0.0.1", 0)
            .context(&context)
            .message_backlog_size(LIVE_BACKLOG_MESSAGES)
            .start()
            .await
            .map_err(|e| anyhow!("starting the live view's server: {e}"))?;
        let upstream = std::net::SocketAddr::from(([127, 0, 0, 1], server.port()));
        let proxy = tokio::spawn(async move {
            while let Ok((client, from)) = listener.accept().await {
                tokio::spawn(async move {
                    if let Err(e) = proxy_one(client, upstream).await {
                        tracing::debug!("live view client {from}: {e}");
                    }
                });
            }
        });
        eprintln!("rig: live view on ws://{}:{port} (Foxglove: Open connection, Foxglove WebSocket)", args.live_host);
        let view = Self {
            context,
            preset: Arc::new(preset),
            late: Arc::default(),
            server,
            linger: Duration::from_secs_f64(args.live_linger_s),
            port,
            proxy,
        };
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
        self.port
    }

    /// The channels of one recording, for its writer thread.
    pub(crate) fn channels(&self) -> LiveChannels {
        LiveChannels {
            context: self.context.clone(),
            channels: HashMap::new(),
            preset: self.preset.clone(),
            late: self.late.clone(),
        }
    }

    /// The topics recordings advertised that were not made up front: channels a
    /// client subscribing at once may miss.
    pub fn late_channels(&self) -> Vec<String> {
        self.late.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone()
    }

    /// Stops serving once no client is connected or `--live-linger-s` has passed
    /// (clients then see the connection close), and waits for the server.
    pub async fn stop(self) {
        let until = Instant::now() + self.linger;
        while self.server.client_count() > 0 && Instant::now() < until {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        self.proxy.abort();
        self.server.stop().wait().await;
    }
}

/// The live channels of a recording, keyed like its MCAP channels.
pub(crate) struct LiveChannels {
    context: Arc<Context>,
    channels: HashMap<u16, Arc<RawChannel>>,
    preset: Arc<HashMap<String, foxglove::ChannelId>>,
    late: Arc<std::sync::Mutex<Vec<String>>>,
}

/// A channel of `context`: the one made before if it is the same (topic, encoding,
/// schema), else a new one, advertised to the clients.
fn build_channel(
    context: &Arc<Context>,
    topic: &str,
    encoding: &str,
    schema: Option<(String, &str, Vec<u8>)>,
) -> anyhow::Result<Arc<RawChannel>> {
    let schema = schema.map(|(name, enc, data)| Schema::new(name, enc, data));
    ChannelBuilder::new(topic)
        .message_encoding(encoding)
        .schema(schema)
        .context(context)
        .build_raw()
        .with_context(|| format!("advertising {topic} on the live view"))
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
        let channel = build_channel(&self.context, topic, encoding, schema.map(|(n, e, d)| (n.to_owned(), e, d)))?;
        if self.preset.get(topic) != Some(&channel.id()) {
            tracing::debug!("{topic} was advertised on the live view after it opened");
            self.late.lock().unwrap_or_else(std::sync::PoisonError::into_inner).push(topic.to_owned());
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    const REQUEST: &str = "GET / HTTP/1.1\r\nHost: 127.0.0.1:8765\r\nUpgrade: websocket\r\n\
        Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nsec-websocket-protocol:  PROTOS\r\n\r\n";

    #[test]
    fn a_client_of_the_older_name_is_offered_as_the_servers_and_answered_by_its_own() {
        for (offered, sent, legacy) in [
            ("foxglove.websocket.v1", "foxglove.sdk.v1", true),
            ("foxglove.sdk.v1", "foxglove.sdk.v1", false),
            ("foxglove.websocket.v1, foxglove.sdk.v1.1", "foxglove.websocket.v1, foxglove.sdk.v1.1", false),
            ("chat", "chat", false),
        ] {
            let (out, was) = negotiate(&REQUEST.replace("PROTOS", offered));
            assert_eq!(out, REQUEST.replace("PROTOS", sent), "{offered}");
            assert_eq!(was, legacy, "{offered}");
        }
        let (none, was) = negotiate("GET / HTTP/1.1\r\nHost: x\r\n\r\n");
        assert_eq!((none.as_str(), was), ("GET / HTTP/1.1\r\nHost: x\r\n\r\n", false));
        let response = "HTTP/1.1 101 Switching Protocols\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n";
        assert_eq!(answer(response, true), response.replace("foxglove.sdk.v1", "foxglove.websocket.v1"));
        assert_eq!(answer(response, false), response);
    }
}
