//! Every run as MCAP: each key of the rig's key space is a JSON channel (message
//! encoding `json`, schema encoding `jsonschema`, generated from the wire types) that
//! Foxglove's plot and table panels read without a plugin, plus a raw channel
//! (`raw:<key>`, encoding `postcard`) keeping the exact payload bytes for replay.
//! Robot and reference poses are also written as `foxglove.PoseInFrame` for the 3D
//! panel. Log and publish times are the messages' header stamps.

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

/// Writes an MCAP file as samples come, or (deferred) when the run is over.
pub struct McapSink {
    path: PathBuf,
    /// Deferred: samples kept in memory and written by [`McapSink::finish`], so a
    /// real-time run does no encoding or compression while it runs.
    pending: Option<Vec<Sample>>,
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    seq: u32,
    messages: u64,
    undecodable: u64,
}

impl McapSink {
    pub fn create(path: &Path, metadata: BTreeMap<String, String>) -> anyhow::Result<Self> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut writer = mcap::WriteOptions::new()
            .profile("rig")
            .create(BufWriter::new(file))
            .map_err(|e| anyhow!("starting {}: {e}", path.display()))?;
        writer
            .write_metadata(&Metadata { name: RUN_METADATA.to_owned(), metadata })
            .map_err(|e| anyhow!("writing metadata: {e}"))?;
        Ok(Self {
            path: path.to_owned(),
            pending: None,
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            seq: 0,
            messages: 0,
            undecodable: 0,
        })
    }

    /// Like [`McapSink::create`], but samples are only kept until [`McapSink::finish`]
    /// (for runs of bounded length, where the recorder must not compete with the loop).
    pub fn create_deferred(path: &Path, metadata: BTreeMap<String, String>) -> anyhow::Result<Self> {
        let mut sink = Self::create(path, metadata)?;
        sink.pending = Some(Vec::new());
        Ok(sink)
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

    fn put(&mut self, channel_id: u16, stamp_ns: u64, data: &[u8]) -> anyhow::Result<()> {
        self.seq = self.seq.wrapping_add(1);
        self.messages += 1;
        let header = MessageHeader { channel_id, sequence: self.seq, log_time: stamp_ns, publish_time: stamp_ns };
        self.writer.write_to_known_channel(&header, data).map_err(|e| anyhow!("writing {}: {e}", self.path.display()))
    }

    /// Records one sample: its JSON form, its raw bytes, and for poses a
    /// `foxglove.PoseInFrame`. Samples that are no message are kept raw only.
    pub fn write(&mut self, sample: Sample) -> anyhow::Result<()> {
        match &mut self.pending {
            Some(pending) => {
                pending.push(sample);
                Ok(())
            }
            None => self.write_now(&sample),
        }
    }

    fn write_now(&mut self, sample: &Sample) -> anyhow::Result<()> {
        let (key, payload) = (sample.key.as_str(), sample.payload.as_slice());
        let Some(m) = sample.message() else {
            self.undecodable += 1;
            let raw = self.channel(&format!("{RAW_PREFIX}{key}"), "postcard", None)?;
            return self.put(raw, 0, payload);
        };
        let d = json_of(m);
        let json = self.channel(key, "json", Some((&format!("rig.{}", d.type_name), "jsonschema", &d.schema)))?;
        self.put(json, d.stamp_ns, &d.json)?;
        let raw = self.channel(
            &format!("{RAW_PREFIX}{key}"),
            "postcard",
            Some((&format!("rig.{}.postcard", d.type_name), "", &String::new)),
        )?;
        self.put(raw, d.stamp_ns, payload)?;
        if let Some(p) = d.pose {
            let topic = format!("{key}/pose");
            let ch =
                self.channel(&topic, "json", Some(("foxglove.PoseInFrame", "jsonschema", &|| POSE_SCHEMA.to_owned())))?;
            self.put(ch, d.stamp_ns, &pose_json(d.stamp_ns, &p))?;
        }
        Ok(())
    }

    /// Finishes the file (summary, index); it is valid only after this.
    pub fn finish(mut self) -> anyhow::Result<u64> {
        for sample in self.pending.take().unwrap_or_default() {
            self.write_now(&sample)?;
        }
        self.writer.finish().map_err(|e| anyhow!("finishing {}: {e}", self.path.display()))?;
        if self.undecodable > 0 {
            tracing::warn!(count = self.undecodable, "recorded undecodable payloads raw only");
        }
        Ok(self.messages)
    }
}
