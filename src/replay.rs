//! `rig replay`: feeds the robot states of a recording to the controller again and
//! checks that it reproduces the recorded wheel commands bit for bit — the regression
//! check for any controller change. Reports the first mismatch.

use crate::record::{RAW_PREFIX, RUN_METADATA};
use anyhow::{anyhow, bail, Context};
use controller::{ControlLoop, ControllerConfig, Handled};
use proto::{ControllerKind, RobotState, WheelCommand};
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

fn kind_of(name: &str) -> anyhow::Result<ControllerKind> {
    Ok(match name {
        "conventional" => ControllerKind::Conventional,
        "fuzzy" => ControllerKind::Fuzzy,
        "kanayama" => ControllerKind::Kanayama,
        other => bail!("recording names an unknown controller {other:?}"),
    })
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
    let mut meta: Option<BTreeMap<String, String>> = None;
    for record in
        mcap::read::LinearReader::new(&bytes).map_err(|e| anyhow!("{}: not an MCAP file: {e}", file.display()))?
    {
        if let mcap::records::Record::Metadata(m) = record.map_err(|e| anyhow!("{}: {e}", file.display()))? {
            if m.name == RUN_METADATA {
                meta = Some(m.metadata);
            }
        }
    }
    let meta = meta.ok_or_else(|| anyhow!("{} has no {RUN_METADATA} metadata: not recorded by rig", file.display()))?;
    let get = |k: &str| meta.get(k).ok_or_else(|| anyhow!("{}: metadata lacks {k:?}", file.display()));
    let kind = kind_of(get("controller")?)?;
    let config = match scenario {
        Some(p) => rig_node::config::controller(p, kind)?,
        None => {
            let origin = file.join("scenario");
            let recorded = |rel: &Path| {
                let name = origin.join(rel);
                match meta.get(&format!("file:{}", rel.display())) {
                    Some(text) => Ok((name, text.clone())),
                    None => Err(params::LoadError::Read {
                        file: name,
                        source: std::io::Error::new(std::io::ErrorKind::NotFound, "not in the recording"),
                    }),
                }
            };
            ControllerConfig::from_texts(&origin, get("scenario")?, kind, &recorded)?
        }
    };

    let mut states: Vec<RobotState> = Vec::new();
    let mut commands: HashMap<u64, WheelCommand> = HashMap::new();
    for msg in mcap::MessageStream::new(&bytes).map_err(|e| anyhow!("{}: {e}", file.display()))? {
        let msg = msg.map_err(|e| anyhow!("{}: {e}", file.display()))?;
        let Some(key) = msg.channel.topic.strip_prefix(RAW_PREFIX) else { continue };
        if key.ends_with("/state") {
            if let Ok(s) = proto::decode::<RobotState>(&msg.data) {
                states.push(s);
            }
        } else if key.ends_with("/cmd/wheels") {
            if let Ok(c) = proto::decode::<WheelCommand>(&msg.data) {
                commands.entry(c.state_seq).or_insert(c);
            }
        }
    }
    let sender = commands
        .values()
        .next()
        .map(|c| c.header.sender)
        .ok_or_else(|| anyhow!("{} holds no wheel command", file.display()))?;
    let mut control = ControlLoop::new(&config, sender);
    let mut report =
        ReplayReport { controller: get("controller")?.clone(), states: 0, compared: 0, first_mismatch: None };
    for state in &states {
        let recorded = commands.get(&state.header.seq);
        // The controller stamps real-time outputs with its clock: give it the recorded one.
        let now = recorded.map_or(0, |c| c.header.stamp_ns);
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
