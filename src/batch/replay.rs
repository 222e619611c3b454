//! `rig replay`: feeds the robot states of a recording to the controller again and
//! checks that it reproduces the recorded wheel commands bit for bit — the regression
//! check for any controller change. Reports the first mismatch.

use crate::record::sample::Decoded;
use crate::record::RUN_METADATA;
use anyhow::{anyhow, Context};
use controller::{ControlLoop, ControllerConfig, Handled};
use proto::{AnyMessage, ControllerKind, RobotState, WheelCommand};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};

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
    /// Distinct recorded states the controller never stepped on (not replayed).
    pub unreceived: u64,
    pub first_mismatch: Option<Mismatch>,
}

impl ReplayReport {
    fn new(controller: String, stepped: &Stepped) -> Self {
        Self { controller, states: 0, compared: 0, unreceived: stepped.unreceived, first_mismatch: None }
    }
}

impl Stepped {
    /// The states the controller stepped on, in the order it did: it takes no fresh
    /// step on a state older than its last, so by seq. The recorder may have received
    /// them otherwise (a first state delivered after the next ones). A plant that
    /// changed mid-run starts its own seqs: then the recorded order stands.
    fn in_order<'s>(&self, states: &'s [RobotState]) -> Vec<&'s RobotState> {
        let mut ordered: Vec<&RobotState> = states.iter().filter(|s| self.seqs.contains(&s.header.seq)).collect();
        if ordered.windows(2).all(|w| w[0].header.sender == w[1].header.sender) {
            ordered.sort_by_key(|s| s.header.seq);
        }
        ordered
    }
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

/// The command line of the program whose run `file` recorded (`--controller-cmd`), if
/// it was one, and the directory it ran in (if recorded and still there).
pub fn recorded_program(file: &Path) -> anyhow::Result<Option<(String, Option<PathBuf>)>> {
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let map = read_metadata(file, &bytes)?;
    Ok(match map.get("controller").map(String::as_str) {
        Some("program") => map.get("controller_cmd").map(|line| {
            let cwd = map.get("controller_cwd").map(PathBuf::from).filter(|d| d.is_dir());
            (line.clone(), cwd)
        }),
        _ => None,
    })
}

/// Replays `file`. The controller is configured from the scenario kept in the
/// recording, or from `scenario` (e.g. with a changed gain) when given.
pub fn replay(file: &Path, scenario: Option<&Path>) -> anyhow::Result<ReplayReport> {
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let meta = Metadata { file, map: read_metadata(file, &bytes)? };
    let (states, commands, horizons, telemetry_kind) = read_messages(file, &bytes)?;
    // `rig record` run without --controller: the law the telemetry names.
    let kind = match meta.map.get("controller") {
        Some(name) => {
            ControllerKind::from_name(name).ok_or_else(|| anyhow!("recording names an unknown controller {name:?}"))?
        }
        None => telemetry_kind.ok_or_else(|| {
            anyhow!("{}: metadata names no controller and no controller telemetry was recorded", file.display())
        })?,
    };
    let config = match scenario {
        Some(p) => rig_node::config::controller(p, kind)?,
        None => meta.controller(kind)?,
    };
    let sender = commands
        .values()
        .next()
        .map(|c| c.header.sender)
        .ok_or_else(|| anyhow!("{} holds no wheel command", file.display()))?;
    let stepped = handled_states(&states, &commands).map_err(|e| anyhow!("{}: {e}", file.display()))?;
    let mut control = ControlLoop::new(&config, sender);
    let mut report = ReplayReport::new(kind.to_string(), &stepped);
    for state in stepped.in_order(&states) {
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

/// How long a program has to declare itself, and to answer one replayed state.
const PROGRAM_UP_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(30);
const PROGRAM_ANSWER_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(4);
/// A replayed state is put again this often until its answer comes (the program's
/// subscription may not be known yet for the first).
const PROGRAM_REPEAT: std::time::Duration = std::time::Duration::from_millis(200);

/// Replays `file` through the program `line` (a controller of the user's own, started
/// as `rig sim --controller-cmd` starts it, on a robot name of its own): each recorded
/// state it stepped on is put, one at a time, and the program's answer compared with
/// the recorded command (its `state_seq` and wheel speeds to the bit; its header is the
/// program's own). The program gets the recorded scenario (or `scenario`) and
/// `RIG_LOCKSTEP` as the run had it.
/// The program starts in `cwd` (the recorded run's directory), else in this one.
pub async fn replay_program(
    file: &Path,
    scenario: Option<&Path>,
    line: &str,
    cwd: Option<&Path>,
) -> anyhow::Result<ReplayReport> {
    use crate::run::controller_proc as cp;
    use crate::run::procs::{endpoint, free_ports, Proc};
    use proto::keys::{Identity, Keys};
    use rig_node::{Pub, Sub};
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let meta = Metadata { file, map: read_metadata(file, &bytes)? };
    let (states, commands, _, _) = read_messages(file, &bytes)?;
    if commands.is_empty() {
        anyhow::bail!("{} holds no wheel command", file.display());
    }
    let stepped = handled_states(&states, &commands).map_err(|e| anyhow!("{}: {e}", file.display()))?;
    let robot = format!("replay-{}", std::process::id());
    let ids = rig_node::security::IdentitySet::ephemeral(&robot)?;
    let scenario_path = match scenario {
        Some(p) => std::path::absolute(p)?,
        None => {
            let p = ids.dir().join("scenario.toml");
            std::fs::write(&p, meta.get("scenario")?)?;
            p
        }
    };
    let timing = rig_node::config::plant(&scenario_path)?.timing;
    let keys = Keys::new(&robot)?;
    let [plant_port, controller_port] = free_ports()?;
    let config = cp::program_zenoh_config(&ids, proto::keys::Identity::Controller, controller_port, &[plant_port])?;
    let lockstep = meta.map.get("clock").is_none_or(|c| c == "lockstep");
    let env = cp::program_env(&config, &robot, &scenario_path, timing.control_period_s(), lockstep);
    let zenoh = rig_node::ZenohArgs {
        zenoh_config: Some(ids.config_path(Identity::Plant)),
        listen: vec![endpoint(plant_port)],
        connect: vec![],
        insecure: false,
        connect_timeout_s: None,
        private_key_pem: ids.key_pem(Identity::Plant).map(str::to_owned),
    };
    let session = rig_node::open_session(&zenoh, rig_node::Insecure::Refuse).await?;
    let alive = rig_node::alive_subscriber(&session, &keys).await?;
    let state_pub: Pub<RobotState> = Pub::declare(&session, keys.state()).await?;
    let answers: Sub<WheelCommand> = Sub::declare(&session, keys.wheel_cmd()).await?;
    let log_dir = ids.dir().to_owned();
    let mut program = Proc::spawn_shell("controller", line, &env, &log_dir, cwd)?;
    let deadline = std::time::Instant::now() + PROGRAM_UP_TIMEOUT;
    loop {
        program.check_running("before the replay started")?;
        if std::time::Instant::now() > deadline {
            anyhow::bail!("`{line}` declared no liveliness token {} within 30 s", keys.alive("controller"));
        }
        let got = tokio::time::timeout(PROGRAM_REPEAT, alive.recv_async()).await;
        if let Ok(Ok(token)) = got {
            if keys.alive_node(token.key_expr().as_str()) == Some("controller") {
                break;
            }
        }
    }
    let mut report = ReplayReport::new(format!("`{line}`"), &stepped);
    let mut ordered = stepped.in_order(&states);
    ordered.dedup_by_key(|s| s.header.seq);
    let period_s = timing.control_period_s();
    for state in ordered {
        let seq = state.header.seq;
        let answered = async {
            loop {
                state_pub.put(state).await?;
                let until = tokio::time::Instant::now() + PROGRAM_REPEAT;
                while let Ok(Some(c)) = tokio::time::timeout_at(until, answers.recv()).await {
                    if c.state_seq == seq && c.header.sender.role == proto::Role::Controller {
                        return anyhow::Ok(c);
                    }
                }
            }
        };
        let replayed = match tokio::time::timeout(PROGRAM_ANSWER_TIMEOUT, answered).await {
            Ok(c) => c?,
            Err(_) => {
                program.check_running("during the replay")?;
                anyhow::bail!("`{line}` did not answer state {seq} within 4 s ({} answered before)", report.states);
            }
        };
        report.states += 1;
        let Some(recorded) = commands.get(&seq) else { continue };
        report.compared += 1;
        let header = recorded.header;
        if let Some((field, rec, rep)) = diff(recorded, &WheelCommand { header, ..replayed }) {
            let t_s = seq as f64 * period_s;
            report.first_mismatch = Some(Mismatch { step: seq, t_s, field, recorded: rec, replayed: rep });
            break;
        }
    }
    program.terminate();
    program.wait_success().await?;
    drop(state_pub);
    drop(answers);
    rig_node::close_session(session).await?;
    Ok(report)
}

/// A recording whose missing controller answers leave open which states the
/// controller stepped on.
#[derive(Debug, Clone, PartialEq)]
pub struct Unreplayable {
    /// The answered state before the gap (`None`: the start of the run).
    pub after: Option<u64>,
    pub before: u64,
    pub stepped: u64,
    pub unanswered: usize,
}

impl std::fmt::Display for Unreplayable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let after = self.after.map_or("the start".to_owned(), |a| format!("state {a}"));
        write!(
            f,
            "the controller stepped {} times between {after} and state {} but the recording holds {} \
             unanswered states there: which of them it stepped on is unknown, so it cannot be replayed",
            self.stepped, self.before, self.unanswered
        )
    }
}

impl std::error::Error for Unreplayable {}

/// The `seq`s of the recorded states the controller took a fresh step on, which are
/// the ones to replay. A state the controller never received (in real time, the first
/// state can go out before the plant side's session has matched the controller's
/// subscription) is not one of them: replaying it would change the controller's
/// history. Each command carries the controller's step count in its `header.seq`, so a
/// gap between two recorded answers says how many steps' answers the recording lacks;
/// when it lacks as many as there are unanswered states in between, the controller
/// stepped on each of them, when it lacks none, on none of them, and otherwise the
/// recording cannot be replayed.
fn handled_states(states: &[RobotState], commands: &HashMap<u64, WheelCommand>) -> Result<Stepped, Unreplayable> {
    let mut answers: Vec<(u64, u64)> = commands.values().map(|c| (c.header.seq, c.state_seq)).collect();
    answers.sort_unstable();
    let mut recorded: Vec<u64> = states.iter().map(|s| s.header.seq).collect();
    recorded.sort_unstable();
    recorded.dedup();
    let mut handled = HashSet::with_capacity(answers.len());
    let mut prev: Option<(u64, u64)> = None;
    for &(step, state) in &answers {
        let stepped = prev.map_or(step, |(p, _)| step.saturating_sub(p + 1));
        let after = prev.map(|(_, s)| s);
        let lo = after.map_or(0, |a| recorded.partition_point(|&s| s <= a));
        let hi = recorded.partition_point(|&s| s < state).max(lo);
        let between: Vec<u64> = recorded[lo..hi].iter().copied().filter(|s| !commands.contains_key(s)).collect();
        if stepped == between.len() as u64 {
            handled.extend(between);
        } else if stepped != 0 {
            return Err(Unreplayable { after, before: state, stepped, unanswered: between.len() });
        }
        handled.insert(state);
        prev = Some((step, state));
    }
    let unreceived = recorded.len().saturating_sub(handled.len()) as u64;
    Ok(Stepped { seqs: handled, unreceived })
}

/// The recorded states the controller stepped on ([`handled_states`]), and how many
/// distinct recorded states it did not.
#[derive(Debug)]
struct Stepped {
    seqs: HashSet<u64>,
    unreceived: u64,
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
                    error: std::io::Error::new(std::io::ErrorKind::NotFound, "not in the recording"),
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
/// for each state, the prediction horizon each step's telemetry reports, and the law
/// the telemetry names.
type Recorded = (Vec<RobotState>, HashMap<u64, WheelCommand>, HashMap<u64, u64>, Option<ControllerKind>);

/// The recorded robot states in order, the first recorded command for each state, and
/// the horizon of each step.
fn read_messages(file: &Path, bytes: &[u8]) -> anyhow::Result<Recorded> {
    let mut states = Vec::new();
    let mut commands = HashMap::new();
    let mut horizons = HashMap::new();
    let mut kind = None;
    for sample in crate::record::wire_samples_of(file, bytes)? {
        match sample.decoded {
            Decoded::Message(AnyMessage::State(s)) => states.push(s),
            Decoded::Message(AnyMessage::WheelCmd(c)) => {
                commands.entry(c.state_seq).or_insert(c);
            }
            Decoded::Message(AnyMessage::ControllerTelemetry(t)) => {
                kind.get_or_insert(t.kind);
                horizons.entry(t.state_seq).or_insert((t.horizon_s * 1e9).round() as u64);
            }
            _ => {}
        }
    }
    Ok((states, commands, horizons, kind))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{ClockKind, Header, Role, SenderId};

    fn header(seq: u64, role: Role) -> Header {
        Header { seq, stamp_ns: 0, clock: ClockKind::Monotonic, sender: SenderId { role, instance: 1 } }
    }

    fn states(seqs: &[u64]) -> Vec<RobotState> {
        seqs.iter()
            .map(|&s| RobotState {
                header: header(s, Role::PlantSim),
                pose: Default::default(),
                wheels: Default::default(),
            })
            .collect()
    }

    /// Answers as (controller step, state answered).
    fn answers(pairs: &[(u64, u64)]) -> HashMap<u64, WheelCommand> {
        pairs
            .iter()
            .map(|&(step, state)| {
                (
                    state,
                    WheelCommand {
                        header: header(step, Role::Controller),
                        state_seq: state,
                        wheels: Default::default(),
                    },
                )
            })
            .collect()
    }

    fn sorted(stepped: Stepped) -> Vec<u64> {
        let mut v: Vec<u64> = stepped.seqs.into_iter().collect();
        v.sort_unstable();
        v
    }

    #[test]
    fn a_state_the_controller_never_received_is_not_replayed() {
        // The controller's first step answered state 1: state 0 never reached it.
        let got = handled_states(&states(&[0, 1, 2, 3]), &answers(&[(0, 1), (1, 2), (2, 3)])).unwrap();
        assert_eq!(got.unreceived, 1);
        assert_eq!(sorted(got), [1, 2, 3]);
        // Lost in the middle too: steps 1 and 2 answered states 1 and 3.
        let got = handled_states(&states(&[0, 1, 2, 3]), &answers(&[(0, 0), (1, 1), (2, 3)])).unwrap();
        assert_eq!(sorted(got), [0, 1, 3]);
    }

    #[test]
    fn states_whose_answers_the_recording_lacks_are_replayed() {
        // Step 1's answer (to state 1) and steps 0..2 before state 3 are missing.
        let got = handled_states(&states(&[0, 1, 2]), &answers(&[(0, 0), (2, 2)])).unwrap();
        assert_eq!(sorted(got), [0, 1, 2]);
        let got = handled_states(&states(&[0, 1, 2, 3]), &answers(&[(3, 3)])).unwrap();
        assert_eq!(sorted(got), [0, 1, 2, 3]);
    }

    #[test]
    fn retransmitted_states_count_once() {
        let got = handled_states(&states(&[0, 0, 1, 1, 1, 2]), &answers(&[(0, 0), (1, 1), (2, 2)])).unwrap();
        assert_eq!(sorted(got), [0, 1, 2]);
    }

    #[test]
    fn an_ambiguous_gap_is_an_error_naming_it() {
        // Two steps between states 0 and 4, three unanswered states: which two?
        let e = handled_states(&states(&[0, 1, 2, 3, 4]), &answers(&[(0, 0), (3, 4)])).unwrap_err();
        assert_eq!(e, Unreplayable { after: Some(0), before: 4, stepped: 2, unanswered: 3 });
        assert!(e.to_string().contains("stepped 2 times between state 0 and state 4"), "{e}");
    }
}
