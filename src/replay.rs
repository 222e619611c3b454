//! `rig replay`: feeds the robot states of a recording to the controller again and
//! checks that it reproduces the recorded wheel commands bit for bit — the regression
//! check for any controller change. Reports the first mismatch.

use crate::record::{RAW_PREFIX, RUN_METADATA};
use crate::sample::{Decoded, Sample};
use anyhow::{anyhow, Context};
use controller::{ControlLoop, ControllerConfig, Handled};
use proto::{AnyMessage, ControllerKind, RobotState, WheelCommand};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// The first difference between a recorded and a replayed command.
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    /// `seq` of the state the command answers (the step, in lockstep).
    pub step: u64,
    pub t_s: f64,
    pub field: &'static str,
    pub recorded: String,
    pub replayed: String,
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayReport {
    pub controller: String,
    /// Distinct states replayed (retransmitted copies count once).
    pub states: u64,
    pub compared: u64,
    pub first_mismatch: Option<Mismatch>,
}

fn diff(rec: &WheelCommand, rep: &WheelCommand) -> Option<(&'static str, String, String)> {
    let f = |v: f64| format!("{v:?}");
    if rec.state_seq != rep.state_seq {
        return Some(("state_seq", rec.state_seq.to_string(), rep.state_seq.to_string()));
    }
    if rec.wheels.right_rad_s.to_bits() != rep.wheels.right_rad_s.to_bits() {
        return Some(("wheels.right_rad_s", f(rec.wheels.right_rad_s), f(rep.wheels.right_rad_s)));
    }
    if rec.wheels.left_rad_s.to_bits() != rep.wheels.left_rad_s.to_bits() {
        return Some(("wheels.left_rad_s", f(rec.wheels.left_rad_s), f(rep.wheels.left_rad_s)));
    }
    if rec.header != rep.header {
        return Some(("header", format!("{:?}", rec.header), format!("{:?}", rep.header)));
    }
    None
}

/// Replays `file`. The controller is configured from the scenario kept in the
/// recording, or from `scenario` (e.g. with a changed gain) when given.
pub fn replay(file: &Path, scenario: Option<&Path>) -> anyhow::Result<ReplayReport> {
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let meta = Metadata { file, map: read_metadata(file, &bytes)? };
    let name = meta.get("controller")?;
    let kind =
        ControllerKind::from_name(name).ok_or_else(|| anyhow!("recording names an unknown controller {name:?}"))?;
    let config = match scenario {
        Some(p) => rig_node::config::controller(p, kind)?,
        None => meta.controller(kind)?,
    };
    let (states, commands, horizons) = read_messages(file, &bytes)?;
    let sender = commands
        .values()
        .next()
        .map(|c| c.header.sender)
        .ok_or_else(|| anyhow!("{} holds no wheel command", file.display()))?;
    let mut control = ControlLoop::new(&config, sender);
    let mut report = ReplayReport { controller: name.clone(), states: 0, compared: 0, first_mismatch: None };
    for state in &states {
        let recorded = commands.get(&state.header.seq);
        // The controller stamps real-time outputs with its clock: give it the recorded one.
        let now = recorded.map_or(0, |c| c.header.stamp_ns);
        // A horizon that followed the measured loop delay: the one the step used.
        if config.measured_percentile.is_some() {
            if let Some(&h) = horizons.get(&state.header.seq) {
                control.set_prediction_horizon_ns(h);
            }
        }
        // A lockstep retransmission of a state is answered from cache, not replayed.
        let Handled::Fresh(out) = control.handle_state(state, now) else { continue };
        report.states += 1;
        let Some(recorded) = recorded else { continue };
        report.compared += 1;
        if let Some((field, rec, rep)) = diff(recorded, &out.command) {
            report.first_mismatch =
                Some(Mismatch { step: state.header.seq, t_s: out.telemetry.t_s, field, recorded: rec, replayed: rep });
            break;
        }
    }
    Ok(report)
}

/// The run metadata of a recording.
struct Metadata<'a> {
    file: &'a Path,
    map: BTreeMap<String, String>,
}

impl Metadata<'_> {
    fn get(&self, k: &str) -> anyhow::Result<&String> {
        self.map.get(k).ok_or_else(|| anyhow!("{}: metadata lacks {k:?}", self.file.display()))
    }

    /// The controller configured from the scenario and fuzzy files kept in the recording.
    fn controller(&self, kind: ControllerKind) -> anyhow::Result<ControllerConfig> {
        let origin = self.file.join("scenario");
        let recorded = |rel: &Path| {
            let name = origin.join(rel);
            match self.map.get(&format!("file:{}", rel.display())) {
                Some(text) => Ok((name, text.clone())),
                None => Err(params::LoadError::Read {
                    file: name,
                    source: std::io::Error::new(std::io::ErrorKind::NotFound, "not in the recording"),
                }),
            }
        };
        Ok(ControllerConfig::from_texts(&origin, self.get("scenario")?, kind, &recorded)?)
    }
}

fn read_metadata(file: &Path, bytes: &[u8]) -> anyhow::Result<BTreeMap<String, String>> {
    let reader =
        mcap::read::LinearReader::new(bytes).map_err(|e| anyhow!("{}: not an MCAP file: {e}", file.display()))?;
    let mut meta = None;
    for record in reader {
        if let mcap::records::Record::Metadata(m) = record.map_err(|e| anyhow!("{}: {e}", file.display()))? {
            if m.name == RUN_METADATA {
                meta = Some(m.metadata);
            }
        }
    }
    meta.ok_or_else(|| anyhow!("{} has no {RUN_METADATA} metadata: not recorded by rig", file.display()))
}

/// What a recording holds for replay: the robot states in order, the first command
/// for each state, and the prediction horizon each step's telemetry reports.
type Recorded = (Vec<RobotState>, HashMap<u64, WheelCommand>, HashMap<u64, u64>);

/// The recorded robot states in order, the first recorded command for each state, and
/// the horizon of each step.
fn read_messages(file: &Path, bytes: &[u8]) -> anyhow::Result<Recorded> {
    let mut states = Vec::new();
    let mut commands = HashMap::new();
    let mut horizons = HashMap::new();
    for msg in mcap::MessageStream::new(bytes).map_err(|e| anyhow!("{}: {e}", file.display()))? {
        let msg = msg.map_err(|e| anyhow!("{}: {e}", file.display()))?;
        let Some(key) = msg.channel.topic.strip_prefix(RAW_PREFIX) else { continue };
        match Sample::from_wire(key, msg.data.into_owned()).decoded {
            Decoded::Message(AnyMessage::State(s)) => states.push(s),
            Decoded::Message(AnyMessage::WheelCmd(c)) => {
                commands.entry(c.state_seq).or_insert(c);
            }
            Decoded::Message(AnyMessage::ControllerTelemetry(t)) => {
                horizons.entry(t.state_seq).or_insert((t.horizon_s * 1e9).round() as u64);
            }
            _ => {}
        }
    }
    Ok((states, commands, horizons))
}
