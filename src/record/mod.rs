//! Recording a run: the one ingest path ([`sample`], each message decoded once for the
//! trace recorder and this MCAP writer), the Foxglove live view it feeds ([`live`]), and
//! floats as text for the `nonfinite` channels ([`float_text`]).
//!
//! Every run as MCAP, readable by Foxglove without a plugin and replayable bit for bit.
//!
//! - Each key of the rig's key space is a JSON channel (message encoding `json`, schema
//!   encoding `jsonschema`, generated from the wire types: fields in wire order, all
//!   `required`).
//! - For the 3D panel: robot and reference poses as `foxglove.PoseInFrame`
//!   (`<key>/pose`), their paths as `foxglove.PosesInFrame` (`<key>/path`) and the
//!   transforms world → base_link and world → reference as `foxglove.FrameTransform`
//!   (`rig/v3/<robot>/tf`).
//! - The nodes' log lines as `foxglove.Log` (`log/<node>`).
//! - Payloads that are no message of their key: `<key>/undecodable` (`rig.Undecodable`).
//!
//! The foxglove schemas are Foxglove's own files (assets/foxglove-schemas). Every
//! channel's encoding is one of MCAP's well-known ones. The exact payload bytes, which
//! replay needs (JSON cannot hold a NaN), are kept in attachments named
//! [`WIRE_ATTACHMENT`], which viewers ignore: one after each chunk, holding the samples
//! of that chunk as [`WireRecord`]s in arrival order. Publish times are the messages'
//! header stamps; log times the recorder's receive time (CLOCK_MONOTONIC), or in
//! lockstep the simulated stamp.

pub mod float_text;
pub mod live;
pub mod sample;

use crate::record::sample::Sample;
use anyhow::{anyhow, Context};
use mcap::records::{MessageHeader, Metadata};
use proto::keys::parse_key;
use proto::{AnyMessage, Message};
use rig_node::wall_ns;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Name of the metadata record describing the run (scenario text, controller kind…).
pub const RUN_METADATA: &str = "rig.run";
/// Name of the attachments holding the exact payload bytes ([`WireRecord`]s).
pub const WIRE_ATTACHMENT: &str = "rig.wire";
/// Their media type: postcard [`WireRecord`]s, one after another.
pub const WIRE_MEDIA_TYPE: &str = "application/x-rig-wire-records";

/// The MCAP writer's options for every file the rig writes: its profile, and chunks
/// compressed (zstd) in the writing thread itself. The mcap crate's default starts one
/// zstd worker thread per physical core (with some 40 MB of buffers reserved, little of
/// it touched): beside a real-time run those would compress each chunk on the cores
/// the control path runs on; one thread that also writes the file keeps up with
/// what a 1 kHz run writes (about 1 MB a second).
fn mcap_options() -> mcap::WriteOptions {
    mcap::WriteOptions::new().profile("rig").compression_threads(0)
}

/// One sample as it came off the wire, in a [`WIRE_ATTACHMENT`]: postcard, the
/// records back to back (a `String` and a `Vec<u8>` are a varint length, then bytes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WireRecord {
    pub key: String,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub payload: Vec<u8>,
}

/// Foxglove's published JSON Schemas of the messages written here (kept in the repo;
/// assets/foxglove-schemas/README.md names their source).
pub mod foxglove_schema {
    pub const POSE_IN_FRAME: &str = include_str!("../../assets/foxglove-schemas/PoseInFrame.json");
    pub const POSES_IN_FRAME: &str = include_str!("../../assets/foxglove-schemas/PosesInFrame.json");
    pub const FRAME_TRANSFORM: &str = include_str!("../../assets/foxglove-schemas/FrameTransform.json");
    pub const LOG: &str = include_str!("../../assets/foxglove-schemas/Log.json");
}

/// The frames of the 3D view.
pub const WORLD_FRAME: &str = "world";
pub const ROBOT_FRAME: &str = "base_link";
pub const REFERENCE_FRAME: &str = "reference";

/// A path gets a point every this much of its stamps, and is published this often,
/// holding at most [`PATH_MAX_POSES`] (the latest).
const PATH_SPACING_NS: u64 = 10_000_000;
const PATH_EVERY_NS: u64 = 100_000_000;
pub const PATH_MAX_POSES: usize = 2000;

/// A sample's message as the JSON channels write it.
struct Json {
    type_name: &'static str,
    schema: fn() -> String,
    json: Vec<u8>,
    /// The message holds a NaN or an infinity: it goes to `<key>/nonfinite` instead,
    /// with every float as text ([`crate::record::float_text`]), as `nonfinite_json`.
    nonfinite_json: Option<Vec<u8>>,
    nonfinite_schema: fn() -> String,
    stamp_ns: u64,
    /// A pose to show in the 3D panel, and its frame.
    pose: Option<(proto::Pose, &'static str)>,
}

/// The JSON Schema of a wire type: draft 7, inlined, fields in wire order.
pub fn schema_of<M: JsonSchema>() -> String {
    let generator = schemars::generate::SchemaSettings::draft07().with(|s| s.inline_subschemas = true).into_generator();
    serde_json::to_string(&generator.into_root_schema_for::<M>()).expect("a schema serialises")
}

/// The JSON Schema of a wire type's `<key>/nonfinite` form: floats as text.
pub fn nonfinite_schema_of<M: JsonSchema>() -> String {
    let mut schema: serde_json::Value = serde_json::from_str(&schema_of::<M>()).expect("a schema is JSON");
    crate::record::float_text::schema(&mut schema);
    serde_json::to_string(&schema).expect("a schema serialises")
}

/// The topic of the messages of `key` that hold a non-finite float.
pub fn nonfinite_topic(key: &str) -> String {
    format!("{key}/nonfinite")
}

fn typed<M: Message + Serialize + JsonSchema>(m: &M, pose: Option<(proto::Pose, &'static str)>) -> Json {
    let json = serde_json::to_vec(m).expect("messages serialise to JSON");
    // serde_json writes a non-finite float as null, and the messages have no other
    // null (no options, no units): a cheap test on the common path.
    let nonfinite_json = json.windows(4).any(|w| w == b"null").then(|| {
        let v = crate::record::float_text::to_value(m).expect("messages serialise");
        serde_json::to_vec(&v).expect("JSON serialises")
    });
    let pose = pose.filter(|(p, _)| p.x_m.is_finite() && p.y_m.is_finite() && p.theta_rad.is_finite());
    Json {
        type_name: M::NAME,
        schema: schema_of::<M>,
        json,
        nonfinite_json,
        nonfinite_schema: nonfinite_schema_of::<M>,
        stamp_ns: m.header().stamp_ns,
        pose,
    }
}

fn json_of(m: &AnyMessage) -> Json {
    match m {
        AnyMessage::State(m) => typed(m, Some((m.pose, ROBOT_FRAME))),
        AnyMessage::WheelCmd(m) | AnyMessage::TeleopCmd(m) => typed(m, None),
        AnyMessage::Reference(m) => typed(m, Some((m.pose, REFERENCE_FRAME))),
        AnyMessage::ControllerTelemetry(m) => typed(m, None),
        AnyMessage::SimStatus(m) => typed(m, None),
        AnyMessage::SimControl(m) => typed(m, None),
        AnyMessage::DriveStatus(m) => typed(m, None),
        AnyMessage::EStop(m) | AnyMessage::EStopRelease(m) | AnyMessage::OperatorHeartbeat(m) => typed(m, None),
        AnyMessage::LoopDelay(m) => typed(m, None),
        AnyMessage::BusStatus(m) => typed(m, None),
    }
}

/// The schema name and JSON Schema of a topic's messages (as [`json_of`] gives them
/// for a message), and whether they carry a pose.
fn topic_schema(topic: proto::keys::Topic) -> (&'static str, String, bool) {
    use proto::keys::Topic;
    fn of<M: Message + JsonSchema>(pose: bool) -> (&'static str, String, bool) {
        (M::NAME, schema_of::<M>(), pose)
    }
    match topic {
        Topic::State => of::<proto::RobotState>(true),
        Topic::WheelCmd | Topic::TeleopCmd => of::<proto::WheelCommand>(false),
        Topic::Reference => of::<proto::Reference>(true),
        Topic::ControllerTelemetry => of::<proto::ControllerTelemetry>(false),
        Topic::SimStatus => of::<proto::SimStatus>(false),
        Topic::SimControl => of::<proto::SimControl>(false),
        Topic::DriveStatus => of::<proto::DriveStatus>(false),
        Topic::EStop | Topic::EStopRelease | Topic::OperatorHeartbeat => of::<proto::EStop>(false),
        Topic::LoopDelay => of::<proto::LoopDelay>(false),
        Topic::BusStatus => of::<proto::BusStatus>(false),
    }
}

/// The channels a recording of `keys` writes whenever their messages come: each
/// topic's JSON channel, the pose, path and transform of states and references, and
/// `log/<node>` of each of `nodes`. Not the channels of anomalies (`…/undecodable`,
/// `…/nonfinite`). The live view makes these before its first client connects
/// ([`live::ChannelSpec`]).
pub fn run_channels(keys: &proto::keys::Keys, nodes: &[&str]) -> Vec<live::ChannelSpec> {
    let foxglove = |topic: String, name: &str, schema: &str| live::ChannelSpec {
        topic,
        encoding: "json",
        schema: Some((format!("foxglove.{name}"), "jsonschema", schema.as_bytes().to_vec())),
    };
    let mut out = Vec::new();
    for topic in proto::keys::Topic::ALL {
        let key = keys.key(topic);
        let (name, schema, pose) = topic_schema(topic);
        out.push(live::ChannelSpec {
            topic: key.clone(),
            encoding: "json",
            schema: Some((format!("rig.{name}"), "jsonschema", schema.into_bytes())),
        });
        if pose {
            out.push(foxglove(format!("{key}/pose"), "PoseInFrame", foxglove_schema::POSE_IN_FRAME));
            out.push(foxglove(format!("{key}/path"), "PosesInFrame", foxglove_schema::POSES_IN_FRAME));
        }
    }
    let tf = format!("{}/tf", keys.all().trim_end_matches("/**"));
    out.push(foxglove(tf, "FrameTransform", foxglove_schema::FRAME_TRANSFORM));
    for node in nodes {
        out.push(foxglove(format!("log/{node}"), "Log", foxglove_schema::LOG));
    }
    out
}

fn stamp(ns: u64) -> serde_json::Value {
    serde_json::json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

/// A planar pose as a Foxglove pose (position, quaternion about z).
fn foxglove_pose(p: &proto::Pose) -> serde_json::Value {
    let (s, c) = (p.theta_rad / 2.0).sin_cos();
    serde_json::json!({
        "position": { "x": p.x_m, "y": p.y_m, "z": 0.0 },
        "orientation": { "x": 0.0, "y": 0.0, "z": s, "w": c },
    })
}

fn pose_json(stamp_ns: u64, p: &proto::Pose) -> Vec<u8> {
    let v = serde_json::json!({ "timestamp": stamp(stamp_ns), "frame_id": WORLD_FRAME, "pose": foxglove_pose(p) });
    serde_json::to_vec(&v).expect("JSON serialises")
}

fn transform_json(stamp_ns: u64, child: &str, p: &proto::Pose) -> Vec<u8> {
    let pose = foxglove_pose(p);
    let v = serde_json::json!({
        "timestamp": stamp(stamp_ns),
        "parent_frame_id": WORLD_FRAME,
        "child_frame_id": child,
        "translation": pose["position"],
        "rotation": pose["orientation"],
    });
    serde_json::to_vec(&v).expect("JSON serialises")
}

/// A pose track's path: a point every [`PATH_SPACING_NS`], the last [`PATH_MAX_POSES`].
#[derive(Default)]
struct Path2d {
    poses: VecDeque<proto::Pose>,
    last_point_ns: Option<u64>,
    last_sent_ns: Option<u64>,
}

impl Path2d {
    /// Adds a pose; the path's PosesInFrame when one is due.
    fn add(&mut self, stamp_ns: u64, p: &proto::Pose) -> Option<Vec<u8>> {
        if self.last_point_ns.is_none_or(|t| stamp_ns >= t + PATH_SPACING_NS || stamp_ns < t) {
            self.poses.push_back(*p);
            if self.poses.len() > PATH_MAX_POSES {
                self.poses.pop_front();
            }
            self.last_point_ns = Some(stamp_ns);
        }
        if self.last_sent_ns.is_some_and(|t| stamp_ns < t + PATH_EVERY_NS && stamp_ns >= t) {
            return None;
        }
        self.last_sent_ns = Some(stamp_ns);
        let poses: Vec<_> = self.poses.iter().map(foxglove_pose).collect();
        let v = serde_json::json!({ "timestamp": stamp(stamp_ns), "frame_id": WORLD_FRAME, "poses": poses });
        Some(serde_json::to_vec(&v).expect("JSON serialises"))
    }
}

/// What the `<key>/undecodable` channels say about a payload.
#[derive(Serialize, JsonSchema)]
struct Undecodable {
    /// Why it is no message of its key.
    error: String,
    length: u64,
    /// Its bytes, in hex.
    hex: String,
}

/// A message of the recording is at most this large; a larger payload is dropped
/// and counted (the rig's largest message, a loop delay, is a few KiB).
pub const MAX_RECORDED_PAYLOAD: usize = 64 * 1024;
/// Undecodable payloads recorded per key; further ones are only counted.
pub const MAX_UNDECODABLE_PER_KEY: u64 = 1000;
/// Samples queued for the writer thread (about 1 s of a 1 kHz run's); a full queue
/// makes the recorder wait, and the observer's queue holds what comes meanwhile. The
/// queue's slots are allocated and touched when it is made: a larger one is resident
/// memory for the whole run.
const QUEUE_SAMPLES: usize = 1 << 12;
/// A chunk is closed and written out when it is this old (or [`CHUNK_BYTES`] large):
/// a recording cut by a kill loses at most this much.
pub const CHUNK_AGE: Duration = Duration::from_millis(500);
const CHUNK_BYTES: u64 = 1 << 20;

/// Samples held back until the first robot state (see `Writer::write_now`); more are
/// written at their receive times.
const MAX_PENDING: usize = 10_000;

/// What a finished recording holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Recorded {
    pub messages: u64,
    /// Samples not recorded: payloads over [`MAX_RECORDED_PAYLOAD`], undecodable
    /// payloads of a key past [`MAX_UNDECODABLE_PER_KEY`].
    pub dropped: u64,
}

/// What the writer thread is handed.
enum Item {
    Sample(Box<Sample>),
    /// A node's log text (lines of its tracing output).
    Log {
        node: String,
        text: String,
    },
    /// A node's log file, to follow as it grows.
    Follow {
        node: String,
        path: PathBuf,
    },
}

/// A log file being followed: what was read of it, and an unfinished last line.
struct Followed {
    node: String,
    path: PathBuf,
    offset: u64,
    partial: String,
}

/// Followed log files are read this often.
const LOG_POLL: Duration = Duration::from_millis(100);

/// Writes an MCAP file as samples come, in a thread of its own: chunks of at most
/// [`CHUNK_BYTES`] are closed at least every [`CHUNK_AGE`], so what is on disk is a
/// readable file up to the last chunk whatever kills the rig (`rig recover` then
/// writes its summary section). Memory stays bounded: a bounded queue, capped
/// payloads, capped paths.
pub struct McapSink {
    path: PathBuf,
    tx: Option<std::sync::mpsc::SyncSender<Item>>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<u64>>>,
    dropped: u64,
    undecodable: HashMap<String, u64>,
}

impl McapSink {
    pub fn create(path: &Path, metadata: BTreeMap<String, String>) -> anyhow::Result<Self> {
        Self::create_with_live(path, metadata, None)
    }

    /// As [`McapSink::create`], also serving every channel and message on `live`.
    pub fn create_with_live(
        path: &Path,
        metadata: BTreeMap<String, String>,
        live: Option<&crate::record::live::LiveView>,
    ) -> anyhow::Result<Self> {
        let mut writer = Writer::create(path, metadata)?;
        writer.live = live.map(crate::record::live::LiveView::channels);
        let (tx, rx) = std::sync::mpsc::sync_channel::<Item>(QUEUE_SAMPLES);
        let thread = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || {
                loop {
                    match rx.recv_timeout(LOG_POLL) {
                        Ok(Item::Sample(sample)) => writer.write_now(*sample)?,
                        Ok(Item::Log { node, text }) => writer.write_log(&node, &text)?,
                        Ok(Item::Follow { node, path }) => {
                            writer.followed.push(Followed { node, path, offset: 0, partial: String::new() })
                        }
                        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
                    }
                    writer.poll_logs(false)?;
                    writer.flush_if_old()?;
                }
                writer.poll_logs(true)?;
                writer.finish()
            })
            .context("starting the MCAP writer")?;
        Ok(Self { path: path.to_owned(), tx: Some(tx), thread: Some(thread), dropped: 0, undecodable: HashMap::new() })
    }

    /// Records one sample: its JSON form and its exact bytes, for poses the 3D
    /// panel's messages. Samples that are no message are kept as `<key>/undecodable`,
    /// up to [`MAX_UNDECODABLE_PER_KEY`] per key.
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
        self.send(Item::Sample(Box::new(sample)))
    }

    /// Records a node's log (the text of its tracing output on stderr) as
    /// `foxglove.Log` messages on `log/<node>`, placed on the run's timeline by their
    /// wall-clock stamps.
    pub fn write_log(&mut self, node: &str, text: String) -> anyhow::Result<()> {
        self.send(Item::Log { node: node.to_owned(), text })
    }

    /// Follows a node's log file (it need not exist yet) as it grows, writing its
    /// lines as [`McapSink::write_log`] does, within [`LOG_POLL`] of their writing;
    /// what is left is read when the sink finishes.
    pub fn follow_log(&mut self, node: &str, path: &Path) -> anyhow::Result<()> {
        self.send(Item::Follow { node: node.to_owned(), path: path.to_owned() })
    }

    fn send(&mut self, item: Item) -> anyhow::Result<()> {
        let tx = self.tx.as_ref().expect("the sender lives until finish");
        if tx.send(item).is_err() {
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
            tracing::warn!(count = undecodable, "recorded undecodable payloads");
        }
        if self.dropped > 0 {
            tracing::warn!(count = self.dropped, "samples not recorded (oversized, or junk past the per-key cap)");
        }
        Ok(Recorded { messages, dropped: self.dropped })
    }
}

/// Nanoseconds since the Unix epoch of a tracing line's stamp
/// (`2026-12-15T02:58:01.123456Z`), if it starts with one.
fn rfc3339_utc_ns(s: &str) -> Option<u64> {
    let b = s.as_bytes();
    if b.len() < 20 || b[4] != b'-' || b[7] != b'-' || b[10] != b'T' || b[13] != b':' || b[16] != b':' {
        return None;
    }
    let num = |r: std::ops::Range<usize>| s.get(r)?.parse::<i64>().ok();
    let (y, mo, d) = (num(0..4)?, num(5..7)?, num(8..10)?);
    let (h, mi, sec) = (num(11..13)?, num(14..16)?, num(17..19)?);
    let rest = &s[19..];
    let (frac, tail) = match rest.strip_prefix('.') {
        Some(r) => {
            let digits = r.bytes().take_while(u8::is_ascii_digit).count();
            (&r[..digits], &r[digits..])
        }
        None => ("", rest),
    };
    if tail != "Z" || frac.len() > 9 || !(1..=12).contains(&mo) || !(1..=31).contains(&d) {
        return None;
    }
    let nanos = if frac.is_empty() { 0 } else { frac.parse::<i64>().ok()? * 10i64.pow(9 - frac.len() as u32) };
    // Days from the civil date (H. Hinnant's algorithm).
    let (y, m) = if mo <= 2 { (y - 1, mo + 9) } else { (y, mo - 3) };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * m + 2) / 5 + d - 1;
    let days = era * 146_097 + yoe * 365 + yoe / 4 - yoe / 100 + doy - 719_468;
    let secs = days * 86_400 + h * 3600 + mi * 60 + sec;
    u64::try_from(secs).ok().map(|s| s * 1_000_000_000 + nanos as u64)
}

/// A tracing line (`<stamp> <LEVEL> <target>: <message>`) as (wall ns, Foxglove
/// level, message); a line in another form is a message of unknown level.
fn parse_log_line(line: &str) -> (Option<u64>, u8, &str) {
    let mut parts = line.trim_start().splitn(2, char::is_whitespace);
    let (first, rest) = (parts.next().unwrap_or(""), parts.next().unwrap_or("").trim_start());
    let Some(wall) = rfc3339_utc_ns(first) else { return (None, 0, line) };
    let mut parts = rest.splitn(2, char::is_whitespace);
    let (level, message) = (parts.next().unwrap_or(""), parts.next().unwrap_or("").trim_start());
    // foxglove.LogLevel: 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR (TRACE shown as DEBUG).
    let level = match level {
        "TRACE" | "DEBUG" => 1,
        "INFO" => 2,
        "WARN" => 3,
        "ERROR" => 4,
        _ => return (Some(wall), 0, rest),
    };
    (Some(wall), level, message)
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
    /// The [`WireRecord`]s of the samples since the last [`WIRE_ATTACHMENT`].
    wire: Vec<u8>,
    wire_first_log_ns: Option<u64>,
    paths: HashMap<String, Path2d>,
    /// Where log lines go on the recording's timeline.
    timeline: Timeline,
    /// The clock of the first robot state: the recording's timeline.
    timeline_clock: Option<proto::ClockKind>,
    /// Samples on the host clock that came before the first robot state, with the
    /// wall time they were handed over.
    pending: Vec<(Sample, u64)>,
    /// The live view's copies of the channels, with `--live`.
    live: Option<crate::record::live::LiveChannels>,
    followed: Vec<Followed>,
    logs_polled: Option<Instant>,
    /// Log lines that came before the first robot state.
    pending_logs: Vec<LogLine>,
}

/// (wall ns, log ns) pairs of the robot states as they were written, one every
/// [`Timeline::SPACING_NS`] of wall time: a log line said at wall time w goes at
/// the log time the run was at then (in lockstep, the simulated time).
#[derive(Default)]
struct Timeline {
    pairs: Vec<(u64, u64)>,
}

impl Timeline {
    const SPACING_NS: u64 = 10_000_000;

    fn note(&mut self, wall_ns: u64, log_ns: u64) {
        if self.pairs.last().is_none_or(|&(w, _)| wall_ns >= w + Self::SPACING_NS) {
            self.pairs.push((wall_ns, log_ns));
        }
    }

    /// The log time of wall time `w`: the last pair at or before it plus the wall
    /// time since, but not past the next pair's log time.
    fn log_ns(&self, w: u64) -> u64 {
        let i = self.pairs.partition_point(|&(wall, _)| wall <= w);
        match i {
            0 => self.pairs.first().map_or(0, |&(wall, log)| log.saturating_sub(wall - w)),
            i => {
                let (wall, log) = self.pairs[i - 1];
                let t = log + (w - wall);
                self.pairs.get(i).map_or(t, |&(_, next)| t.min(next.max(log)))
            }
        }
    }
}

impl Writer {
    fn create(path: &Path, metadata: BTreeMap<String, String>) -> anyhow::Result<Self> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut writer = mcap_options()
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
            wire: Vec::new(),
            wire_first_log_ns: None,
            paths: HashMap::new(),
            timeline: Timeline::default(),
            timeline_clock: None,
            pending: Vec::new(),
            live: None,
            followed: Vec::new(),
            logs_polled: None,
            pending_logs: Vec::new(),
        })
    }

    /// Closes the chunk being filled and writes it out, with the wire bytes of its
    /// samples, once it is [`CHUNK_AGE`] old (or the wire bytes [`CHUNK_BYTES`] large).
    fn flush_if_old(&mut self) -> anyhow::Result<()> {
        if self.chunk_started.is_some_and(|t| t.elapsed() >= CHUNK_AGE) || self.wire.len() as u64 >= CHUNK_BYTES {
            self.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> anyhow::Result<()> {
        self.writer.flush().map_err(|e| anyhow!("writing {}: {e}", self.path.display()))?;
        self.chunk_started = None;
        if let Some(log_time) = self.wire_first_log_ns.take() {
            let attachment = mcap::Attachment {
                log_time,
                create_time: log_time,
                name: WIRE_ATTACHMENT.to_owned(),
                media_type: WIRE_MEDIA_TYPE.to_owned(),
                data: std::borrow::Cow::Owned(std::mem::take(&mut self.wire)),
            };
            self.writer.attach(&attachment).map_err(|e| anyhow!("writing {}: {e}", self.path.display()))?;
            self.writer.flush().map_err(|e| anyhow!("writing {}: {e}", self.path.display()))?;
        }
        Ok(())
    }

    /// Finishes the file; the number of messages written.
    fn finish(mut self) -> anyhow::Result<u64> {
        self.write_pending()?;
        self.flush()?;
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
        if let Some(live) = &mut self.live {
            live.add(id, topic, encoding, schema.map(|(name, enc, data)| (name, enc, data().into_bytes())))?;
        }
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    /// A JSON channel of a foxglove schema (`foxglove.<name>`, Foxglove's own text).
    fn foxglove_channel(&mut self, topic: &str, name: &str, schema: &'static str) -> anyhow::Result<u16> {
        self.channel(topic, "json", Some((&format!("foxglove.{name}"), "jsonschema", &|| schema.to_owned())))
    }

    /// Writes one message: logged at `log_ns`, published at `stamp_ns`.
    fn put(&mut self, channel_id: u16, log_ns: u64, stamp_ns: u64, data: &[u8]) -> anyhow::Result<()> {
        self.seq = self.seq.wrapping_add(1);
        self.messages += 1;
        self.chunk_started.get_or_insert_with(Instant::now);
        let header = MessageHeader { channel_id, sequence: self.seq, log_time: log_ns, publish_time: stamp_ns };
        if let Some(live) = &self.live {
            live.log(channel_id, log_ns, data);
        }
        self.writer.write_to_known_channel(&header, data).map_err(|e| anyhow!("writing {}: {e}", self.path.display()))
    }

    /// Keeps a sample's exact bytes for the next [`WIRE_ATTACHMENT`].
    fn keep_wire(&mut self, key: &str, log_ns: u64, stamp_ns: u64, payload: &[u8]) {
        self.wire_first_log_ns.get_or_insert(log_ns);
        let record = WireRecord {
            key: key.to_owned(),
            log_time_ns: log_ns,
            publish_time_ns: stamp_ns,
            payload: payload.to_vec(),
        };
        // Serialising strings, integers and bytes into a Vec cannot fail.
        postcard::to_io(&record, &mut self.wire).expect("postcard serialisation into a Vec is infallible");
    }

    /// Writes a sample on the recording's timeline: the simulated time in lockstep,
    /// else the recorder's receive time (one clock, in arrival order). Until the first
    /// robot state says which it is, samples on the host clock wait; in lockstep they
    /// (and later ones on the host clock: rig's own messages, junk) are placed where
    /// the simulation was at their wall-clock time ([`Timeline`]).
    fn write_now(&mut self, sample: Sample) -> anyhow::Result<()> {
        let clock = sample.message().map(|m| m.header().clock);
        if let Some(AnyMessage::State(st)) = sample.message() {
            if self.timeline_clock.is_none() {
                self.timeline_clock = Some(st.header.clock);
                self.timeline.note(wall_ns(), self.log_time(&sample, clock));
                for (s, wall) in std::mem::take(&mut self.pending) {
                    let log_ns = match st.header.clock {
                        proto::ClockKind::Sim => self.timeline.log_ns(wall),
                        proto::ClockKind::Monotonic => s.received_ns,
                    };
                    self.write_at(&s, log_ns)?;
                }
                self.write_pending_logs()?;
            }
        }
        if self.timeline_clock.is_none() && clock != Some(proto::ClockKind::Sim) {
            self.pending.push((sample, wall_ns()));
            if self.pending.len() >= MAX_PENDING {
                self.write_pending()?;
            }
            return Ok(());
        }
        let log_ns = self.log_time(&sample, clock);
        self.write_at(&sample, log_ns)
    }

    /// A sample's log time once the timeline's clock is known (see [`Self::write_now`]).
    fn log_time(&self, sample: &Sample, clock: Option<proto::ClockKind>) -> u64 {
        let stamp = sample.message().map_or(0, |m| m.header().stamp_ns);
        match (clock, self.timeline_clock) {
            (Some(proto::ClockKind::Sim), _) => stamp,
            (_, Some(proto::ClockKind::Sim)) => self.timeline.log_ns(wall_ns()),
            _ if sample.received_ns > 0 => sample.received_ns,
            _ => stamp,
        }
    }

    /// Writes any samples still waiting for a robot state, at their receive times.
    fn write_pending(&mut self) -> anyhow::Result<()> {
        for (s, _) in std::mem::take(&mut self.pending) {
            let log_ns = if s.received_ns > 0 { s.received_ns } else { s.message().map_or(0, |m| m.header().stamp_ns) };
            self.write_at(&s, log_ns)?;
        }
        self.write_pending_logs()
    }

    fn write_pending_logs(&mut self) -> anyhow::Result<()> {
        for line in std::mem::take(&mut self.pending_logs) {
            self.put_log(&line)?;
        }
        Ok(())
    }

    fn write_at(&mut self, sample: &Sample, log_ns: u64) -> anyhow::Result<()> {
        let (key, payload) = (sample.key.as_str(), sample.payload.as_slice());
        let Some(m) = sample.message() else {
            self.keep_wire(key, log_ns, log_ns, payload);
            let error = match &sample.decoded {
                crate::record::sample::Decoded::Malformed(e) => e.to_string(),
                _ => format!("{key} is no data key of protocol v{}", proto::PROTOCOL_MAJOR),
            };
            let hex = payload.iter().map(|b| format!("{b:02x}")).collect();
            let body = serde_json::to_vec(&Undecodable { error, length: payload.len() as u64, hex })?;
            let schema = || schema_of::<Undecodable>();
            let ch =
                self.channel(&format!("{key}/undecodable"), "json", Some(("rig.Undecodable", "jsonschema", &schema)))?;
            return self.put(ch, log_ns, log_ns, &body);
        };
        let d = json_of(m);
        self.keep_wire(key, log_ns, d.stamp_ns, payload);
        if matches!(m, AnyMessage::State(_)) {
            self.timeline.note(wall_ns(), log_ns);
        }
        match &d.nonfinite_json {
            None => {
                let json =
                    self.channel(key, "json", Some((&format!("rig.{}", d.type_name), "jsonschema", &d.schema)))?;
                self.put(json, log_ns, d.stamp_ns, &d.json)?;
            }
            Some(text) => {
                let name = format!("rig.{}.nonfinite", d.type_name);
                let ch =
                    self.channel(&nonfinite_topic(key), "json", Some((&name, "jsonschema", &d.nonfinite_schema)))?;
                self.put(ch, log_ns, d.stamp_ns, text)?;
            }
        }
        if let Some((p, frame)) = d.pose {
            let ch = self.foxglove_channel(&format!("{key}/pose"), "PoseInFrame", foxglove_schema::POSE_IN_FRAME)?;
            self.put(ch, log_ns, d.stamp_ns, &pose_json(d.stamp_ns, &p))?;
            let robot_keys = parse_key(key).and_then(|k| proto::keys::Keys::new(k.robot).ok());
            if let Some(keys) = robot_keys {
                let tf = format!("{}/tf", keys.all().trim_end_matches("/**"));
                let ch = self.foxglove_channel(&tf, "FrameTransform", foxglove_schema::FRAME_TRANSFORM)?;
                self.put(ch, log_ns, d.stamp_ns, &transform_json(d.stamp_ns, frame, &p))?;
            }
            let path = self.paths.entry(key.to_owned()).or_default().add(d.stamp_ns, &p);
            if let Some(path) = path {
                let ch =
                    self.foxglove_channel(&format!("{key}/path"), "PosesInFrame", foxglove_schema::POSES_IN_FRAME)?;
                self.put(ch, log_ns, d.stamp_ns, &path)?;
            }
        }
        Ok(())
    }

    /// Writes the lines added to the followed log files since the last poll (at most
    /// every [`LOG_POLL`]; at the `end`, now, with an unfinished last line too).
    fn poll_logs(&mut self, end: bool) -> anyhow::Result<()> {
        if !end && self.logs_polled.is_some_and(|t| t.elapsed() < LOG_POLL) {
            return Ok(());
        }
        self.logs_polled = Some(Instant::now());
        let mut lines = Vec::new();
        for f in &mut self.followed {
            use std::io::{Read, Seek};
            let Ok(mut file) = File::open(&f.path) else { continue };
            let len = file.metadata().map_or(0, |m| m.len());
            if len < f.offset {
                // Made anew (a node started again): read it from its start.
                (f.offset, f.partial) = (0, String::new());
            }
            let mut added = Vec::new();
            file.seek(std::io::SeekFrom::Start(f.offset))?;
            file.take(len - f.offset).read_to_end(&mut added)?;
            f.offset += added.len() as u64;
            f.partial.push_str(&String::from_utf8_lossy(&added));
            let complete = match (end, f.partial.rfind('\n')) {
                (true, _) => std::mem::take(&mut f.partial),
                (false, Some(i)) => f.partial.drain(..=i).collect(),
                (false, None) => continue,
            };
            lines.push((f.node.clone(), complete));
        }
        for (node, text) in lines {
            self.write_log(&node, &text)?;
        }
        Ok(())
    }

    /// A node's log lines as `foxglove.Log` on `log/<node>`. A line's log time is its
    /// wall-clock stamp moved onto the recording's timeline ([`Timeline`]); a line
    /// without a stamp takes the previous line's.
    fn write_log(&mut self, node: &str, text: &str) -> anyhow::Result<()> {
        let mut wall = wall_ns();
        for line in text.lines().filter(|l| !l.trim().is_empty()) {
            let (stamp, level, message) = parse_log_line(line);
            wall = stamp.unwrap_or(wall);
            let line = LogLine { node: node.to_owned(), wall_ns: wall, level, message: message.to_owned() };
            match self.timeline_clock {
                // Where a line goes is known once the first robot state has come.
                None if self.pending_logs.len() < MAX_PENDING => self.pending_logs.push(line),
                _ => self.put_log(&line)?,
            }
        }
        Ok(())
    }

    fn put_log(&mut self, line: &LogLine) -> anyhow::Result<()> {
        let ch = self.foxglove_channel(&format!("log/{}", line.node), "Log", foxglove_schema::LOG)?;
        let log_ns = self.timeline.log_ns(line.wall_ns);
        let v = serde_json::json!({
            "timestamp": stamp(log_ns),
            "level": line.level,
            "message": line.message,
            "name": line.node,
            "file": "",
            "line": 0,
        });
        self.put(ch, log_ns, log_ns, &serde_json::to_vec(&v)?)
    }
}

/// A node's log line, parsed.
struct LogLine {
    node: String,
    wall_ns: u64,
    /// foxglove.LogLevel.
    level: u8,
    message: String,
}

/// The samples of a recording as they came off the wire, in arrival order: decoded
/// again from the exact bytes its [`WIRE_ATTACHMENT`]s kept, `received_ns` set to
/// each one's log time. Reads a cut recording too, up to its last whole attachment.
pub fn wire_samples(file: &Path) -> anyhow::Result<Vec<Sample>> {
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    wire_samples_of(file, &bytes)
}

/// [`wire_samples`] of a recording already read into memory.
pub fn wire_samples_of(file: &Path, bytes: &[u8]) -> anyhow::Result<Vec<Sample>> {
    use mcap::read::{LinearReader, Options};
    let lenient = Options::IgnoreEndMagic.into();
    let mut out = Vec::new();
    for record in LinearReader::new_with_options(bytes, lenient).map_err(|e| anyhow!("{}: {e}", file.display()))? {
        let Ok(record) = record else { break };
        let mcap::records::Record::Attachment { header, data, .. } = record else { continue };
        if header.name != WIRE_ATTACHMENT {
            continue;
        }
        let mut rest: &[u8] = &data;
        while !rest.is_empty() {
            let (r, tail) = postcard::take_from_bytes::<WireRecord>(rest)
                .map_err(|e| anyhow!("{}: a {WIRE_ATTACHMENT} attachment is malformed: {e}", file.display()))?;
            rest = tail;
            let mut sample = Sample::from_wire(&r.key, r.payload);
            sample.received_ns = r.log_time_ns;
            out.push(sample);
        }
    }
    Ok(out)
}

/// What [`recover`] found in a cut recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recovered {
    pub messages: u64,
    pub metadata: u64,
    pub attachments: u64,
    /// The file ended inside a record (cut by a kill), not at its end magic.
    pub was_cut: bool,
}

/// Rewrites the recording `cut` (a file whose writer was killed: no summary section,
/// maybe a half-written last chunk) as the complete file `out`: every message,
/// metadata record and attachment up to the last whole chunk, with summary and index.
pub fn recover(cut: &Path, out: &Path) -> anyhow::Result<Recovered> {
    let bytes = std::fs::read(cut).with_context(|| format!("reading {}", cut.display()))?;
    recover_bytes(cut, &bytes, out)
}

/// What a file is to `rig recover`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum McapState {
    /// It does not start with the MCAP magic: no recording.
    NotMcap,
    /// Its summary section and closing magic are there: nothing to recover.
    Complete,
    /// An MCAP file that ends early (its writer was killed).
    Cut,
}

/// Tells whether `bytes` are no MCAP file, a complete one, or a cut one.
pub fn mcap_state(bytes: &[u8]) -> McapState {
    if !bytes.starts_with(mcap::MAGIC) {
        McapState::NotMcap
    } else if bytes.len() >= 2 * mcap::MAGIC.len()
        && bytes.ends_with(mcap::MAGIC)
        && matches!(mcap::read::Summary::read(bytes), Ok(Some(_)))
    {
        McapState::Complete
    } else {
        McapState::Cut
    }
}

/// [`recover`] of the bytes of `cut`, already read.
pub fn recover_bytes(cut: &Path, bytes: &[u8], out: &Path) -> anyhow::Result<Recovered> {
    use mcap::read::{LinearReader, MessageStream, Options};
    if mcap_state(bytes) == McapState::NotMcap {
        anyhow::bail!("{} is not an MCAP file (it does not start with the MCAP magic)", cut.display());
    }
    let lenient = Options::IgnoreEndMagic.into();
    let mut metadata = Vec::new();
    let mut attachments = Vec::new();
    let mut was_cut = false;
    for record in LinearReader::new_with_options(bytes, lenient).map_err(|e| anyhow!("{}: {e}", cut.display()))? {
        match record {
            Ok(mcap::records::Record::Metadata(m)) => metadata.push(m),
            Ok(mcap::records::Record::Attachment { header, data, .. }) => attachments.push(mcap::Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name: header.name,
                media_type: header.media_type,
                data: std::borrow::Cow::Owned(data.into_owned()),
            }),
            Ok(_) => {}
            Err(_) => {
                was_cut = true;
                break;
            }
        }
    }
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(out)
        .with_context(|| format!("creating {}", out.display()))?;
    let mut writer =
        mcap_options().create(BufWriter::new(file)).map_err(|e| anyhow!("starting {}: {e}", out.display()))?;
    for m in &metadata {
        writer.write_metadata(m).map_err(|e| anyhow!("writing metadata: {e}"))?;
    }
    let mut messages = 0;
    for m in MessageStream::new_with_options(bytes, lenient).map_err(|e| anyhow!("{}: {e}", cut.display()))? {
        let Ok(m) = m else { break };
        writer.write(&m).map_err(|e| anyhow!("writing {}: {e}", out.display()))?;
        messages += 1;
    }
    for a in &attachments {
        writer.attach(a).map_err(|e| anyhow!("writing {}: {e}", out.display()))?;
    }
    writer.finish().map_err(|e| anyhow!("finishing {}: {e}", out.display()))?;
    Ok(Recovered { messages, metadata: metadata.len() as u64, attachments: attachments.len() as u64, was_cut })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The exact bytes of a message type's golden payload (proto/tests/golden).
    fn golden(name: &str) -> Vec<u8> {
        let path = format!("{}/proto/tests/golden/{name}.json", env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let hex = v["hex"].as_str().unwrap();
        (0..hex.len()).step_by(2).map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap()).collect()
    }

    #[tokio::test]
    async fn every_channel_a_run_writes_is_on_the_live_view_before_a_client_can_connect() {
        let keys = proto::keys::Keys::new("preset").unwrap();
        let args = live::LiveArgs {
            live: true,
            live_host: "127.0.0.1".into(),
            live_port: 0,
            live_wait_s: 0.0,
            live_linger_s: 0.0,
        };
        let view = live::LiveView::start(&args, &run_channels(&keys, &["controller"])).await.unwrap().unwrap();
        let dir = std::env::temp_dir().join(format!("rig-live-preset-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("run.mcap");
        let mut sink = McapSink::create_with_live(&file, BTreeMap::new(), Some(&view)).unwrap();
        for topic in proto::keys::Topic::ALL {
            let sample = Sample::received_at(&keys.key(topic), golden(topic.message_name()), 1);
            assert!(sample.message().is_some(), "{topic:?}: the golden payload does not decode");
            sink.write(sample).unwrap();
        }
        sink.write_log("controller", "2026-12-17T00:00:00Z  INFO controller: up\n".into()).unwrap();
        sink.finish().unwrap();
        let bytes = std::fs::read(&file).unwrap();
        let summary = mcap::read::Summary::read(&bytes).unwrap().unwrap();
        let topics: std::collections::BTreeSet<&str> = summary.channels.values().map(|c| c.topic.as_str()).collect();
        // Every topic, pose, path and transform of the two posed topics, the log.
        assert_eq!(topics.len(), proto::keys::Topic::ALL.len() + 2 * 2 + 1 + 1, "{topics:?}");
        assert_eq!(view.late_channels(), Vec::<String>::new(), "channels advertised after the view opened");
        view.stop().await;
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn tracing_stamps_parse_to_unix_nanoseconds() {
        // 2026-12-15T02:58:01Z = 1797303481 s (date -u -d @1797303481).
        assert_eq!(rfc3339_utc_ns("1970-01-01T00:00:00Z"), Some(0));
        assert_eq!(rfc3339_utc_ns("2000-03-01T00:00:00.5Z"), Some(951_868_800_500_000_000));
        assert_eq!(rfc3339_utc_ns("2026-12-15T02:58:01.123456Z"), Some(1_797_303_481_123_456_000));
        assert_eq!(rfc3339_utc_ns("2026-12-15 02:58:01Z"), None);
        assert_eq!(rfc3339_utc_ns("INFO"), None);
    }

    #[test]
    fn tracing_lines_give_level_and_message() {
        let (wall, level, msg) = parse_log_line("2026-12-15T02:58:01.000001Z  WARN plant_sim: late command seq=3");
        assert_eq!((wall, level, msg), (Some(1_797_303_481_000_001_000), 3, "plant_sim: late command seq=3"));
        assert_eq!(parse_log_line("thread 'main' panicked at x.rs:1"), (None, 0, "thread 'main' panicked at x.rs:1"));
        assert_eq!(parse_log_line("2026-12-15T02:58:01Z ERROR x: y").1, 4);
    }

    #[test]
    fn log_lines_go_where_the_run_was_when_they_were_said() {
        let mut t = Timeline::default();
        assert_eq!(t.log_ns(123), 0, "no states: the start");
        // Lockstep: 1 s of simulated time per 0.1 s of wall time, from wall 10 s.
        for k in 0..100u64 {
            t.note(10_000_000_000 + k * 1_000_000, k * 10_000_000);
        }
        assert_eq!(t.pairs.len(), 10);
        assert_eq!(t.log_ns(9_000_000_000), 0, "before the first state");
        assert_eq!(t.log_ns(10_000_000_000), 0);
        assert_eq!(t.log_ns(10_010_000_000), 100_000_000);
        assert_eq!(t.log_ns(10_015_000_000), 105_000_000, "the pair before, plus wall time");
        // A timeline slower than the wall clock: capped at the next pair's log time.
        let mut slow = Timeline::default();
        slow.note(10_000_000_000, 0);
        slow.note(10_010_000_000, 5_000_000);
        assert_eq!(slow.log_ns(10_008_000_000), 5_000_000);
        assert_eq!(t.log_ns(10_091_000_000), 901_000_000, "after the last: wall time on");
    }

    #[test]
    fn a_path_gets_a_point_per_spacing_and_is_sent_per_period_capped() {
        let mut path = Path2d::default();
        let mut sent = 0;
        // 20 s at 1 kHz.
        for k in 0..20_000u64 {
            let p = proto::Pose { x_m: k as f64, y_m: 0.0, theta_rad: 0.0 };
            if let Some(json) = path.add(k * 1_000_000, &p) {
                sent += 1;
                let v: serde_json::Value = serde_json::from_slice(&json).unwrap();
                let poses = v["poses"].as_array().unwrap();
                assert!(poses.len() <= PATH_MAX_POSES);
                assert_eq!(poses.last().unwrap()["position"]["x"], (k - k % 10) as f64);
            }
        }
        assert_eq!(sent, 200);
        assert_eq!(path.poses.len(), PATH_MAX_POSES);
        assert_eq!(path.poses[0].x_m, 0.0 + (20_000 - 10 * PATH_MAX_POSES as u64) as f64);
    }
}
