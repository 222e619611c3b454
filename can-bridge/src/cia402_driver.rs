//! CANopen CiA 402 drives behind the motor-driver seam: [`Cia402Driver`] is one node
//! in profile velocity mode (or cyclic synchronous velocity), with one axis (a servo
//! drive per wheel) or two (the ZLAC8015D: sub-indices 1 and 2 of the per-axis
//! objects). docs/src/canopen.md ("The bridge's CiA 402 driver") describes it.
//!
//! The bring-up, one SDO at a time, in this order: NMT pre-operational; the heartbeat
//! producer time (0x1017); the drive's watch of the bridge, each write read back: its
//! heartbeat consumer (0x1016:01 = the bridge's node id << 16 | the consumer time in
//! ms); every PDO configured in the standard order (disable, count 0, entries, count,
//! enable) with the TPDOs' event timer and the RPDO's deadline (0x1400:05, read back);
//! the profile's own writes (the ZLAC8015D's synchronous update 0x200F = 1); the quick
//! stop option (0x605A); the abort connection option (0x6007, read back); NMT
//! start; the mode (0x6060), checked in 0x6061; zero targets; then the controlword
//! step by step (shutdown 6, switch on 7, enable operation 0xF), each step's statusword
//! read back, a fault reset as a rising edge of bit 7 where the drive is in FAULT, and
//! a check that the fault cleared. Any refusal (an SDO abort, a mode the drive does not
//! show, a statusword stuck in a state until the start-up timeout) faults the drive
//! with a message that names the node and the object, and nothing is driven.
//!
//! Driving is by RPDO (controlword 0xF and the targets), the drive's state and
//! encoders come back by TPDO; a lost heartbeat, a statusword leaving OPERATION
//! ENABLED, a FAULT or an EMCY fault the drive. A stop is zero, then disable operation;
//! an e-stop is a quick stop (then, once the drive stopped, disable voltage).
//!
//! Sans-IO: frames and time in, frames out.

use crate::canopen::cia402::{self, cw, State};
use crate::canopen::nmt::{self, HeartbeatConsumer, HeartbeatEvent, NmtCommand, NmtState};
use crate::canopen::pdo::{Entry, Mapping, Pdo};
use crate::canopen::sdo::{SdoClient, SdoError, SdoRequest};
use crate::canopen::{cob, emcy, NodeId, Object};
use crate::driver::{EncoderSample, FrameOutcome, MotorDriver};
use crate::frame::Frame;
use proto::{AxisFault, AxisPhase, AxisStatus};
use std::collections::VecDeque;

/// The unit of a drive's velocity objects (0x60FF, 0x606C).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VelocityUnit {
    Rpm,
    /// 0.1 rpm.
    DeciRpm,
    /// Encoder counts per second.
    CountsPerS,
}

impl VelocityUnit {
    /// Motor turns/s of one unit.
    pub fn turns_s(self, counts_per_turn: f64) -> f64 {
        match self {
            VelocityUnit::Rpm => 1.0 / 60.0,
            VelocityUnit::DeciRpm => 1.0 / 600.0,
            VelocityUnit::CountsPerS => 1.0 / counts_per_turn,
        }
    }
}

/// A node's drive, as the bridge config names it.
#[derive(Debug, Clone, PartialEq)]
pub struct Cia402Params {
    pub node: NodeId,
    /// 1, or 2 for two motors on the node (sub-indices 1 and 2).
    pub channels: u8,
    /// Encoder counts per motor turn (0x6064).
    pub counts_per_turn: f64,
    /// The unit of the target velocity (0x60FF).
    pub velocity_unit: VelocityUnit,
    /// The unit of the actual velocity (0x606C): the ZLAC8015D's is 0.1 rpm for
    /// targets in rpm.
    pub actual_velocity_unit: VelocityUnit,
    /// The heartbeat producer time written to 0x1017; three periods of silence are a loss.
    pub heartbeat_period_ns: u64,
    pub startup_timeout_ns: u64,
    pub sdo_timeout_ns: u64,
    pub sdo_attempts: u32,
    /// 0x6060: 3 profile velocity, 9 cyclic synchronous velocity.
    pub mode: i8,
    /// 0x605A: what the drive does on a quick stop (2: stop on the quick stop ramp,
    /// then SWITCH ON DISABLED).
    pub quick_stop_option: i16,
    pub rpdo: Mapping,
    pub tpdos: Vec<Mapping>,
    /// 0x1800+n:05, ms: how often the drive sends each TPDO.
    pub tpdo_event_timer_ms: u16,
    /// Writes of the profile's own, after the PDOs (the ZLAC8015D's 0x200F = 1).
    pub extra_writes: Vec<(Object, Vec<u8>)>,
    /// How the drive watches the bridge; `None` for a drive the config says has no
    /// heartbeat consumer (nothing is written, and nothing stops it if the bridge dies).
    pub watch: Option<DriveWatch>,
    /// The RPDO's deadline (0x1400+n:05), ms; 0: not written.
    pub rpdo_deadline_ms: u16,
}

/// What the bridge asks of a drive for the bridge's own death: a heartbeat consumer of
/// the bridge's heartbeat, and what to do when it falls silent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveWatch {
    /// The bridge's node id (its heartbeat is 0x700 + it).
    pub master: NodeId,
    /// 0x1016:01's time, ms.
    pub consumer_time_ms: u16,
    /// 0x6007.
    pub abort_option: i16,
}

/// The default mappings of a profile: `cia402` one axis on sub-index 0, `zlac8015d`
/// two motors on sub-indices 1 (left) and 2 (right) and the combined target 0x60FF:03.
pub fn default_mappings(node: NodeId, channels: u8) -> (Mapping, Vec<Mapping>) {
    let n = u16::from(node.get());
    let e = |index: u16, sub: u8, bits: u8| Entry { object: Object::new(index, sub), bits };
    let m = |pdo, cob: u16, entries| Mapping::new(pdo, cob + n, 0xFF, entries).expect("a valid default mapping");
    if channels == 2 {
        (
            m(Pdo::Rpdo(1), cob::RPDO1, vec![e(0x6040, 0, 16), e(0x60FF, 3, 32)]),
            vec![
                m(Pdo::Tpdo(1), cob::TPDO1, vec![e(0x606C, 1, 32), e(0x606C, 2, 32)]),
                m(Pdo::Tpdo(2), cob::TPDO2, vec![e(0x6064, 1, 32), e(0x6064, 2, 32)]),
                m(Pdo::Tpdo(3), cob::TPDO3, vec![e(0x6041, 0, 16)]),
            ],
        )
    } else {
        (
            m(Pdo::Rpdo(1), cob::RPDO1, vec![e(0x6040, 0, 16), e(0x60FF, 0, 32)]),
            vec![
                m(Pdo::Tpdo(1), cob::TPDO1, vec![e(0x606C, 0, 32), e(0x6064, 0, 32)]),
                m(Pdo::Tpdo(2), cob::TPDO2, vec![e(0x6041, 0, 16)]),
            ],
        )
    }
}

/// One step of a bring-up or a fault reset.
#[derive(Debug, Clone, PartialEq)]
enum Step {
    Nmt(NmtCommand),
    Write(Object, Vec<u8>),
    /// Read the object; it must hold these bytes (what it is, for the error).
    Check(Object, Vec<u8>, &'static str),
    /// Read the statusword and step towards OPERATION ENABLED (a fault reset first).
    Enable,
    /// Read the statusword: the fault reset must have cleared the fault.
    ResetCleared,
}

/// A CiA 402 drive of one node.
#[derive(Debug, Clone)]
pub struct Cia402Driver {
    p: Cia402Params,
    phase: AxisPhase,
    fault: AxisFault,
    code: u32,
    detail: Option<String>,
    sdo: SdoClient,
    heartbeat: HeartbeatConsumer,
    plan: VecDeque<Step>,
    /// The step whose SDO transfer is out.
    current: Option<Step>,
    /// A statusword read waits until then (the state did not change yet).
    retry_at_ns: Option<u64>,
    started_at_ns: u64,
    /// The latest statusword and the last controlword sent.
    statusword: Option<u16>,
    controlword: u16,
    fault_resets: u32,
    nmt_started: bool,
    /// An error of the drive's own (FAULT, an EMCY, a refused configuration): stays
    /// until a fault reset shows it cleared.
    latched: bool,
    /// After an e-stop: disable voltage is sent once the quick stop ended.
    estopped: bool,
    /// A fault reset was asked for, to start at the next timeout.
    reset_due: bool,
    /// Per axis: the latest raw position (counts) and its unwrapped sum, the velocity
    /// in turns/s, the encoder sample.
    raw_pos: [Option<i32>; 2],
    pos_counts: [i64; 2],
    vel_turns_s: [f64; 2],
    encoder: [Option<EncoderSample>; 2],
}

/// The objects of the drive's watch of the bridge (0x1016, 0x6007).
const WATCH_OBJECTS: [u16; 2] = [0x1016, 0x6007];
/// What a drive without them means, and the config's way to run it anyway.
const NO_WATCH_HINT: &str = "the drive cannot watch the bridge, so nothing would stop it if can-bridge died; \
     to run it anyway, set heartbeat_consumer = false on its [[wheel]]";

/// A statusword read again after this long when the state did not change yet.
const STATE_POLL_NS: u64 = 5_000_000;
/// Fault resets tried in one bring-up.
const FAULT_RESETS: u32 = 2;

fn state_name(sw: u16) -> String {
    match State::of_statusword(sw) {
        Some(s) => format!("{s:?}"),
        None => "no CiA 402 state".into(),
    }
}

impl Cia402Driver {
    pub fn new(p: Cia402Params) -> Self {
        let heartbeat = HeartbeatConsumer::new(p.node, 3 * p.heartbeat_period_ns);
        Self {
            sdo: SdoClient::new(p.node, p.sdo_timeout_ns, p.sdo_attempts),
            heartbeat,
            p,
            phase: AxisPhase::Offline,
            fault: AxisFault::None,
            code: 0,
            detail: None,
            plan: VecDeque::new(),
            current: None,
            retry_at_ns: None,
            started_at_ns: 0,
            statusword: None,
            controlword: 0,
            fault_resets: 0,
            nmt_started: false,
            latched: false,
            estopped: false,
            reset_due: false,
            raw_pos: [None; 2],
            pos_counts: [0; 2],
            vel_turns_s: [0.0; 2],
            encoder: [None; 2],
        }
    }

    /// The drive's state, by its latest statusword.
    pub fn drive_state(&self) -> Option<State> {
        self.statusword.and_then(State::of_statusword)
    }

    fn node(&self) -> u8 {
        self.p.node.get()
    }

    fn fail(&mut self, fault: AxisFault, code: u32, detail: String, latch: bool) {
        self.phase = AxisPhase::Fault;
        self.fault = fault;
        self.code = code;
        self.detail = Some(detail);
        self.latched |= latch;
        self.plan.clear();
        self.current = None;
        self.retry_at_ns = None;
        self.sdo = SdoClient::new(self.p.node, self.p.sdo_timeout_ns, self.p.sdo_attempts);
    }

    fn bring_up(&self) -> VecDeque<Step> {
        let w = |o: Object, d: Vec<u8>| Step::Write(o, d);
        let mut plan = VecDeque::new();
        plan.push_back(Step::Nmt(NmtCommand::EnterPreOperational));
        // A write read back: a drive that takes the write and keeps another value has
        // refused it as surely as one that aborts.
        let checked = |plan: &mut VecDeque<Step>, o: Object, d: Vec<u8>, what: &'static str| {
            plan.push_back(Step::Write(o, d.clone()));
            plan.push_back(Step::Check(o, d, what));
        };
        let hb_ms = (self.p.heartbeat_period_ns / 1_000_000).clamp(1, 65535) as u16;
        plan.push_back(w(cia402::HEARTBEAT_PRODUCER_TIME, hb_ms.to_le_bytes().to_vec()));
        if let Some(watch) = self.p.watch {
            let entry = cia402::consumer_entry(watch.master.get(), watch.consumer_time_ms);
            checked(&mut plan, cia402::CONSUMER_HEARTBEAT_TIME, entry.to_le_bytes().to_vec(), "the heartbeat consumer");
        }
        for m in std::iter::once(&self.p.rpdo).chain(&self.p.tpdos) {
            let mut writes = m.configuration();
            let enable = writes.pop().expect("the enable write");
            let comm = m.pdo.parameter_indices().0;
            let timer = match m.pdo {
                Pdo::Tpdo(_) => Some((self.p.tpdo_event_timer_ms, None)),
                Pdo::Rpdo(_) if self.p.rpdo_deadline_ms > 0 => {
                    Some((self.p.rpdo_deadline_ms, Some("the RPDO deadline")))
                }
                Pdo::Rpdo(_) => None,
            };
            for r in writes {
                if let SdoRequest::Download { object, data } = r {
                    plan.push_back(w(object, data));
                }
            }
            match timer {
                Some((ms, Some(what))) => checked(&mut plan, Object::new(comm, 5), ms.to_le_bytes().to_vec(), what),
                Some((ms, None)) => plan.push_back(w(Object::new(comm, 5), ms.to_le_bytes().to_vec())),
                None => {}
            }
            if let SdoRequest::Download { object, data } = enable {
                plan.push_back(w(object, data));
            }
        }
        for (o, d) in &self.p.extra_writes {
            plan.push_back(w(*o, d.clone()));
        }
        plan.push_back(w(cia402::QUICK_STOP_OPTION, self.p.quick_stop_option.to_le_bytes().to_vec()));
        if let Some(watch) = self.p.watch {
            let option = watch.abort_option.to_le_bytes().to_vec();
            checked(&mut plan, cia402::ABORT_CONNECTION_OPTION, option, "the abort connection option");
        }
        plan.push_back(Step::Nmt(NmtCommand::Start));
        plan.push_back(w(cia402::MODES_OF_OPERATION, vec![self.p.mode as u8]));
        plan.push_back(Step::Check(
            cia402::MODES_OF_OPERATION_DISPLAY,
            vec![self.p.mode as u8],
            "the mode of operation",
        ));
        for sub in self.subs() {
            plan.push_back(w(Object::new(0x60FF, sub), 0i32.to_le_bytes().to_vec()));
        }
        plan.push_back(Step::Enable);
        plan
    }

    /// The sub-index of each axis' objects.
    fn subs(&self) -> Vec<u8> {
        if self.p.channels == 2 {
            vec![1, 2]
        } else {
            vec![0]
        }
    }

    fn axis_of(&self, sub: u8) -> Option<usize> {
        match (self.p.channels, sub) {
            (2, 1 | 2) => Some(usize::from(sub - 1)),
            (1, 0) => Some(0),
            _ => None,
        }
    }

    /// Runs the plan until an SDO transfer is out or a wait is due.
    fn advance(&mut self, now_ns: u64, out: &mut Vec<Frame>) {
        if self.current.is_some() || self.retry_at_ns.is_some_and(|t| now_ns < t) {
            return;
        }
        self.retry_at_ns = None;
        while let Some(step) = self.plan.pop_front() {
            let req = match &step {
                Step::Nmt(c) => {
                    out.push(c.frame(Some(self.p.node)));
                    self.nmt_started = *c == NmtCommand::Start;
                    continue;
                }
                Step::Write(o, d) => {
                    if *o == cia402::CONTROLWORD {
                        self.controlword = u16::from_le_bytes([d[0], d[1]]);
                    }
                    SdoRequest::Download { object: *o, data: d.clone() }
                }
                Step::Check(o, ..) => SdoRequest::Upload { object: *o },
                Step::Enable | Step::ResetCleared => SdoRequest::Upload { object: cia402::STATUSWORD },
            };
            match self.sdo.start(req, now_ns) {
                Ok(f) => {
                    out.push(f);
                    self.current = Some(step);
                }
                Err(e) => self.fail(AxisFault::DriveError, 0, e.to_string(), false),
            }
            return;
        }
        if self.phase == AxisPhase::Starting {
            self.phase = AxisPhase::Ready;
            self.latched = false;
        }
    }

    /// A transfer ended.
    fn done(&mut self, result: Result<Vec<u8>, SdoError>, now_ns: u64, out: &mut Vec<Frame>) {
        let Some(step) = self.current.take() else { return };
        let data = match result {
            Ok(d) => d,
            Err(e) => {
                let (fault, code, latch) = match e {
                    SdoError::Aborted { code, .. } => (AxisFault::DriveError, code, true),
                    SdoError::Timeout { .. } => (AxisFault::StartupTimeout, 0, false),
                    _ => (AxisFault::DriveError, 0, false),
                };
                let why = match (&e, &step) {
                    (SdoError::Timeout { .. }, _) if self.heartbeat.state().is_none() => {
                        format!("{e}; no heartbeat either: does it boot (power, node id, bit rate)?")
                    }
                    (SdoError::Aborted { object, .. }, _) if object.index >= 0x1600 && object.index < 0x1C00 => {
                        format!("{e}: the PDO mapping is refused")
                    }
                    (SdoError::Aborted { object, .. }, _) if WATCH_OBJECTS.contains(&object.index) => {
                        format!("{e}: {}", NO_WATCH_HINT)
                    }
                    (SdoError::Aborted { object, .. }, _)
                        if (0x1400..0x1600).contains(&object.index) && object.sub == 5 =>
                    {
                        format!("{e}: the drive has no RPDO deadline; set canopen.rpdo_deadline_ms = 0")
                    }
                    _ => e.to_string(),
                };
                self.fail(fault, code, why, latch);
                return;
            }
        };
        match step {
            Step::Check(o, want, what) if data != want => {
                let hint = if WATCH_OBJECTS.contains(&o.index) { format!("; {NO_WATCH_HINT}") } else { String::new() };
                let detail = format!("{}: {what} in {o} is {data:02X?}, not {want:02X?}: refused{hint}", self.p.node);
                self.fail(AxisFault::DriveError, 0, detail, true);
                return;
            }
            Step::Enable | Step::ResetCleared if data.len() != 2 => {
                let detail =
                    format!("{}: statusword {} is {} bytes, not 2", self.p.node, cia402::STATUSWORD, data.len());
                self.fail(AxisFault::DriveError, 0, detail, false);
                return;
            }
            Step::Enable => {
                let sw = u16::from_le_bytes([data[0], data[1]]);
                self.enable_step(sw, now_ns);
            }
            Step::ResetCleared => {
                let sw = u16::from_le_bytes([data[0], data[1]]);
                self.statusword = Some(sw);
                if State::of_statusword(sw).is_some_and(|s| !s.is_fault()) {
                    self.latched = false;
                    if self.phase == AxisPhase::Fault {
                        self.phase = AxisPhase::Idle;
                        self.fault = AxisFault::None;
                    }
                } else if now_ns.saturating_sub(self.started_at_ns) < self.p.startup_timeout_ns {
                    self.plan.push_front(Step::ResetCleared);
                    self.retry_at_ns = Some(now_ns + STATE_POLL_NS);
                }
            }
            _ => {}
        }
        self.advance(now_ns, out);
    }

    /// The statusword `sw` came during the bring-up: the next controlword, or a wait.
    fn enable_step(&mut self, sw: u16, now_ns: u64) {
        let before = self.statusword.replace(sw);
        let state = State::of_statusword(sw);
        let w = |c: u16| Step::Write(cia402::CONTROLWORD, c.to_le_bytes().to_vec());
        match state {
            Some(State::OperationEnabled) => {}
            Some(State::Fault) if self.fault_resets < FAULT_RESETS => {
                self.fault_resets += 1;
                // The rising edge of bit 7, then the check that the fault cleared.
                self.plan.push_front(Step::Enable);
                self.plan.push_front(w(cw::FAULT_RESET));
                self.plan.push_front(w(cw::DISABLE_VOLTAGE));
            }
            Some(s) => match cia402::towards_operation_enabled(s) {
                Some(c) if before != Some(sw) || self.controlword != c => {
                    self.plan.push_front(Step::Enable);
                    self.plan.push_front(w(c));
                }
                // The drive has the command and did not move yet (or only waiting
                // helps): read again a little later, until the start-up timeout.
                _ => {
                    self.plan.push_front(Step::Enable);
                    self.retry_at_ns = Some(now_ns + STATE_POLL_NS);
                }
            },
            None => {
                self.plan.push_front(Step::Enable);
                self.retry_at_ns = Some(now_ns + STATE_POLL_NS);
            }
        }
    }

    /// The RPDO with this controlword and targets (units of the drive, per axis).
    fn rpdo(&self, controlword: u16, targets: &[i64]) -> Frame {
        let values: Vec<i64> = self
            .p
            .rpdo
            .entries
            .iter()
            .map(|e| match (e.object.index, e.object.sub) {
                (0x6040, 0) => i64::from(controlword),
                (0x60FF, 3) if self.p.channels == 2 => {
                    // Both motors in one word: the first (left) low, the second high.
                    let half = |v: i64| i64::from(v.clamp(i64::from(i16::MIN), i64::from(i16::MAX)) as i16 as u16);
                    half(targets[0]) | (half(targets[1]) << 16)
                }
                (0x60FF, s) => self.axis_of(s).map_or(0, |a| targets[a]),
                _ => 0,
            })
            .collect();
        Frame::data(self.p.rpdo.cob_id, &self.p.rpdo.pack(&values))
    }

    /// A raw expedited SDO write of the controlword (for stops while the PDOs may not
    /// run yet); its answer is not waited for.
    fn controlword_sdo(&self, c: u16) -> Frame {
        let [lo, hi] = c.to_le_bytes();
        let [ilo, ihi] = cia402::CONTROLWORD.index.to_le_bytes();
        Frame::data(cob::SDO_RX + u16::from(self.node()), &[0x2B, ilo, ihi, 0, lo, hi, 0, 0])
    }

    /// Leaves the bring-up (if any): the plan and its transfer are dropped.
    fn cancel(&mut self) {
        self.plan.clear();
        self.current = None;
        self.retry_at_ns = None;
        self.sdo = SdoClient::new(self.p.node, self.p.sdo_timeout_ns, self.p.sdo_attempts);
    }

    fn zeros(&self) -> Vec<i64> {
        vec![0; usize::from(self.p.channels)]
    }

    fn on_statusword(&mut self, sw: u16, out: &mut Vec<Frame>) {
        self.statusword = Some(sw);
        let state = State::of_statusword(sw);
        if state.is_some_and(State::is_fault) {
            self.latched = true;
        }
        // After the e-stop's quick stop, disable voltage once the drive has stopped: it
        // left QUICK STOP ACTIVE by itself (quick stop options 1–3), or stands still
        // in it (options 5–7 stay there). A statusword still showing OPERATION ENABLED
        // was sent before the drive took the quick stop: its ramp must not be cut short.
        let standstill = self.vel_turns_s[..usize::from(self.p.channels)].iter().all(|v| *v == 0.0);
        let stopped = match state {
            Some(State::QuickStopActive) => standstill,
            Some(State::OperationEnabled) | None => false,
            Some(_) => true,
        };
        if self.estopped && stopped && self.controlword != cw::DISABLE_VOLTAGE {
            self.controlword = cw::DISABLE_VOLTAGE;
            out.push(self.rpdo(cw::DISABLE_VOLTAGE, &self.zeros()));
        }
        if self.phase != AxisPhase::Ready {
            return;
        }
        match state {
            Some(State::OperationEnabled) => {}
            Some(s) if s.is_fault() => {
                let detail = format!("{}: statusword 0x{sw:04X} ({s:?}) in {}", self.p.node, cia402::STATUSWORD);
                let code = if self.code != 0 { self.code } else { u32::from(sw) };
                self.fail(AxisFault::DriveError, code, detail, true);
            }
            _ => {
                let detail = format!(
                    "{}: statusword 0x{sw:04X} ({}) in {}: the drive left OPERATION ENABLED",
                    self.p.node,
                    state_name(sw),
                    cia402::STATUSWORD
                );
                self.fail(AxisFault::LeftClosedLoop, u32::from(sw), detail, false);
            }
        }
    }

    /// A TPDO of this drive: statusword, velocities, positions. True if positions came.
    fn on_tpdo(&mut self, m: &Mapping, data: &[u8], now_ns: u64, out: &mut Vec<Frame>) -> Option<bool> {
        let values = m.unpack(data, |o| o.index != 0x6041).ok()?;
        let mut positions = false;
        let unit = self.p.actual_velocity_unit.turns_s(self.p.counts_per_turn);
        for (e, v) in m.entries.iter().zip(values) {
            match (e.object.index, self.axis_of(e.object.sub)) {
                (0x6041, _) => self.on_statusword(v as u16, out),
                (0x606C, Some(a)) => self.vel_turns_s[a] = v as f64 * unit,
                (0x6064, Some(a)) => {
                    let raw = v as i32;
                    if let Some(prev) = self.raw_pos[a] {
                        self.pos_counts[a] += i64::from(raw.wrapping_sub(prev));
                    } else {
                        self.pos_counts[a] = i64::from(raw);
                    }
                    self.raw_pos[a] = Some(raw);
                    let count = self.encoder[a].map_or(0, |s| s.count + 1);
                    self.encoder[a] = Some(EncoderSample {
                        pos_turns: self.pos_counts[a] as f64 / self.p.counts_per_turn,
                        vel_turns_s: self.vel_turns_s[a],
                        at_ns: now_ns,
                        count,
                    });
                    positions = true;
                }
                _ => {}
            }
        }
        Some(positions)
    }
}

impl MotorDriver for Cia402Driver {
    fn node_id(&self) -> u8 {
        self.node()
    }

    fn axes(&self) -> usize {
        usize::from(self.p.channels)
    }

    fn start(&mut self, now_ns: u64) -> Vec<Frame> {
        self.cancel();
        self.phase = AxisPhase::Starting;
        self.fault = AxisFault::None;
        self.code = 0;
        self.detail = None;
        self.started_at_ns = now_ns;
        self.fault_resets = 0;
        self.estopped = false;
        self.plan = self.bring_up();
        let mut out = Vec::new();
        self.advance(now_ns, &mut out);
        out
    }

    fn velocity(&mut self, motor_turns_s: &[f64]) -> Vec<Frame> {
        if self.phase != AxisPhase::Ready {
            return Vec::new();
        }
        let unit = self.p.velocity_unit.turns_s(self.p.counts_per_turn);
        let targets: Vec<i64> = (0..usize::from(self.p.channels))
            .map(|a| (motor_turns_s.get(a).copied().unwrap_or(0.0) / unit).round() as i64)
            .collect();
        self.controlword = cw::ENABLE_OPERATION;
        vec![self.rpdo(cw::ENABLE_OPERATION, &targets)]
    }

    fn stop(&mut self) -> Vec<Frame> {
        self.cancel();
        let was_ready = self.phase == AxisPhase::Ready;
        if self.phase != AxisPhase::Fault {
            self.phase = AxisPhase::Idle;
        }
        self.controlword = cw::DISABLE_OPERATION;
        let mut out = Vec::new();
        if self.nmt_started {
            // Zero while still enabled (a drive that ignores the rest stops), then
            // disable operation; a drive that was not enabled only gets the latter.
            if was_ready {
                out.push(self.rpdo(cw::ENABLE_OPERATION, &self.zeros()));
            }
            out.push(self.rpdo(cw::DISABLE_OPERATION, &self.zeros()));
        } else {
            out.push(self.controlword_sdo(cw::SHUTDOWN));
        }
        out
    }

    fn estop(&mut self) -> Vec<Frame> {
        self.cancel();
        if self.phase != AxisPhase::Fault {
            self.phase = AxisPhase::Idle;
        }
        self.estopped = true;
        self.controlword = cw::QUICK_STOP;
        // The quick stop by PDO and, as PDOs run only in OPERATIONAL, by SDO too.
        let mut out = Vec::new();
        if self.nmt_started {
            out.push(self.rpdo(cw::QUICK_STOP, &self.zeros()));
        }
        out.push(self.controlword_sdo(cw::QUICK_STOP));
        out
    }

    fn clear_errors(&mut self) -> Vec<Frame> {
        if !self.latched && self.phase != AxisPhase::Fault {
            return Vec::new();
        }
        self.cancel();
        let w = |c: u16| Step::Write(cia402::CONTROLWORD, c.to_le_bytes().to_vec());
        self.plan = VecDeque::from([w(cw::DISABLE_VOLTAGE), w(cw::FAULT_RESET), Step::ResetCleared]);
        self.estopped = false;
        // Time is not passed in here: the reset starts at the next timeout, at once.
        self.reset_due = true;
        Vec::new()
    }

    fn handle_frame(&mut self, frame: &Frame, now_ns: u64, out: &mut Vec<Frame>) -> FrameOutcome {
        let node = u16::from(self.node());
        if frame.id == cob::SDO_TX + node {
            let step = self.sdo.on_frame(frame, now_ns);
            out.extend(step.send);
            if let Some(done) = step.done {
                self.done(done, now_ns, out);
            }
            return FrameOutcome::Status;
        }
        if frame.id == cob::HEARTBEAT + node {
            return match nmt::decode_heartbeat(frame) {
                Some(Ok((_, state))) => {
                    let event = self.heartbeat.on_heartbeat(state, now_ns);
                    let ready = matches!(self.phase, AxisPhase::Ready | AxisPhase::Idle);
                    if ready && (event == Some(HeartbeatEvent::BootUp) || state != NmtState::Operational) {
                        let detail = format!("{}: NMT state {state:?} (heartbeat 0x{:03X})", self.p.node, frame.id);
                        self.nmt_started = false;
                        self.fail(AxisFault::LeftClosedLoop, 0, detail, false);
                    }
                    self.advance(now_ns, out);
                    FrameOutcome::Status
                }
                _ => FrameOutcome::Malformed,
            };
        }
        if frame.id == cob::EMCY + node {
            return match emcy::decode(frame) {
                Some(Ok(e)) if e.is_reset() => FrameOutcome::Status,
                Some(Ok(e)) => {
                    self.fail(AxisFault::DriveError, u32::from(e.code), e.to_string(), true);
                    FrameOutcome::Status
                }
                _ => FrameOutcome::Malformed,
            };
        }
        let Some(m) = self.p.tpdos.iter().find(|m| m.cob_id == frame.id && !frame.rtr).cloned() else {
            return FrameOutcome::NotMine;
        };
        match self.on_tpdo(&m, frame.payload(), now_ns, out) {
            Some(true) => FrameOutcome::Encoder,
            Some(false) => FrameOutcome::Status,
            None => FrameOutcome::Malformed,
        }
    }

    fn handle_timeout(&mut self, now_ns: u64, out: &mut Vec<Frame>) {
        if self.sdo.deadline_ns().is_some_and(|t| now_ns >= t) {
            let step = self.sdo.poll(now_ns);
            out.extend(step.send);
            if let Some(done) = step.done {
                self.done(done, now_ns, out);
            }
        }
        if let Some(HeartbeatEvent::Lost { silent_ns }) = self.heartbeat.poll(now_ns) {
            if matches!(self.phase, AxisPhase::Ready | AxisPhase::Idle | AxisPhase::Starting) {
                let detail = format!("{}: no heartbeat for {} ms", self.p.node, silent_ns / 1_000_000);
                self.fail(AxisFault::HeartbeatLost, 0, detail, false);
            }
        }
        if self.phase == AxisPhase::Starting && now_ns.saturating_sub(self.started_at_ns) > self.p.startup_timeout_ns {
            let detail = match self.statusword {
                Some(sw) => format!(
                    "{}: statusword 0x{sw:04X} stuck in {} ({}) after controlword 0x{:04X} ({})",
                    self.p.node,
                    state_name(sw),
                    cia402::STATUSWORD,
                    self.controlword,
                    cia402::CONTROLWORD
                ),
                None => format!("{}: not in OPERATION ENABLED within the start-up timeout", self.p.node),
            };
            self.fail(AxisFault::StartupTimeout, 0, detail, false);
        }
        if std::mem::take(&mut self.reset_due) {
            // The fault reset's check runs for at most the start-up timeout from now.
            self.started_at_ns = now_ns;
            self.advance(now_ns, out);
        }
        if self.retry_at_ns.is_some_and(|t| now_ns >= t) {
            self.advance(now_ns, out);
        }
    }

    fn poll_timeout(&self) -> Option<u64> {
        let startup = (self.phase == AxisPhase::Starting).then_some(self.started_at_ns + self.p.startup_timeout_ns + 1);
        let reset = self.reset_due.then_some(0);
        [self.sdo.deadline_ns(), self.heartbeat.deadline_ns(), startup, self.retry_at_ns, reset]
            .into_iter()
            .flatten()
            .min()
    }

    fn phase(&self) -> AxisPhase {
        self.phase
    }

    fn heard(&self, now_ns: u64) -> bool {
        self.heartbeat.age_ns(now_ns).is_some_and(|a| a <= 3 * self.p.heartbeat_period_ns)
    }

    fn healthy(&self, now_ns: u64) -> bool {
        !self.latched && self.heard(now_ns)
    }

    fn encoder(&self, axis: usize) -> Option<EncoderSample> {
        self.encoder.get(axis).copied().flatten()
    }

    fn status(&self, _axis: usize, now_ns: u64, wheel_speed_rad_s: f64) -> AxisStatus {
        let enabled = self.drive_state() == Some(State::OperationEnabled);
        AxisStatus {
            node_id: self.node(),
            phase: self.phase,
            fault: self.fault,
            axis_error: self.code,
            // As ODrive numbers it: 8 in control (OPERATION ENABLED), 1 otherwise.
            drive_state: if enabled { 8 } else { 1 },
            heartbeat_age_ns: self.heartbeat.age_ns(now_ns).unwrap_or(u64::MAX),
            wheel_speed_rad_s,
        }
    }

    fn fault_detail(&self) -> Option<String> {
        self.detail.clone()
    }
}
