//! Every run as MCAP: each key of the rig's key space is a JSON channel (message
//! encoding `json`, schema encoding `jsonschema`, generated from the wire types) that
//! Foxglove's plot and table panels read without a plugin, plus a raw channel
//! (`raw:<key>`, encoding `postcard`) keeping the exact payload bytes for replay.
//! Robot and reference poses are also written as `foxglove.PoseInFrame` for the 3D
//! panel. Publish times are the messages' header stamps; log times the recorder's
//! receive time (CLOCK_MONOTONIC), or in lockstep the simulated stamp.

use crate::sample::Sample;
use anyhow::{anyhow, Context};
use mcap::records::{MessageHeader, Metadata};
use proto::{AnyMessage, Message};
use schemars::JsonSchema;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Name of the metadata record describing the run (scenario text, controller kind…).
pub const RUN_METADATA: &str = "rig.run";
/// Prefix of the raw (postcard) channels.
pub const RAW_PREFIX: &str = "raw:";

const POSE_SCHEMA: &str = concat!(
    r#"{"type":"object","title":"foxglove.PoseInFrame","properties":{"#,
    r#""timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"#,
    r#""frame_id":{"type":"string"},"#,
    r#""pose":{"type":"object","properties":{"#,
    r#""position":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"#,
    r#""orientation":{"type":"object","properties":{"#,
    r#""x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}}}"#
);

/// A sample's message as the JSON channels write it.
struct Json {
    type_name: &'static str,
    schema: fn() -> String,
    json: Vec<u8>,
    stamp_ns: u64,
    pose: Option<proto::Pose>,
}

fn schema_of<M: JsonSchema>() -> String {
    let generator = schemars::generate::SchemaSettings::draft07().with(|s| s.inline_subschemas = true).into_generator();
    serde_json::to_string(&generator.into_root_schema_for::<M>()).expect("a schema serialises")
}

fn typed<M: Message + Serialize + JsonSchema>(m: &M, pose: Option<proto::Pose>) -> Json {
    Json {
        type_name: M::NAME,
        schema: schema_of::<M>,
        json: serde_json::to_vec(m).expect("messages serialise to JSON"),
        stamp_ns: m.header().stamp_ns,
        pose,
    }
}

fn json_of(m: &AnyMessage) -> Json {
    match m {
        AnyMessage::State(m) => typed(m, Some(m.pose)),
        AnyMessage::WheelCmd(m) => typed(m, None),
        AnyMessage::Reference(m) => typed(m, Some(m.pose)),
        AnyMessage::ControllerTelemetry(m) => typed(m, None),
        AnyMessage::SimStatus(m) => typed(m, None),
        AnyMessage::SimControl(m) => typed(m, None),
        AnyMessage::DriveStatus(m) => typed(m, None),
        AnyMessage::EStop(m) => typed(m, None),
        AnyMessage::LoopDelay(m) => typed(m, None),
    }
}

fn pose_json(stamp_ns: u64, p: &proto::Pose) -> Vec<u8> {
    let (s, c) = (p.theta_rad / 2.0).sin_cos();
    serde_json::to_vec(&serde_json::json!({
        "timestamp": { "sec": stamp_ns / 1_000_000_000, "nsec": stamp_ns % 1_000_000_000 },
        "frame_id": "world",
        "pose": {
            "position": { "x": p.x_m, "y": p.y_m, "z": 0.0 },
            "orientation": { "x": 0.0, "y": 0.0, "z": s, "w": c },
        },
    }))
    .expect("JSON serialises")
}

/// A message of the recording is at most this large; a larger payload is dropped
/// and counted (the rig's largest message, a loop delay, is a few KiB).
pub const MAX_RECORDED_PAYLOAD: usize = 64 * 1024;
/// Undecodable payloads recorded (raw) per key; further ones are only counted.
pub const MAX_UNDECODABLE_PER_KEY: u64 = 1000;
/// Samples queued for the writer thread; a full queue makes the recorder wait.
const QUEUE_SAMPLES: usize = 1 << 14;
/// A chunk is closed and written out when it is this old (or [`CHUNK_BYTES`] large):
/// a recording cut by a kill loses at most this much.
pub const CHUNK_AGE: Duration = Duration::from_millis(500);
const CHUNK_BYTES: u64 = 1 << 20;

/// What a finished recording holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Recorded {
    pub messages: u64,
    /// Samples not recorded: payloads over [`MAX_RECORDED_PAYLOAD`], undecodable
    /// payloads of a key past [`MAX_UNDECODABLE_PER_KEY`].
    pub dropped: u64,
}

/// Writes an MCAP file as samples come, in a thread of its own: chunks of at most
/// [`CHUNK_BYTES`] are closed at least every [`CHUNK_AGE`], so what is on disk is a
/// readable file up to the last chunk whatever kills the rig (`rig recover` then
/// writes its summary section). Memory stays bounded: a bounded queue, capped
/// payloads.
pub struct McapSink {
    path: PathBuf,
    tx: Option<std::sync::mpsc::SyncSender<Sample>>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<u64>>>,
    dropped: u64,
    undecodable: HashMap<String, u64>,
}

impl McapSink {
    pub fn create(path: &Path, metadata: BTreeMap<String, String>) -> anyhow::Result<Self> {
        let mut writer = Writer::create(path, metadata)?;
        let (tx, rx) = std::sync::mpsc::sync_channel::<Sample>(QUEUE_SAMPLES);
        let thread = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || {
                loop {
                    match rx.recv_timeout(CHUNK_AGE) {
                        Ok(sample) => writer.write_now(&sample)?,
                        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
                    }
                    writer.flush_if_old()?;
                }
                writer.finish()
            })
            .context("starting the MCAP writer")?;
        Ok(Self { path: path.to_owned(), tx: Some(tx), thread: Some(thread), dropped: 0, undecodable: HashMap::new() })
    }

    /// Records one sample: its JSON form, its raw bytes, and for poses a
    /// `foxglove.PoseInFrame`. Samples that are no message are kept raw only, up to
    /// [`MAX_UNDECODABLE_PER_KEY`] per key.
    pub fn write(&mut self, sample: Sample) -> anyhow::Result<()> {
        if sample.payload.len() > MAX_RECORDED_PAYLOAD {
            self.dropped += 1;
            return Ok(());
        }
        if sample.message().is_none() {
            let n = self.undecodable.entry(sample.key.clone()).or_default();
            *n += 1;
            if *n > MAX_UNDECODABLE_PER_KEY {
                self.dropped += 1;
                return Ok(());
            }
        }
        let tx = self.tx.as_ref().expect("the sender lives until finish");
        if tx.send(sample).is_err() {
            // The writer stopped: its error says why.
            let thread = self.thread.take().expect("the writer is joined once");
            let err = thread.join().map_err(|_| anyhow!("the MCAP writer panicked"))?.err();
            return Err(err.unwrap_or_else(|| anyhow!("the MCAP writer of {} stopped", self.path.display())));
        }
        Ok(())
    }

    /// Finishes the file (summary, index); waits for the writer.
    pub fn finish(mut self) -> anyhow::Result<Recorded> {
        drop(self.tx.take());
        let thread = self.thread.take().expect("the writer is joined once");
        let messages = thread.join().map_err(|_| anyhow!("the MCAP writer panicked"))??;
        let undecodable: u64 = self.undecodable.values().sum();
        if undecodable > 0 {
            tracing::warn!(count = undecodable, "recorded undecodable payloads raw only");
        }
        if self.dropped > 0 {
            tracing::warn!(count = self.dropped, "samples not recorded (oversized, or junk past the per-key cap)");
        }
        Ok(Recorded { messages, dropped: self.dropped })
    }
}

/// The MCAP writer of a [`McapSink`]'s thread.
struct Writer {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    seq: u32,
    messages: u64,
    /// When the chunk being filled got its first message.
    chunk_started: Option<Instant>,
}

impl Writer {
    fn create(path: &Path, metadata: BTreeMap<String, String>) -> anyhow::Result<Self> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut writer = mcap::WriteOptions::new()
            .profile("rig")
            .chunk_size(Some(CHUNK_BYTES))
            .create(BufWriter::new(file))
            .map_err(|e| anyhow!("starting {}: {e}", path.display()))?;
        writer
            .write_metadata(&Metadata { name: RUN_METADATA.to_owned(), metadata })
            .map_err(|e| anyhow!("writing metadata: {e}"))?;
        writer.flush().map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
        Ok(Self {
            path: path.to_owned(),
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            seq: 0,
            messages: 0,
            chunk_started: None,
        })
    }

    /// Closes the chunk being filled and writes it out once it is [`CHUNK_AGE`] old.
    fn flush_if_old(&mut self) -> anyhow::Result<()> {
        if self.chunk_started.is_some_and(|t| t.elapsed() >= CHUNK_AGE) {
            self.writer.flush().map_err(|e| anyhow!("writing {}: {e}", self.path.display()))?;
            self.chunk_started = None;
        }
        Ok(())
    }

    /// Finishes the file; the number of messages written.
    fn finish(mut self) -> anyhow::Result<u64> {
        self.writer.finish().map_err(|e| anyhow!("finishing {}: {e}", self.path.display()))?;
        Ok(self.messages)
    }

    /// The channel of `topic`, created on first use; `schema` is (name, encoding,
    /// a function making the schema text) and is only called then.
    fn channel(
        &mut self,
        topic: &str,
        encoding: &str,
        schema: Option<(&str, &str, &dyn Fn() -> String)>,
    ) -> anyhow::Result<u16> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema_id = match schema {
            None => 0,
            Some((name, enc, data)) => match self.schemas.get(name) {
                Some(&id) => id,
                None => {
                    let id = self
                        .writer
                        .add_schema(name, enc, data().as_bytes())
                        .map_err(|e| anyhow!("adding schema {name}: {e}"))?;
                    self.schemas.insert(name.to_owned(), id);
                    id
                }
            },
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, encoding, &BTreeMap::new())
            .map_err(|e| anyhow!("adding channel {topic}: {e}"))?;
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    /// Writes one message: logged at `log_ns`, published at `stamp_ns`.
    fn put(&mut self, channel_id: u16, log_ns: u64, stamp_ns: u64, data: &[u8]) -> anyhow::Result<()> {
        self.seq = self.seq.wrapping_add(1);
        self.messages += 1;
        self.chunk_started.get_or_insert_with(Instant::now);
        let header = MessageHeader { channel_id, sequence: self.seq, log_time: log_ns, publish_time: stamp_ns };
        self.writer.write_to_known_channel(&header, data).map_err(|e| anyhow!("writing {}: {e}", self.path.display()))
    }

    fn write_now(&mut self, sample: &Sample) -> anyhow::Result<()> {
        let (key, payload) = (sample.key.as_str(), sample.payload.as_slice());
        let Some(m) = sample.message() else {
            let raw = self.channel(&format!("{RAW_PREFIX}{key}"), "postcard", None)?;
            return self.put(raw, sample.received_ns, sample.received_ns, payload);
        };
        let d = json_of(m);
        // Log time: simulated time in lockstep (the run's own timeline), else the
        // recorder's receive time (one clock, in arrival order).
        let log_ns = match m.header().clock {
            proto::ClockKind::Monotonic if sample.received_ns > 0 => sample.received_ns,
            _ => d.stamp_ns,
        };
        let json = self.channel(key, "json", Some((&format!("rig.{}", d.type_name), "jsonschema", &d.schema)))?;
        self.put(json, log_ns, d.stamp_ns, &d.json)?;
        let raw = self.channel(
            &format!("{RAW_PREFIX}{key}"),
            "postcard",
            Some((&format!("rig.{}.postcard", d.type_name), "", &String::new)),
        )?;
        self.put(raw, log_ns, d.stamp_ns, payload)?;
        if let Some(p) = d.pose {
            let topic = format!("{key}/pose");
            let ch =
                self.channel(&topic, "json", Some(("foxglove.PoseInFrame", "jsonschema", &|| POSE_SCHEMA.to_owned())))?;
            self.put(ch, log_ns, d.stamp_ns, &pose_json(d.stamp_ns, &p))?;
        }
        Ok(())
    }
}

/// What [`recover`] found in a cut recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recovered {
    pub messages: u64,
    pub metadata: u64,
    /// The file ended inside a record (cut by a kill), not at its end magic.
    pub was_cut: bool,
}

/// Rewrites the recording `cut` (a file whose writer was killed: no summary section,
/// maybe a half-written last chunk) as the complete file `out`: every message and
/// metadata record up to the last whole chunk, with summary and index.
pub fn recover(cut: &Path, out: &Path) -> anyhow::Result<Recovered> {
    use mcap::read::{LinearReader, MessageStream, Options};
    let bytes = std::fs::read(cut).with_context(|| format!("reading {}", cut.display()))?;
    let lenient = Options::IgnoreEndMagic.into();
    let mut metadata = Vec::new();
    let mut was_cut = false;
    for record in LinearReader::new_with_options(&bytes, lenient).map_err(|e| anyhow!("{}: {e}", cut.display()))? {
        match record {
            Ok(mcap::records::Record::Metadata(m)) => metadata.push(m),
            Ok(_) => {}
            Err(_) => {
                was_cut = true;
                break;
            }
        }
    }
    let file = File::create(out).with_context(|| format!("creating {}", out.display()))?;
    let mut writer = mcap::WriteOptions::new()
        .profile("rig")
        .create(BufWriter::new(file))
        .map_err(|e| anyhow!("starting {}: {e}", out.display()))?;
    for m in &metadata {
        writer.write_metadata(m).map_err(|e| anyhow!("writing metadata: {e}"))?;
    }
    let mut messages = 0;
    for m in MessageStream::new_with_options(&bytes, lenient).map_err(|e| anyhow!("{}: {e}", cut.display()))? {
        let Ok(m) = m else { break };
        writer.write(&m).map_err(|e| anyhow!("writing {}: {e}", out.display()))?;
        messages += 1;
    }
    writer.finish().map_err(|e| anyhow!("finishing {}: {e}", out.display()))?;
    Ok(Recovered { messages, metadata: metadata.len() as u64, was_cut })
}
