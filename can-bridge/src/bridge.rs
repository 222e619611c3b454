//! The bridge loop's logic, sans-IO: wheel commands, CAN frames, e-stops and time in;
//! frames to send, robot states and drive status out.
//!
//! Safety is the bridge's own, independent of the drives' watchdogs (an ODrive's is fed
//! by any frame addressed to it, so a bridge that kept talking would hide a dead
//! controller): set-points are sent only when a fresh, valid command arrives, and
//!
//! * no fresh command for `cmd_timeout` → both wheels to zero, then idle (after
//!   start-up the axes hold zero in closed loop until the first command, for at most
//!   `startup_timeout`; only then, before any controller spoke, are zero set-points
//!   repeated);
//! * a stale command (answering a state published more than `max_command_age` ago), a
//!   non-finite one, or one from an unexpected sender → dropped and counted;
//! * a heartbeat missing for three periods or a drive error → every wheel stopped,
//!   reported in the status;
//! * an e-stop → Estop to every axis at once;
//! * with `operator_heartbeat_s` (the operator's dead-man, `rig estop --hold`): no
//!   command is applied while the operator's heartbeat is not heard, and a heartbeat
//!   missing for that long while driving engages the e-stop (latched: the operator's
//!   release resets it);
//! * the bus-off of a CAN controller (an error frame) → every wheel stopped, the axes
//!   reported `BusOff`; after the kernel reports the controller restarted, the next
//!   fresh command once every drive is heard again restarts the axes, as after a fault.
//!   Warnings, error passive and failed writes are counted in [`BusStatus`].
//!
//! A start-up that faults before both axes were ever ready (a heartbeat lost while
//! starting, a drive's watchdog tripped by a stalled bridge) is retried once every
//! drive is heard again, a second after the fault, at most five times: no controller
//! has driven the wheels yet, and the retry is the start-up sequence itself (which
//! clears the drives' errors, as the first one does).
//! Driving resumes only on fresh commands after the fault is gone: the next fresh
//! command once every drive is heard again and reports no error restarts the axes
//! (clear errors, velocity mode, closed loop), and set-points flow again when both
//! report closed loop. An error latched in a drive is gone only once cleared: an
//! e-stop *release* clears the drives' errors (the operator's reset); it starts
//! nothing by itself.
//!
//! Each of these situations is a variant of [`State`]; [`Mode`] is the coarse view
//! the drive status reports. The binary sleeps until [`Bridge::poll_timeout`].

use crate::bus::{BusEvent, BusMonitor};
use crate::canopen::nmt::{HeartbeatProducer, NmtState};
use crate::canopen::NodeId;
use crate::config::{BridgeConfig, WheelConfig};
use crate::driver::{FrameOutcome, MotorDriver};
use crate::frame::Frame;
use crate::odometry::Odometry;
use proto::{
    AxisFault, AxisPhase, BusState, BusStatus, ClockKind, DelayMeter, DriveStatus, Header, LoopDelay, RobotState, Role,
    SenderId, WheelCommand,
};
use std::collections::VecDeque;

/// While armed (axes ready, no command yet), zero set-points are repeated this often.
const HOLD_PERIOD_NS: u64 = 50_000_000;

/// A start-up that faulted before the bridge was ever ready is tried again this long
/// after the fault, once every drive is heard, this many times at most.
const START_RETRY_NS: u64 = 1_000_000_000;
const START_RETRIES: u32 = 5;

/// How many of the latest published states are remembered, to find the state a
/// command answers (and so its age).
const PUBLISHED_KEPT: usize = 256;

/// Why the wheels are stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    CommandTimeout,
    Fault,
    EStop,
}

/// What the bridge is doing, coarsely: [`State`] without its deadlines. `Driving`
/// covers armed (ready, holding zero until the first command) and driving; a release
/// from the e-stop is `Stopped(Fault)` until the next start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Axes starting; states are published once both were ready once.
    Starting,
    Driving,
    Stopped(StopReason),
}

/// The bridge's state machine, one variant per situation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// The start-up sequence is out; waiting for both axes in closed loop.
    Starting,
    /// Both axes ready and no command yet: zero held, re-sent at `next_hold_ns`, for
    /// at most the start-up timeout from `since_ns`.
    Armed { since_ns: u64, next_hold_ns: u64 },
    /// Forwarding fresh commands; the latest arrived at `last_fresh_ns`.
    Driving { last_fresh_ns: u64 },
    /// No fresh command in time (or shut down): wheels stopped; a fresh command
    /// restarts the axes once every drive is healthy.
    TimedOut,
    /// A drive faulted: wheels stopped; a fresh command restarts once every drive is
    /// healthy; before the bridge was ever ready, the start-up is retried from
    /// `retry_at_ns`.
    Faulted { retry_at_ns: u64 },
    /// E-stop engaged: every axis in Estop; nothing moves until released.
    EStopped,
    /// E-stop released, drives' errors cleared: a fresh command restarts once every
    /// drive is healthy.
    Released,
}

impl State {
    /// The coarse mode of this state.
    pub fn mode(self) -> Mode {
        match self {
            State::Starting => Mode::Starting,
            State::Armed { .. } | State::Driving { .. } => Mode::Driving,
            State::TimedOut => Mode::Stopped(StopReason::CommandTimeout),
            State::Faulted { .. } | State::Released => Mode::Stopped(StopReason::Fault),
            State::EStopped => Mode::Stopped(StopReason::EStop),
        }
    }

    /// Stopped, and restarted by a fresh command once every drive is healthy.
    fn restartable(self) -> bool {
        matches!(self, State::TimedOut | State::Faulted { .. } | State::Released)
    }
}

/// What one input produced.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Outputs {
    pub frames: Vec<Frame>,
    pub state: Option<RobotState>,
    pub status: Option<DriveStatus>,
    /// For an accepted command: how long ago the state it answers was published.
    pub command_age_ns: Option<u64>,
}

/// Counters published in [`DriveStatus`].
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Counters {
    pub applied: u64,
    pub stale: u64,
    pub non_finite: u64,
    pub foreign: u64,
    pub timeouts: u64,
    pub bus_errors: u64,
    pub malformed: u64,
    /// Commands dropped because the operator's heartbeat was not heard (a dead-man
    /// configured).
    pub no_operator: u64,
    /// Times the operator's heartbeat lapsed while driving, engaging the e-stop.
    pub operator_lapses: u64,
}

struct Wheel {
    cfg: WheelConfig,
    /// Its drive (an index into the bridge's drivers) and the axis of that drive.
    driver: usize,
    axis: usize,
    /// Last set-point sent, wheel rad/s, and when.
    sent: Option<(f64, u64)>,
}

impl Wheel {
    /// The set-point for `target` wheel rad/s within the wheel's speed and
    /// acceleration limits, in motor turns/s.
    fn limited(&mut self, target: f64, now_ns: u64) -> f64 {
        let mut v = target.clamp(-self.cfg.max_wheel_speed_rad_s, self.cfg.max_wheel_speed_rad_s);
        if let Some((prev, at)) = self.sent {
            let dv = self.cfg.max_wheel_accel_rad_s2 * (now_ns.saturating_sub(at) as f64 / 1e9);
            v = v.clamp(prev - dv, prev + dv);
        }
        self.sent = Some((v, now_ns));
        self.cfg.motor_turns_s(v)
    }
}

/// Which drive, and which of its axes, turns each wheel (right, left).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Seats {
    pub right: (usize, usize),
    pub left: (usize, usize),
}

/// The bridge core.
pub struct Bridge {
    cfg: BridgeConfig,
    wheels: [Wheel; 2],
    drivers: Vec<Box<dyn MotorDriver>>,
    id: SenderId,
    state: State,
    ever_ready: bool,
    start_retries: u32,
    controller: Option<SenderId>,
    odometry: Odometry,
    state_seq: u64,
    /// (seq, publication time) of the latest states.
    published: VecDeque<(u64, u64)>,
    status_seq: u64,
    next_status_ns: u64,
    counters: Counters,
    /// Loop delay of every applied command: from the arrival of the encoder frame that
    /// completed the state it answers to the set-point frames (docs/src/model.md).
    delay: DelayMeter,
    bus: BusMonitor,
    /// CANopen drives: the bridge's own heartbeat, which their consumers watch
    /// (0x1016): a bridge that dies, hangs or loses the bus falls silent, and each
    /// drive stops itself (0x6007).
    heartbeat: Option<HeartbeatProducer>,
    /// When the operator's heartbeat was last heard (with a dead-man configured).
    operator_seen_ns: Option<u64>,
}

impl Bridge {
    /// `right` and `left` are the two wheels' drivers (any [`MotorDriver`] of one axis).
    pub fn new(cfg: BridgeConfig, right: Box<dyn MotorDriver>, left: Box<dyn MotorDriver>, id: SenderId) -> Self {
        Self::with_drivers(cfg, vec![right, left], Seats { right: (0, 0), left: (1, 0) }, id)
    }

    /// The wheels on `drivers` as `seats` say: a drive of two axes (both motors on one
    /// node) turns both wheels.
    ///
    /// # Panics
    /// If a seat names a drive or an axis that is not there, or both wheels one axis.
    pub fn with_drivers(cfg: BridgeConfig, drivers: Vec<Box<dyn MotorDriver>>, seats: Seats, id: SenderId) -> Self {
        for (d, a) in [seats.right, seats.left] {
            assert!(d < drivers.len() && a < drivers[d].axes(), "seat ({d}, {a}) names no axis");
        }
        assert_ne!(seats.right, seats.left, "one axis for both wheels");
        let wheel = |cfg: &WheelConfig, (driver, axis)| Wheel { cfg: cfg.clone(), driver, axis, sent: None };
        let heartbeat = cfg.drive().is_canopen().then(|| {
            let node = NodeId::new(cfg.canopen.master_node_id).expect("a checked CANopen node id");
            HeartbeatProducer::new(node, cfg.canopen.master_heartbeat_period_ns)
        });
        Self {
            wheels: [wheel(&cfg.right, seats.right), wheel(&cfg.left, seats.left)],
            drivers,
            odometry: Odometry::new(cfg.geometry, cfg.start),
            cfg,
            id,
            state: State::Starting,
            ever_ready: false,
            start_retries: 0,
            controller: None,
            state_seq: 0,
            published: VecDeque::with_capacity(PUBLISHED_KEPT),
            status_seq: 0,
            next_status_ns: 0,
            counters: Counters::default(),
            delay: DelayMeter::new(),
            bus: BusMonitor::new(1, id),
            heartbeat,
            operator_seen_ns: None,
        }
    }

    /// The bridge's wheels are on `n` CAN interfaces (error frames name theirs by index).
    pub fn with_interfaces(mut self, n: usize) -> Self {
        self.bus = BusMonitor::new(n, self.id);
        self
    }

    pub fn mode(&self) -> Mode {
        self.state.mode()
    }

    pub fn state(&self) -> State {
        self.state
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Each axis' fault (right, left): why a `Stopped(Fault)` stopped.
    pub fn axis_faults(&self, now_ns: u64) -> [proto::AxisFault; 2] {
        [0, 1].map(|i| self.axis_status(i, now_ns, 0.0).fault)
    }

    /// What the drives say of their faults, in words (node and object), where they
    /// say more than the fault's kind.
    pub fn fault_details(&self) -> Vec<String> {
        self.drivers.iter().filter_map(|d| d.fault_detail()).collect()
    }

    fn axis_status(&self, wheel: usize, now_ns: u64, wheel_speed_rad_s: f64) -> proto::AxisStatus {
        let w = &self.wheels[wheel];
        let mut s = self.drivers[w.driver].status(w.axis, now_ns, wheel_speed_rad_s);
        if self.bus.is_off() {
            // Whatever the drive said last, nothing reaches it now.
            (s.phase, s.fault) = (AxisPhase::Fault, AxisFault::BusOff);
        }
        s
    }

    /// Sends the wheels' set-points (motor turns/s, right and left), each drive all of
    /// its axes' at once.
    fn send_velocities(&mut self, motor_turns_s: [f64; 2], out: &mut Vec<Frame>) {
        for (i, d) in self.drivers.iter_mut().enumerate() {
            let mut v = vec![0.0; d.axes()];
            for (w, m) in self.wheels.iter().zip(motor_turns_s) {
                if w.driver == i {
                    v[w.axis] = m;
                }
            }
            out.extend(d.velocity(&v));
        }
    }

    /// The start-up sequence of both axes.
    pub fn start(&mut self, now_ns: u64) -> Outputs {
        self.state = State::Starting;
        let mut out = Outputs::default();
        for w in &mut self.wheels {
            w.sent = None;
        }
        for d in &mut self.drivers {
            out.frames.extend(d.start(now_ns));
        }
        out
    }

    fn stop_all(&mut self, state: State, out: &mut Outputs) {
        let estop = state == State::EStopped;
        self.state = state;
        for w in &mut self.wheels {
            w.sent = None;
        }
        for d in &mut self.drivers {
            out.frames.extend(if estop { d.estop() } else { d.stop() });
        }
    }

    /// Whether `cmd` may drive: from the expected controller (or, with
    /// `accept_teleop`, a teleop sender, the first heard being latched like a
    /// controller), finite, and answering a state published no longer than
    /// `max_command_age` ago (counted otherwise). Its age if so.
    fn admit(&mut self, cmd: &WheelCommand, now_ns: u64) -> Option<u64> {
        let sender = cmd.header.sender;
        let expected = match (self.cfg.controller_instance, self.controller) {
            _ if sender.role == Role::Teleop && self.cfg.accept_teleop => self.controller.is_none_or(|c| c == sender),
            _ if sender.role != Role::Controller => false,
            (Some(i), _) => sender.instance == i,
            (None, Some(c)) => c == sender,
            (None, None) => true,
        };
        if !expected {
            self.counters.foreign += 1;
            return None;
        }
        if !cmd.wheels.is_finite() {
            self.counters.non_finite += 1;
            return None;
        }
        let published = self.published.iter().find(|(seq, _)| *seq == cmd.state_seq).map(|&(_, t)| t);
        match published {
            Some(t) if now_ns.saturating_sub(t) <= self.cfg.max_command_age_ns => {
                self.controller.get_or_insert(sender);
                Some(now_ns.saturating_sub(t))
            }
            _ => {
                self.counters.stale += 1;
                None
            }
        }
    }

    /// A wheel command from Zenoh.
    pub fn handle_command(&mut self, cmd: &WheelCommand, now_ns: u64) -> Outputs {
        let mut out = Outputs::default();
        let Some(age_ns) = self.admit(cmd, now_ns) else { return out };
        if self.operator_lapsed(now_ns) {
            // The dead-man: nothing is driven while the operator is not heard.
            self.counters.no_operator += 1;
            return out;
        }
        out.command_age_ns = Some(age_ns);
        match self.state {
            State::Armed { .. } | State::Driving { .. } => {
                self.state = State::Driving { last_fresh_ns: now_ns };
                let targets = [cmd.wheels.right_rad_s, cmd.wheels.left_rad_s];
                let [r, l] = &mut self.wheels;
                let motor = [r.limited(targets[0], now_ns), l.limited(targets[1], now_ns)];
                self.send_velocities(motor, &mut out.frames);
                self.counters.applied += 1;
                // The set-points are written as this call returns, at `now_ns`.
                self.delay.record(age_ns);
            }
            s if s.restartable() && !self.bus.is_off() && self.drivers.iter().all(|d| d.healthy(now_ns)) => {
                out.frames = self.start(now_ns).frames;
            }
            _ => {}
        }
        out
    }

    /// An e-stop message: engaged stops everything at once. Released clears the
    /// drives' latched errors (the operator's reset) and allows a restart on the next
    /// fresh command; it does not start anything by itself.
    pub fn handle_estop(&mut self, engaged: bool, now_ns: u64) -> Outputs {
        let mut out = Outputs::default();
        if engaged {
            if self.state != State::EStopped {
                self.stop_all(State::EStopped, &mut out);
            }
        } else if self.state == State::EStopped || self.state.restartable() {
            self.state = State::Released;
            for d in &mut self.drivers {
                out.frames.extend(d.clear_errors());
            }
        }
        out.status = Some(self.status(now_ns));
        out
    }

    /// The operator's heartbeat (`rig estop --hold`), on its own key: engaged engages
    /// the e-stop as [`Bridge::handle_estop`] does; otherwise it says the operator is
    /// there (it never releases the e-stop).
    pub fn handle_operator_heartbeat(&mut self, engaged: bool, now_ns: u64) -> Outputs {
        if engaged {
            return self.handle_estop(true, now_ns);
        }
        self.operator_seen_ns = Some(now_ns);
        Outputs::default()
    }

    /// A dead-man is configured and the operator's heartbeat is not heard: never yet,
    /// or not for `operator_heartbeat_s`.
    fn operator_lapsed(&self, now_ns: u64) -> bool {
        match (self.cfg.operator_heartbeat_ns, self.operator_seen_ns) {
            (None, _) => false,
            (Some(_), None) => true,
            (Some(t), Some(seen)) => now_ns.saturating_sub(seen) > t,
        }
    }

    /// Stops every wheel (zero, then idle), e.g. when the bridge shuts down.
    pub fn stop_now(&mut self) -> Outputs {
        let mut out = Outputs::default();
        self.stop_all(State::TimedOut, &mut out);
        out
    }

    /// A frame the binary could not write (a full TX queue, an interface down):
    /// counted, in the drive status's `bus_errors` and [`BusStatus`]'s `tx_failures`.
    pub fn count_bus_error(&mut self) {
        self.bus.on_tx_failure();
        self.counters.bus_errors = self.bus.errors();
    }

    /// A CAN error frame on interface `interface` (its class bits and data, as
    /// `linux/can/error.h` lays them out). Bus-off stops every wheel at once; a
    /// restart lets a fresh command start the axes again once every drive is heard.
    /// Returns the frames to send (the stop, which a bus-off controller may not send:
    /// the drives' own watchdogs and heartbeat consumers then stop the wheels), and the
    /// status if the state changed, with what changed.
    pub fn handle_bus_error(
        &mut self,
        interface: usize,
        class_bits: u32,
        data: &[u8],
        now_ns: u64,
    ) -> (Outputs, Vec<BusEvent>) {
        let mut out = Outputs::default();
        let events = self.bus.on_error_frame(interface, class_bits, data);
        self.counters.bus_errors = self.bus.errors();
        let off = events.iter().any(|e| matches!(e, BusEvent::State { to: BusState::BusOff, .. }));
        if off && !matches!(self.state, State::EStopped) {
            self.stop_all(State::Faulted { retry_at_ns: now_ns + START_RETRY_NS }, &mut out);
        }
        if !events.is_empty() {
            out.status = Some(self.status(now_ns));
            self.next_status_ns = now_ns + self.cfg.status_period_ns;
        }
        (out, events)
    }

    /// The bus's state and counts, published with each status.
    pub fn bus_status(&mut self, now_ns: u64) -> BusStatus {
        self.bus.status(now_ns)
    }

    /// A frame from the bus. A new pair of encoder estimates advances the odometry and,
    /// once the axes were ready, is published as a robot state.
    pub fn handle_frame(&mut self, frame: &Frame, now_ns: u64) -> Outputs {
        let mut out = Outputs::default();
        let mut encoder = false;
        for d in &mut self.drivers {
            match d.handle_frame(frame, now_ns, &mut out.frames) {
                FrameOutcome::Encoder => encoder = true,
                FrameOutcome::Malformed => self.counters.malformed += 1,
                _ => {}
            }
        }
        if encoder {
            out.state = self.odometry(now_ns);
        }
        out
    }

    fn odometry(&mut self, now_ns: u64) -> Option<RobotState> {
        let sample = |w: &Wheel| self.drivers[w.driver].encoder(w.axis);
        let samples = [sample(&self.wheels[0])?, sample(&self.wheels[1])?];
        let advanced = self.odometry.update([&self.wheels[0].cfg, &self.wheels[1].cfg], samples);
        if !advanced || !self.ever_ready {
            return None;
        }
        let header = Header { seq: self.state_seq, stamp_ns: now_ns, clock: ClockKind::Monotonic, sender: self.id };
        self.state_seq += 1;
        if self.published.len() == PUBLISHED_KEPT {
            self.published.pop_front();
        }
        self.published.push_back((header.seq, now_ns));
        Some(RobotState { header, pose: self.odometry.pose().into(), wheels: self.odometry.wheel_speeds().into() })
    }

    /// Lets time pass: start-up completion, heartbeat loss, drive faults, the command
    /// timeout, and the periodic status.
    pub fn poll(&mut self, now_ns: u64) -> Outputs {
        let mut out = Outputs::default();
        if let Some(f) = self.heartbeat.as_mut().and_then(|h| h.poll(NmtState::Operational, now_ns)) {
            out.frames.push(f);
        }
        for d in &mut self.drivers {
            d.handle_timeout(now_ns, &mut out.frames);
        }
        if self.transition(now_ns, &mut out) {
            out.status = Some(self.status(now_ns));
        }
        if out.status.is_none() && now_ns >= self.next_status_ns {
            out.status = Some(self.status(now_ns));
        }
        if out.status.is_some() {
            self.next_status_ns = now_ns + self.cfg.status_period_ns;
        }
        out
    }

    /// The state change time and the axes call for, if any (true if the state changed).
    fn transition(&mut self, now_ns: u64, out: &mut Outputs) -> bool {
        let faulted = self.drivers.iter().any(|d| d.phase() == AxisPhase::Fault);
        match self.state {
            State::Faulted { .. } | State::EStopped | State::Released => {}
            _ if faulted => {
                self.stop_all(State::Faulted { retry_at_ns: now_ns + START_RETRY_NS }, out);
                return true;
            }
            _ => {}
        }
        if matches!(self.state, State::Driving { .. }) && self.operator_lapsed(now_ns) {
            self.counters.operator_lapses += 1;
            self.stop_all(State::EStopped, out);
            return true;
        }
        match self.state {
            State::Faulted { retry_at_ns } if self.may_retry_start(retry_at_ns, now_ns) => {
                self.start_retries += 1;
                out.frames.extend(self.start(now_ns).frames);
                true
            }
            State::Starting if self.drivers.iter().all(|d| d.phase() == AxisPhase::Ready) => {
                self.ever_ready = true;
                // Armed: holding zero in closed loop until the first fresh command (at
                // most the start-up timeout); the command timeout runs from then on.
                self.state = State::Armed { since_ns: now_ns, next_hold_ns: 0 };
                true
            }
            State::Armed { since_ns, .. } | State::Driving { last_fresh_ns: since_ns }
                if now_ns.saturating_sub(since_ns) > self.timeout_ns() =>
            {
                self.counters.timeouts += 1;
                self.stop_all(State::TimedOut, out);
                true
            }
            // Armed and no controller heard yet: hold zero, keeping the drives' own
            // watchdogs fed (there is no controller whose death this could hide).
            State::Armed { since_ns, next_hold_ns } if now_ns >= next_hold_ns => {
                self.state = State::Armed { since_ns, next_hold_ns: now_ns + HOLD_PERIOD_NS };
                self.send_velocities([0.0, 0.0], &mut out.frames);
                false
            }
            _ => false,
        }
    }

    /// The start-up failed for good: the bridge was never ready and is faulted, with
    /// no start-up retry left, or with a drive not heard for the start-up timeout
    /// since the fault. (A bridge on a robot waits for its drives; `rig hil` ends the
    /// run with the drives' errors instead.)
    pub fn start_failed(&self, now_ns: u64) -> bool {
        let State::Faulted { retry_at_ns } = self.state else { return false };
        let faulted_at = retry_at_ns.saturating_sub(START_RETRY_NS);
        let unheard = !self.all_heard(now_ns) && now_ns > faulted_at + self.cfg.startup_timeout_ns;
        !self.ever_ready && (self.start_retries >= START_RETRIES || unheard)
    }

    /// A start-up that faulted before the bridge was ever ready is retried, a few
    /// times, once every drive is heard again.
    fn may_retry_start(&self, retry_at_ns: u64, now_ns: u64) -> bool {
        self.start_retry_left() && now_ns >= retry_at_ns && !self.bus.is_off() && self.all_heard(now_ns)
    }

    /// The bridge was never ready and has start-up retries left.
    fn start_retry_left(&self) -> bool {
        !self.ever_ready && self.start_retries < START_RETRIES
    }

    fn all_heard(&self, now_ns: u64) -> bool {
        self.drivers.iter().all(|d| d.heard(now_ns))
    }

    /// The command timeout of the current state: the start-up timeout while armed.
    fn timeout_ns(&self) -> u64 {
        match self.state {
            State::Armed { .. } => self.cfg.startup_timeout_ns,
            _ => self.cfg.cmd_timeout_ns,
        }
    }

    /// The earliest time from `now_ns` on that [`Bridge::poll`] has something to do
    /// (a status, a held zero, a timeout, a start-up retry, an axis' heartbeat or
    /// start-up deadline); the binary sleeps until then. Inputs (frames, commands,
    /// e-stops) can change it: poll after each, then ask again.
    pub fn poll_timeout(&self, now_ns: u64) -> u64 {
        let state_due = match self.state {
            State::Armed { since_ns, next_hold_ns } => Some(next_hold_ns.min(since_ns + self.timeout_ns() + 1)),
            State::Driving { last_fresh_ns } => {
                let dead_man = match (self.cfg.operator_heartbeat_ns, self.operator_seen_ns) {
                    (Some(t), Some(seen)) => seen + t + 1,
                    _ => u64::MAX,
                };
                Some((last_fresh_ns + self.timeout_ns() + 1).min(dead_man))
            }
            // Due once every drive is heard: until then a heartbeat frame brings it.
            State::Faulted { retry_at_ns }
                if self.start_retry_left() && (now_ns < retry_at_ns || self.all_heard(now_ns)) =>
            {
                Some(retry_at_ns)
            }
            _ => None,
        };
        let axes = self.drivers.iter().filter_map(|d| d.poll_timeout());
        let heartbeat = self.heartbeat.as_ref().map(HeartbeatProducer::deadline_ns);
        axes.chain(state_due).chain(heartbeat).fold(self.next_status_ns, u64::min)
    }

    /// The loop delay measured so far (published with each status).
    /// The COB-ID of the bridge's own heartbeat, if it sends one (CANopen drives): a
    /// frame for every interface.
    pub fn heartbeat_cob_id(&self) -> Option<u16> {
        self.heartbeat.as_ref().map(|h| crate::canopen::cob::HEARTBEAT + u16::from(h.node().get()))
    }

    pub fn loop_delay(&mut self, now_ns: u64) -> LoopDelay {
        let header = Header { seq: 0, stamp_ns: now_ns, clock: ClockKind::Monotonic, sender: self.id };
        self.delay.message(header)
    }

    /// The current drive status.
    pub fn status(&mut self, now_ns: u64) -> DriveStatus {
        let header = Header { seq: self.status_seq, stamp_ns: now_ns, clock: ClockKind::Monotonic, sender: self.id };
        self.status_seq += 1;
        let speeds = self.odometry.wheel_speeds();
        let c = self.counters;
        DriveStatus {
            header,
            right: self.axis_status(0, now_ns, speeds.right_rad_s),
            left: self.axis_status(1, now_ns, speeds.left_rad_s),
            driving: self.mode() == Mode::Driving,
            estop_engaged: self.state == State::EStopped,
            commands_applied: c.applied,
            commands_stale: c.stale,
            commands_non_finite: c.non_finite,
            commands_foreign: c.foreign,
            command_timeouts: c.timeouts,
            bus_errors: c.bus_errors,
            malformed_frames: c.malformed,
        }
    }
}
