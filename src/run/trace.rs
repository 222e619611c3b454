//! The per-step trace (docs/src/model.md, "Trace format"): the recorder that assembles it
//! from the messages of a run, whichever transport carried them, the CSV writer, and
//! the reader `rig report` uses.

use proto::{
    AnyMessage, BusStatus, ControllerTelemetry, LoopDelay, Reference, RobotState, Role, SenderId, SimStatus,
    WheelCommand, WheelSpeeds,
};

/// The trace CSV header, exactly as docs/src/model.md gives it.
pub const TRACE_HEADER: &str =
    "t,x,y,theta,x_r,y_r,theta_r,x_e,y_e,theta_e,s1,s2,v,omega,omega_1,omega_2,beta1_hat,beta2_hat,k11,k12,k21,k22";

/// The columns a trace adds at the end when its controller ran with wheel limits
/// (`[controller.limits]`, docs/src/model.md "Trace format"): by what factor the command was
/// cut, and the command the law computed before the limits.
pub const LIMIT_COLUMNS: &str = "limit_factor,omega_1_unlimited,omega_2_unlimited";

/// Row k: the state at t = k·dt before the plant integrates the step, the wheel
/// command that answered it and, when the controller publishes them, its reference
/// and telemetry for it. A controller of the user's own may publish neither: the
/// reference and tracking-error columns are then the rig's own judgment (the
/// scenario's reference at the state's time, eq. (5)), and the controller's internals
/// (s1, s2, v, ω, the estimates and gains) are empty (docs/src/model.md "Trace format").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub state: RobotState,
    /// The wheel speeds commanded for this state.
    pub command: WheelSpeeds,
    pub reference: Option<Reference>,
    pub telemetry: Option<ControllerTelemetry>,
    /// The state's time on the run's timeline: the controller's, when it reports one
    /// (its telemetry), else the rig's (set by [`Row::set_judged`]; NaN before).
    pub time_s: f64,
    /// The rig's judgment of the state (set by [`Row::set_judged`]): the scenario's
    /// reference then, and the tracking error against it.
    pub judged: Option<(kinematics::Pose, controller::law::TrackingError)>,
}

impl Row {
    pub fn t_s(&self) -> f64 {
        self.time_s
    }

    /// Gives the row the rig's judgment of its state: its time (where the controller
    /// reported none), the scenario's reference and the tracking error, which fill the
    /// columns a controller without telemetry leaves empty.
    pub fn set_judged(&mut self, t_s: f64, reference: kinematics::Pose, error: controller::law::TrackingError) {
        if self.telemetry.is_none() {
            self.time_s = t_s;
        }
        self.judged = Some((reference, error));
    }

    /// The CSV fields in header order, `None` for what the controller did not report.
    /// Floats are written in Rust's shortest round-trip form, so the text is exact and
    /// deterministic.
    pub fn fields(&self) -> [Option<f64>; 22] {
        let s = &self.state;
        let judged = self.judged.filter(|_| self.telemetry.is_none());
        let r = self
            .reference
            .map(|r| [r.pose.x_m, r.pose.y_m, r.pose.theta_rad])
            .or(judged.map(|(p, _)| [p.x_m, p.y_m, p.theta_rad]));
        let error = self
            .telemetry
            .map(|c| [c.x_e_m, c.y_e_m, c.theta_e_rad])
            .or(judged.map(|(_, e)| [e.x_e_m, e.y_e_m, e.theta_e_rad]));
        let c = self.telemetry.map(|c| [c.s1, c.s2, c.v_m_s, c.omega_rad_s]);
        let e = self.telemetry.map(|c| [c.beta1_hat, c.beta2_hat, c.k11, c.k12, c.k21, c.k22]);
        let wheels = self.telemetry.map_or(self.command, |c| c.wheels);
        let r = |i: usize| r.map(|v| v[i]);
        let c = |i: usize| c.map(|v| v[i]);
        let e = |i: usize| e.map(|v| v[i]);
        [
            Some(self.time_s),
            Some(s.pose.x_m),
            Some(s.pose.y_m),
            Some(s.pose.theta_rad),
            r(0),
            r(1),
            r(2),
            error.map(|v| v[0]),
            error.map(|v| v[1]),
            error.map(|v| v[2]),
            c(0),
            c(1),
            c(2),
            c(3),
            Some(wheels.right_rad_s),
            Some(wheels.left_rad_s),
            e(0),
            e(1),
            e(2),
            e(3),
            e(4),
            e(5),
        ]
    }

    /// The [`LIMIT_COLUMNS`] fields, `None` for what the controller did not report.
    pub fn limit_fields(&self) -> [Option<f64>; 3] {
        let t = self.telemetry.filter(|t| t.limits_on);
        [t.map(|t| t.limit_factor), t.map(|t| t.unlimited.right_rad_s), t.map(|t| t.unlimited.left_rad_s)]
    }
}

/// Writes rows as CSV text with [`TRACE_HEADER`], and [`LIMIT_COLUMNS`] after it when
/// the controller reported running with wheel limits (so a run without them is the
/// same bytes as before the limits existed).
pub fn to_csv(rows: &[Row]) -> String {
    let mut out = Vec::with_capacity(rows.len() * 460 + TRACE_HEADER.len() + LIMIT_COLUMNS.len() + 2);
    write_csv(rows, &mut out).expect("writing to memory");
    String::from_utf8(out).expect("the trace is ASCII")
}

/// [`to_csv`] written to `out` as it is made: a run's trace is never held in memory
/// whole (a 1 kHz run's is 2 MB for 5 s).
pub fn write_csv(rows: &[Row], out: &mut impl std::io::Write) -> std::io::Result<()> {
    let limits = rows.iter().any(|r| r.telemetry.is_some_and(|t| t.limits_on));
    out.write_all(TRACE_HEADER.as_bytes())?;
    if limits {
        out.write_all(b",")?;
        out.write_all(LIMIT_COLUMNS.as_bytes())?;
    }
    out.write_all(b"\n")?;
    let mut line = String::with_capacity(512);
    for row in rows {
        line.clear();
        let extra = if limits { &row.limit_fields()[..] } else { &[] };
        for (i, v) in row.fields().iter().chain(extra).enumerate() {
            if i > 0 {
                line.push(',');
            }
            if let Some(v) = v {
                line.push_str(&rig_node::shortest(*v));
            }
        }
        line.push('\n');
        out.write_all(line.as_bytes())?;
    }
    Ok(())
}

/// Messages by sequence number, in order, the first of each number kept: a sorted
/// vector, as they mostly come in order (appended), in half the memory of a B-tree's
/// half-full nodes (a 1 kHz run holds four of these, 5000 entries each per 5 s).
#[derive(Debug, Clone)]
struct SeqMap<T> {
    entries: Vec<(u64, T)>,
}

impl<T> Default for SeqMap<T> {
    fn default() -> Self {
        Self { entries: Vec::new() }
    }
}

impl<T> SeqMap<T> {
    /// Adds `value` under `seq` unless one is there already (that one is kept).
    fn insert_first(&mut self, seq: u64, value: T) {
        if self.entries.last().is_none_or(|(last, _)| *last < seq) {
            self.entries.push((seq, value));
        } else if let Err(at) = self.position(seq) {
            self.entries.insert(at, (seq, value));
        }
    }

    fn position(&self, seq: u64) -> Result<usize, usize> {
        self.entries.binary_search_by_key(&seq, |(k, _)| *k)
    }

    fn get(&self, seq: &u64) -> Option<&T> {
        self.position(*seq).ok().map(|i| &self.entries[i].1)
    }

    fn contains_key(&self, seq: &u64) -> bool {
        self.position(*seq).is_ok()
    }

    fn len(&self) -> usize {
        self.entries.len()
    }

    fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    fn iter(&self) -> impl Iterator<Item = (&u64, &T)> {
        self.into_iter()
    }

    fn keys(&self) -> impl Iterator<Item = &u64> {
        self.entries.iter().map(|(k, _)| k)
    }

    fn values(&self) -> impl Iterator<Item = &T> {
        self.entries.iter().map(|(_, v)| v)
    }

    fn retain(&mut self, mut keep: impl FnMut(&u64, &T) -> bool) {
        self.entries.retain(|(k, v)| keep(k, v));
    }
}

impl<'a, T> IntoIterator for &'a SeqMap<T> {
    type Item = (&'a u64, &'a T);
    type IntoIter = std::iter::Map<std::slice::Iter<'a, (u64, T)>, fn(&'a (u64, T)) -> (&'a u64, &'a T)>;
    fn into_iter(self) -> Self::IntoIter {
        self.entries.iter().map(|(k, v)| (k, v))
    }
}

/// Collects the messages of a run, keyed by the state they belong to. Duplicates
/// (lockstep retransmissions) collapse: the first copy is kept.
#[derive(Debug, Default)]
pub struct Recorder {
    states: SeqMap<RobotState>,
    references: SeqMap<Reference>,
    telemetry: SeqMap<ControllerTelemetry>,
    /// The controller's wheel commands, by the state they answer.
    commands: SeqMap<WheelCommand>,
    /// Wheel commands from another sender than a controller: not taken.
    pub foreign_commands: u64,
    /// The samples come in the plant's own order (rig sim in lockstep, through
    /// plant-sim's tap; a run in process): a command that comes before the state it
    /// answers is one the plant ignored, and is not the step's command.
    plant_ordered: bool,
    /// The controller's commands that came before the state they answer: in the
    /// plant's order (`plant_ordered`), or by the plant side's own clock (the tap's
    /// times, [`Recorder::ingest_at`]: a real-time plant or a bridge, whose copies
    /// need not come in its order). The step's command only if none came after the
    /// state (then the copies' order was not the plant's: the plant applied it).
    early: SeqMap<WheelCommand>,
    /// When the plant side got each of [`Recorder::early`] (its clock; 0: unknown).
    early_ns: SeqMap<u64>,
    /// When the plant side put each state (the tap's time; not `plant_ordered`).
    state_ns: SeqMap<u64>,
    /// Commands for a state already answered (the plant applies the first): counted.
    pub duplicate_commands: u64,
    /// The first e-stop engaged during the run: who engaged it, and the last state
    /// recorded before it.
    pub estop: Option<(SenderId, Option<u64>)>,
    pub status: Option<SimStatus>,
    /// The plant side's loop delay, the latest report.
    pub loop_delay: Option<LoopDelay>,
    /// The CAN bridge's bus health, the latest report (CAN runs).
    pub bus: Option<BusStatus>,
    /// The sender of the run's first state or status: the plant.
    pub plant: Option<SenderId>,
    /// States from another sender than the plant before them (a restarted plant or
    /// bridge): the controller started afresh there.
    pub plant_changes: Vec<PlantChange>,
    /// Statuses and loop delays from anyone but the plant: not taken.
    pub foreign_reports: u64,
    /// What the recorder received that was no message (unknown keys, malformed
    /// payloads by key).
    pub rejected: crate::record::sample::Rejected,
    /// When the first and the latest state arrived here: the run's own time, without
    /// the processes' start-up and shut-down.
    pub states_seen: Option<(std::time::Instant, std::time::Instant)>,
}

/// A state from another sender than the plant of the states before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PlantChange {
    /// The sequence number of the first state of the new sender.
    pub at_seq: u64,
    pub from: SenderId,
    pub to: SenderId,
}

/// What the recorder could not match up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct Gaps {
    /// States without a wheel command (or the controller's telemetry) for them.
    pub unanswered_states: u64,
    /// Commands, telemetry or references for a state that was not recorded.
    pub orphan_outputs: u64,
}

impl std::fmt::Display for Gaps {
    /// In words, for a verdict's reason: "1 state left unanswered, 0 outputs for
    /// states not recorded".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let plural = |n: u64, one: &str, many: &str| format!("{n} {}", if n == 1 { one } else { many });
        write!(
            f,
            "{} left unanswered by the controller, {} for states not recorded",
            plural(self.unanswered_states, "state", "states"),
            plural(self.orphan_outputs, "output", "outputs")
        )
    }
}

impl Recorder {
    /// A recorder of samples that come in the plant's own order ([`Recorder::plant_ordered`]).
    pub fn plant_ordered() -> Self {
        Self { plant_ordered: true, ..Self::default() }
    }

    /// Takes what the trace needs from a message of the run; other messages pass.
    /// Returns false for a status or loop delay that is not the plant's (ignored,
    /// counted in [`Recorder::foreign_reports`]).
    pub fn ingest(&mut self, m: &AnyMessage) -> bool {
        self.ingest_at(m, 0)
    }

    /// [`Recorder::ingest`] of a copy the plant side put or got at `plant_ns` (its
    /// CLOCK_MONOTONIC, from its tap; 0 when unknown): a command the plant side got
    /// before it put the state the command answers is one it did not apply.
    pub fn ingest_at(&mut self, m: &AnyMessage, plant_ns: u64) -> bool {
        match m {
            AnyMessage::State(s) => {
                self.state(*s);
                self.state_at(s.header.seq, plant_ns);
            }
            AnyMessage::Reference(r) => self.reference(*r),
            AnyMessage::ControllerTelemetry(t) => self.telemetry(*t),
            AnyMessage::WheelCmd(c) => self.command_at(*c, plant_ns),
            AnyMessage::EStop(e) if e.engaged && self.estop.is_none() => {
                self.estop = Some((e.header.sender, self.states.keys().last().copied()))
            }
            AnyMessage::SimStatus(_) | AnyMessage::LoopDelay(_) | AnyMessage::BusStatus(_)
                if !self.is_plant(m.header().sender) =>
            {
                self.foreign_reports += 1;
                return false;
            }
            AnyMessage::SimStatus(s) => self.status = Some(*s),
            // The plant side's latest (each holds everything measured before it).
            AnyMessage::LoopDelay(d) if self.loop_delay.as_ref().is_none_or(|l| d.samples >= l.samples) => {
                self.loop_delay = Some(d.clone())
            }
            // Counts only grow: the latest report holds everything before it.
            AnyMessage::BusStatus(b) if self.bus.is_none_or(|l| b.header.seq >= l.header.seq) => self.bus = Some(*b),
            _ => {}
        }
        true
    }

    /// Seconds from the first state to the latest, when more than one arrived.
    pub fn states_span_s(&self) -> Option<f64> {
        self.states_seen.map(|(a, b)| (b - a).as_secs_f64()).filter(|s| *s > 0.0)
    }

    /// Whether `sender` is the plant (the first sender of a state or status is).
    fn is_plant(&mut self, sender: SenderId) -> bool {
        *self.plant.get_or_insert(sender) == sender
    }

    /// Why the record cannot be trusted as one run of one plant, if it cannot.
    pub fn untrusted(&self) -> Option<String> {
        if let Some(c) = self.plant_changes.first() {
            return Some(format!(
                "the plant changed during the run ({:?} {} to {:?} {} at state {}; {} change(s)): the controller started afresh",
                c.from.role,
                c.from.instance,
                c.to.role,
                c.to.instance,
                c.at_seq,
                self.plant_changes.len()
            ));
        }
        (self.foreign_reports > 0).then(|| {
            format!("{} status or loop-delay reports came from another sender than the plant", self.foreign_reports)
        })
    }

    pub fn state(&mut self, s: RobotState) {
        let now = std::time::Instant::now();
        self.states_seen = Some(self.states_seen.map_or((now, now), |(first, _)| (first, now)));
        let sender = s.header.sender;
        if let Some(from) = self.plant.filter(|p| *p != sender) {
            self.plant_changes.push(PlantChange { at_seq: s.header.seq, from, to: sender });
            self.plant = Some(sender);
        }
        self.plant.get_or_insert(sender);
        self.states.insert_first(s.header.seq, s);
    }

    pub fn reference(&mut self, r: Reference) {
        self.references.insert_first(r.state_seq, r);
    }

    pub fn telemetry(&mut self, t: ControllerTelemetry) {
        self.telemetry.insert_first(t.state_seq, t);
    }

    /// A wheel command: the controller's are kept by the state they answer, as the
    /// plant applies them: the first that comes after its state (with `plant_ordered`;
    /// else the first). One before its state, or a second for a state, is counted and
    /// left out of the trace (the run's watches still see it: the controller is alive,
    /// and a guard that judges it errs on the safe side). Any other sender's is only
    /// counted.
    pub fn command(&mut self, c: WheelCommand) {
        self.command_at(c, 0)
    }

    /// A wheel command the plant side got at `plant_ns` (0: unknown).
    fn command_at(&mut self, c: WheelCommand, plant_ns: u64) {
        let seq = c.state_seq;
        let before_its_state = match self.state_ns.get(&seq) {
            _ if self.plant_ordered => !self.states.contains_key(&seq),
            Some(&put) => plant_ns > 0 && plant_ns < put,
            // Its state's copy is still on its way: decided when it comes.
            None => plant_ns > 0,
        };
        match c.header.sender.role {
            Role::Controller if before_its_state => {
                self.early.insert_first(seq, c);
                self.early_ns.insert_first(seq, plant_ns);
            }
            Role::Controller if self.commands.contains_key(&c.state_seq) => {
                self.duplicate_commands += 1;
            }
            Role::Controller => {
                self.commands.insert_first(c.state_seq, c);
            }
            _ => self.foreign_commands += 1,
        }
    }

    /// A state the plant side put at `plant_ns` (0: unknown): a command held as early
    /// whose copy came first but which the plant side got after this, is the step's.
    fn state_at(&mut self, seq: u64, plant_ns: u64) {
        if self.plant_ordered || plant_ns == 0 || self.state_ns.contains_key(&seq) {
            return;
        }
        self.state_ns.insert_first(seq, plant_ns);
        let got = self.early_ns.get(&seq).copied();
        if let (Some(got), Some(&c)) = (got, self.early.get(&seq)) {
            if got >= plant_ns && !self.commands.contains_key(&seq) {
                self.commands.insert_first(seq, c);
                self.early.retain(|k, _| *k != seq);
                self.early_ns.retain(|k, _| *k != seq);
            }
        }
    }

    /// Who engaged the e-stop during the run, in words for the verdict's reason.
    pub fn estop_engaged(&self) -> Option<String> {
        let (by, after) = self.estop?;
        let who = match by.role {
            Role::Rig => "the rig (its guard of the run's safety bounds)".to_owned(),
            Role::Tool => format!("an operator (rig estop, process {})", by.instance),
            role => format!("{role:?} {}", by.instance),
        };
        let when = after.map_or_else(|| "before the first state".to_owned(), |s| format!("after state {s}"));
        Some(format!("the e-stop was engaged by {who} {when}"))
    }

    /// Commands that came before their state and were not the step's (one came after
    /// the state): the plant ignored them.
    pub fn early_commands(&self) -> u64 {
        self.early.keys().filter(|k| self.commands.contains_key(k)).count() as u64
    }

    /// The command of state `seq` as the plant applied it: the first after the state,
    /// else one before it (see [`Recorder::early`]).
    fn applied(&self, seq: &u64) -> Option<&WheelCommand> {
        self.commands.get(seq).or_else(|| self.early.get(seq))
    }

    /// The commands the plant did not apply (before their state, or a second one for
    /// a state), in words for the verdict's reason; `None` if there was none.
    pub fn unapplied(&self) -> Option<String> {
        let mut parts = Vec::new();
        let early = self.early_commands();
        if early > 0 {
            parts.push(format!("{early} before the state they answer"));
        }
        if self.duplicate_commands > 0 {
            parts.push(format!("{} for a state already answered", self.duplicate_commands));
        }
        (!parts.is_empty()).then(|| {
            format!(
                "the controller sent commands the plant did not apply ({}): judged by those it applied",
                parts.join(", ")
            )
        })
    }

    /// Whether the controller answered state `seq`: a command (or its telemetry) for
    /// it, and its reference and telemetry too if it publishes those at all.
    fn answered(&self, seq: &u64) -> bool {
        (self.applied(seq).is_some() || self.telemetry.contains_key(seq))
            && (self.telemetry.is_empty() || self.telemetry.contains_key(seq))
            && (self.references.is_empty() || self.references.contains_key(seq))
    }

    /// The state the controller took its first step on (the one its outputs of step 0
    /// answer), if both were recorded: the origin of its real-time timeline.
    pub fn controllers_first_state(&self) -> Option<&RobotState> {
        let first = self.telemetry.values().find(|t| t.header.seq == 0).map(|t| t.state_seq);
        let first = first.or_else(|| self.references.values().find(|r| r.header.seq == 0).map(|r| r.state_seq));
        let first = first.or_else(|| self.commands.values().find(|c| c.header.seq == 0).map(|c| c.state_seq));
        self.states.get(&first?)
    }

    /// The recorded state of sequence number `seq`.
    pub fn state_of(&self, seq: u64) -> Option<&RobotState> {
        self.states.get(&seq)
    }

    pub fn states(&self) -> usize {
        self.states.len()
    }

    /// Number of states the controller answered (with everything it publishes).
    pub fn complete_rows(&self) -> usize {
        self.states.keys().filter(|k| self.answered(k)).count()
    }

    /// Keeps the first `n` complete rows and the states between them: states before
    /// the first answered one (published before the controller heard) and after the
    /// `n`-th are dropped.
    pub fn keep_answered(&mut self, n: usize) {
        let answered: Vec<u64> = self.states.keys().copied().filter(|k| self.answered(k)).take(n).collect();
        let (Some(&first), Some(&last)) = (answered.first(), answered.last()) else { return };
        self.states.retain(|k, _| (first..=last).contains(k));
        self.telemetry.retain(|k, _| (first..=last).contains(k));
        self.references.retain(|k, _| (first..=last).contains(k));
        self.commands.retain(|k, _| (first..=last).contains(k));
    }

    /// Keeps the states up to `seq` and what answers them.
    pub fn keep_through(&mut self, seq: u64) {
        self.states.retain(|k, _| *k <= seq);
        self.telemetry.retain(|k, _| *k <= seq);
        self.references.retain(|k, _| *k <= seq);
        self.commands.retain(|k, _| *k <= seq);
    }

    /// Keeps the states stamped at or before `stamp_ns` and what answers them.
    pub fn keep_stamped_until(&mut self, stamp_ns: u64) {
        let Some(cut) = self.states.iter().find(|(_, s)| s.header.stamp_ns > stamp_ns).map(|(k, _)| *k) else {
            return;
        };
        self.states.retain(|k, _| *k < cut);
        self.telemetry.retain(|k, _| *k < cut);
        self.references.retain(|k, _| *k < cut);
        self.commands.retain(|k, _| *k < cut);
    }

    /// Whether state `seq` was answered: its command (or telemetry) and whatever else
    /// the controller publishes for a step are in.
    pub fn is_answered(&self, seq: u64) -> bool {
        self.answered(&seq)
    }

    /// The rows in step order, and what did not match.
    pub fn rows(&self) -> (Vec<Row>, Gaps) {
        let mut gaps = Gaps::default();
        let mut rows = Vec::with_capacity(self.states.len());
        for (seq, state) in &self.states {
            if !self.answered(seq) {
                gaps.unanswered_states += 1;
                continue;
            }
            let telemetry = self.telemetry.get(seq).copied();
            let command = self.applied(seq).map(|c| c.wheels);
            rows.push(Row {
                state: *state,
                command: command.or(telemetry.map(|t| t.wheels)).expect("an answered state has a command"),
                reference: self.references.get(seq).copied(),
                telemetry,
                time_s: telemetry.map_or(f64::NAN, |t| t.t_s),
                judged: None,
            });
        }
        let orphan = |seq: &u64| !self.states.contains_key(seq);
        gaps.orphan_outputs = (self.references.keys().filter(|s| orphan(s)).count()
            + self.telemetry.keys().filter(|s| orphan(s)).count()
            + self.commands.keys().filter(|s| orphan(s)).count()
            + self.early.keys().filter(|s| orphan(s)).count()) as u64;
        (rows, gaps)
    }
}

/// Telemetry of state `state_seq` with every computed value zero and nothing limited,
/// for tests to fill in what they look at.
#[cfg(test)]
pub(crate) fn zero_telemetry(header: proto::Header, kind: proto::ControllerKind, t_s: f64) -> ControllerTelemetry {
    ControllerTelemetry {
        header,
        state_seq: header.seq,
        kind,
        t_s,
        x_e_m: 0.0,
        y_e_m: 0.0,
        theta_e_rad: 0.0,
        s1: 0.0,
        s2: 0.0,
        k11: 0.0,
        k12: 0.0,
        k21: 0.0,
        k22: 0.0,
        beta1_hat: 0.0,
        beta2_hat: 0.0,
        v_m_s: 0.0,
        omega_rad_s: 0.0,
        wheels: WheelSpeeds::default(),
        guards: 0,
        horizon_s: 0.0,
        predicted_pose: proto::Pose::default(),
        limits_on: false,
        limit_factor: 1.0,
        unlimited: WheelSpeeds::default(),
    }
}

/// Why a trace file could not be read.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TraceError {
    #[error("the first line is not the trace header")]
    Header,
    #[error("line {line}: {found} fields, the header has {expected}")]
    FieldCount { line: usize, found: usize, expected: usize },
    #[error("line {line}: {value:?} is not a number")]
    NotANumber { line: usize, value: String },
}

/// A trace read back from its CSV text: one column per header field.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceTable {
    names: Vec<String>,
    columns: Vec<Vec<f64>>,
}

impl TraceTable {
    /// Reads CSV text written by [`to_csv`]; an empty field (a column the controller
    /// did not report) reads as NaN.
    pub fn parse(text: &str) -> Result<Self, TraceError> {
        let mut lines = text.lines();
        let header = lines.next().unwrap_or_default();
        let with_limits = format!("{TRACE_HEADER},{LIMIT_COLUMNS}");
        if header != TRACE_HEADER && header != with_limits {
            return Err(TraceError::Header);
        }
        let names: Vec<String> = header.split(',').map(str::to_owned).collect();
        let expected = names.len();
        let mut columns = vec![Vec::new(); expected];
        for (i, line) in lines.enumerate() {
            let line_no = i + 2;
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() != expected {
                return Err(TraceError::FieldCount { line: line_no, found: fields.len(), expected });
            }
            for (col, v) in columns.iter_mut().zip(fields) {
                if v.is_empty() {
                    col.push(f64::NAN);
                    continue;
                }
                col.push(v.parse().map_err(|_| TraceError::NotANumber { line: line_no, value: v.to_owned() })?);
            }
        }
        Ok(Self { names, columns })
    }

    /// The column of header field `name`, if there is one.
    pub fn col(&self, name: &str) -> Option<&[f64]> {
        let i = self.names.iter().position(|n| n == name)?;
        Some(&self.columns[i])
    }

    pub fn len(&self) -> usize {
        self.columns[0].len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seq_map_keeps_the_first_of_each_number_in_order_whatever_order_they_come_in() {
        let mut m = SeqMap::default();
        for (seq, v) in [(5, 'a'), (7, 'b'), (6, 'c'), (5, 'd'), (1, 'e'), (9, 'f'), (7, 'g')] {
            m.insert_first(seq, v);
        }
        let all: Vec<(u64, char)> = m.iter().map(|(k, v)| (*k, *v)).collect();
        assert_eq!(all, [(1, 'e'), (5, 'a'), (6, 'c'), (7, 'b'), (9, 'f')]);
        assert_eq!((m.get(&6), m.get(&8), m.contains_key(&9), m.len()), (Some(&'c'), None, true, 5));
        m.retain(|k, _| *k > 5);
        assert_eq!(m.keys().copied().collect::<Vec<_>>(), [6, 7, 9]);
        assert_eq!(m.values().copied().collect::<String>(), "cbf");
    }

    #[test]
    fn a_trace_reads_back_what_was_written() {
        let text = format!("{TRACE_HEADER}\n{}\n{}\n", ["0.5"; 22].join(","), ["-1e-7"; 22].join(","));
        let t = TraceTable::parse(&text).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t.col("k22"), Some(&[0.5, -1e-7][..]));
        assert_eq!(t.col("nope"), None);
        assert_eq!(TraceTable::parse("t,x\n1,2\n"), Err(TraceError::Header));
        let short = format!("{TRACE_HEADER}\n1,2\n");
        assert_eq!(TraceTable::parse(&short), Err(TraceError::FieldCount { line: 2, found: 2, expected: 22 }));
        let bad = format!("{TRACE_HEADER}\n{}x\n", ["1,"; 21].concat());
        assert_eq!(TraceTable::parse(&bad), Err(TraceError::NotANumber { line: 2, value: "x".into() }));
    }

    #[test]
    fn a_second_plant_or_a_status_of_another_sender_makes_the_record_untrusted() {
        use proto::{ClockKind, Header, Role, SimPhase};
        let plant = SenderId { role: Role::PlantSim, instance: 0 };
        let other = SenderId { role: Role::PlantSim, instance: 7 };
        let state = |seq, sender| {
            AnyMessage::State(RobotState {
                header: Header { seq, stamp_ns: seq, clock: ClockKind::Sim, sender },
                pose: proto::Pose { x_m: 0.0, y_m: 0.0, theta_rad: 0.0 },
                wheels: proto::WheelSpeeds::default(),
            })
        };
        let status = |sender| {
            AnyMessage::SimStatus(SimStatus {
                header: Header { seq: 0, stamp_ns: 0, clock: ClockKind::Sim, sender },
                phase: SimPhase::Finished,
                steps_done: 2,
                steps_total: 2,
                late_commands: 0,
                missing_commands: 0,
                rejected_commands: 0,
                malformed_messages: 0,
                latency: proto::LatencySummary::default(),
            })
        };
        let mut rec = Recorder::default();
        assert!(rec.ingest(&state(0, plant)) && rec.ingest(&status(plant)));
        assert_eq!(rec.untrusted(), None);
        assert!(!rec.ingest(&status(other)), "a status of another sender is not taken");
        assert_eq!(rec.foreign_reports, 1);
        assert!(rec.untrusted().unwrap().contains("another sender than the plant"));
        rec.ingest(&state(1, other));
        assert_eq!(rec.plant_changes, [PlantChange { at_seq: 1, from: plant, to: other }]);
        assert!(rec.untrusted().unwrap().contains("the plant changed during the run"), "{:?}", rec.untrusted());
    }

    #[test]
    fn the_plants_latest_bus_report_is_kept_and_anyone_elses_is_not_taken() {
        use proto::{BusStatus, ClockKind, Header, Role};
        let bridge = SenderId { role: Role::CanBridge, instance: 3 };
        let other = SenderId { role: Role::CanBridge, instance: 4 };
        let bus = |seq, sender, bus_off| {
            let header = Header { seq, stamp_ns: seq, clock: ClockKind::Monotonic, sender };
            AnyMessage::BusStatus(BusStatus { error_frames: bus_off, bus_off, ..BusStatus::clean(header) })
        };
        let mut rec = Recorder::default();
        assert!(rec.ingest(&bus(0, bridge, 0)) && rec.ingest(&bus(2, bridge, 1)));
        assert!(rec.ingest(&bus(1, bridge, 0)), "a late, older report is a message");
        assert_eq!(rec.bus.map(|b| (b.header.seq, b.bus_off)), Some((2, 1)), "the latest is kept");
        assert!(!rec.ingest(&bus(3, other, 0)), "a report of another sender is not taken");
        assert_eq!((rec.foreign_reports, rec.bus.map(|b| b.bus_off)), (1, Some(1)));
    }

    #[test]
    fn a_record_is_cut_after_a_state_or_at_a_stamp_with_what_answers_it() {
        use proto::{ClockKind, Header, Role};
        let plant = SenderId { role: Role::CanBridge, instance: 0 };
        let controller = SenderId { role: Role::Controller, instance: 0 };
        let mut rec = Recorder::default();
        for seq in 0..6u64 {
            let stamp_ns = 1000 + 20 * seq;
            rec.ingest(&AnyMessage::State(RobotState {
                header: Header { seq, stamp_ns, clock: ClockKind::Monotonic, sender: plant },
                pose: proto::Pose::default(),
                wheels: proto::WheelSpeeds::default(),
            }));
            rec.ingest(&AnyMessage::WheelCmd(WheelCommand {
                header: Header { seq, stamp_ns, clock: ClockKind::Monotonic, sender: controller },
                state_seq: seq,
                wheels: proto::WheelSpeeds::default(),
            }));
        }
        rec.keep_stamped_until(1059);
        assert_eq!((rec.states(), rec.rows().0.len()), (3, 3), "stamps 1000, 1020, 1040");
        assert!(!rec.is_answered(3), "the command of a state cut is gone too");
        rec.keep_through(1);
        assert_eq!(rec.rows().0.len(), 2);
        rec.keep_stamped_until(0);
        assert_eq!((rec.states(), rec.rows().0.len()), (0, 0));
    }

    /// A real-time plant's or a bridge's copies, by the plant side's clock: a command
    /// it got before it put the state is not the step's, though its copy came after
    /// the state's; one it got after is, though its copy came first.
    #[test]
    fn by_the_plant_sides_clock_a_command_got_before_its_state_is_not_the_steps() {
        use proto::{ClockKind, Header, Role};
        let plant = SenderId { role: Role::PlantSim, instance: 0 };
        let controller = SenderId { role: Role::Controller, instance: 0 };
        let state = |seq| {
            AnyMessage::State(RobotState {
                header: Header { seq, stamp_ns: seq, clock: ClockKind::Monotonic, sender: plant },
                pose: proto::Pose::default(),
                wheels: proto::WheelSpeeds::default(),
            })
        };
        let cmd = |seq, rad_s| {
            AnyMessage::WheelCmd(WheelCommand {
                header: Header { seq, stamp_ns: 0, clock: ClockKind::Monotonic, sender: controller },
                state_seq: seq,
                wheels: proto::WheelSpeeds { right_rad_s: rad_s, left_rad_s: rad_s },
            })
        };
        let mut rec = Recorder::default();
        // State 0 put at 100; a zero got at 50 (a pre-answer) whose copy comes after
        // the state's, then the answer got at 150.
        rec.ingest_at(&state(0), 100);
        rec.ingest_at(&cmd(0, 0.0), 50);
        rec.ingest_at(&cmd(0, 7.0), 150);
        // State 1 put at 200; its answer, got at 250, comes first.
        rec.ingest_at(&cmd(1, 8.0), 250);
        rec.ingest_at(&state(1), 200);
        // State 2 put at 300; only a pre-answer, got at 10: nothing after it, so the
        // copies' order stands in for the plant's, as in lockstep.
        rec.ingest_at(&cmd(2, 9.0), 10);
        rec.ingest_at(&state(2), 300);
        let applied: Vec<f64> = (0..3).map(|s| rec.applied(&s).unwrap().wheels.right_rad_s).collect();
        assert_eq!(applied, [7.0, 8.0, 9.0]);
        assert_eq!(rec.early_commands(), 1, "state 0's zero");
        // Without the plant side's times, the first copy is the step's.
        let mut plain = Recorder::default();
        plain.ingest(&state(0));
        plain.ingest(&cmd(0, 0.0));
        plain.ingest(&cmd(0, 7.0));
        assert_eq!(plain.applied(&0).unwrap().wheels.right_rad_s, 0.0);
        assert_eq!((plain.early_commands(), plain.duplicate_commands), (0, 1));
    }

    #[test]
    fn header_is_the_scenario_format() {
        // docs/src/model.md's column list, one name at a time.
        let names = [
            "t",
            "x",
            "y",
            "theta",
            "x_r",
            "y_r",
            "theta_r",
            "x_e",
            "y_e",
            "theta_e",
            "s1",
            "s2",
            "v",
            "omega",
            "omega_1",
            "omega_2",
            "beta1_hat",
            "beta2_hat",
            "k11",
            "k12",
            "k21",
            "k22",
        ];
        assert_eq!(TRACE_HEADER.split(',').collect::<Vec<_>>(), names);
    }
}
