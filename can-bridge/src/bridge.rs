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
//! * an e-stop → Estop to every axis at once.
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
//! e-stop *release* clears the drives' errors (the operator's reset).

use crate::config::{BridgeConfig, WheelConfig};
use crate::driver::{FrameOutcome, MotorDriver};
use crate::frame::Frame;
use kinematics::{rk4_step, Pose, WheelSpeeds};
use nalgebra::Vector3;
use proto::{AxisPhase, ClockKind, DriveStatus, Header, RobotState, Role, SenderId, WheelCommand};
use std::collections::VecDeque;

/// While armed (axes ready, no command yet), zero set-points are repeated this often.
const HOLD_PERIOD_NS: u64 = 50_000_000;

/// A start-up that faulted before the bridge was ever ready is tried again this long
/// after the fault, once every drive is heard, this many times at most.
const START_RETRY_NS: u64 = 1_000_000_000;
const START_RETRIES: u32 = 5;

/// Why the wheels are stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    CommandTimeout,
    Fault,
    EStop,
}

/// What the bridge is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Axes starting; states are published once both were ready once.
    Starting,
    Driving,
    Stopped(StopReason),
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
}

struct Wheel {
    cfg: WheelConfig,
    axis: Box<dyn MotorDriver>,
    /// Last set-point sent, wheel rad/s, and when.
    sent: Option<(f64, u64)>,
    /// Encoder estimate used by the last odometry step.
    used: Option<crate::driver::EncoderSample>,
}

/// The bridge core.
pub struct Bridge {
    cfg: BridgeConfig,
    wheels: [Wheel; 2],
    id: SenderId,
    mode: Mode,
    ever_ready: bool,
    estop: bool,
    controller: Option<SenderId>,
    last_fresh_ns: Option<u64>,
    armed_at_ns: u64,
    next_hold_ns: u64,
    retry_start_ns: u64,
    start_retries: u32,
    pose: Vector3<f64>,
    odom_wheels: WheelSpeeds,
    state_seq: u64,
    published: VecDeque<(u64, u64)>,
    status_seq: u64,
    next_status_ns: u64,
    counters: Counters,
}

impl Bridge {
    /// `right` and `left` are the two axes' drivers (any [`MotorDriver`]).
    pub fn new(cfg: BridgeConfig, right: Box<dyn MotorDriver>, left: Box<dyn MotorDriver>, id: SenderId) -> Self {
        let wheel = |cfg: &WheelConfig, axis| Wheel { cfg: cfg.clone(), axis, sent: None, used: None };
        Self {
            wheels: [wheel(&cfg.right, right), wheel(&cfg.left, left)],
            pose: cfg.start.to_vector(),
            cfg,
            id,
            mode: Mode::Starting,
            ever_ready: false,
            estop: false,
            controller: None,
            last_fresh_ns: None,
            armed_at_ns: 0,
            next_hold_ns: 0,
            retry_start_ns: 0,
            start_retries: 0,
            odom_wheels: WheelSpeeds::ZERO,
            state_seq: 0,
            published: VecDeque::with_capacity(256),
            status_seq: 0,
            next_status_ns: 0,
            counters: Counters::default(),
        }
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Each axis' fault (right, left): why a `Stopped(Fault)` stopped.
    pub fn axis_faults(&self, now_ns: u64) -> [proto::AxisFault; 2] {
        [self.wheels[0].axis.status(now_ns, 0.0).fault, self.wheels[1].axis.status(now_ns, 0.0).fault]
    }

    /// The start-up sequence of both axes.
    pub fn start(&mut self, now_ns: u64) -> Outputs {
        self.mode = Mode::Starting;
        let mut out = Outputs::default();
        for w in &mut self.wheels {
            w.sent = None;
            out.frames.extend(w.axis.start(now_ns));
        }
        out
    }

    fn stop_all(&mut self, why: StopReason, out: &mut Outputs) {
        self.mode = Mode::Stopped(why);
        for w in &mut self.wheels {
            w.sent = None;
            out.frames.extend(if why == StopReason::EStop { w.axis.estop() } else { w.axis.stop() });
        }
    }

    /// A wheel command from Zenoh.
    pub fn handle_command(&mut self, cmd: &WheelCommand, now_ns: u64) -> Outputs {
        let mut out = Outputs::default();
        let sender = cmd.header.sender;
        let expected = match (self.cfg.controller_instance, self.controller) {
            _ if sender.role != Role::Controller => false,
            (Some(i), _) => sender.instance == i,
            (None, Some(c)) => c == sender,
            (None, None) => true,
        };
        if !expected {
            self.counters.foreign += 1;
            return out;
        }
        if !cmd.wheels.is_finite() {
            self.counters.non_finite += 1;
            return out;
        }
        let published = self.published.iter().find(|(seq, _)| *seq == cmd.state_seq).map(|&(_, t)| t);
        if published.is_none_or(|t| now_ns.saturating_sub(t) > self.cfg.max_command_age_ns) {
            self.counters.stale += 1;
            return out;
        }
        self.controller.get_or_insert(sender);
        self.last_fresh_ns = Some(now_ns);
        out.command_age_ns = published.map(|t| now_ns - t);
        match self.mode {
            Mode::Driving => {
                let targets = [cmd.wheels.right_rad_s, cmd.wheels.left_rad_s];
                for (w, target) in self.wheels.iter_mut().zip(targets) {
                    let mut v = target.clamp(-w.cfg.max_wheel_speed_rad_s, w.cfg.max_wheel_speed_rad_s);
                    if let Some((prev, at)) = w.sent {
                        let dv = w.cfg.max_wheel_accel_rad_s2 * (now_ns.saturating_sub(at) as f64 / 1e9);
                        v = v.clamp(prev - dv, prev + dv);
                    }
                    out.frames.extend(w.axis.velocity(w.cfg.motor_turns_s(v)));
                    w.sent = Some((v, now_ns));
                }
                self.counters.applied += 1;
            }
            // A fresh command after a stop: restart once every drive is healthy again.
            Mode::Stopped(StopReason::CommandTimeout | StopReason::Fault)
                if self.wheels.iter().all(|w| w.axis.healthy(now_ns)) =>
            {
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
            if !self.estop {
                self.estop = true;
                self.stop_all(StopReason::EStop, &mut out);
            }
        } else {
            self.estop = false;
            if matches!(self.mode, Mode::Stopped(_)) {
                self.mode = Mode::Stopped(StopReason::Fault);
                for w in &mut self.wheels {
                    out.frames.extend(w.axis.clear_errors());
                }
            }
        }
        out.status = Some(self.status(now_ns));
        out
    }

    /// Stops every wheel (zero, then idle), e.g. when the bridge shuts down.
    pub fn stop_now(&mut self) -> Outputs {
        let mut out = Outputs::default();
        self.stop_all(StopReason::CommandTimeout, &mut out);
        out
    }

    /// A CAN error frame or a failed write: counted.
    pub fn count_bus_error(&mut self) {
        self.counters.bus_errors += 1;
    }

    /// A frame from the bus.
    pub fn handle_frame(&mut self, frame: &Frame, now_ns: u64) -> Outputs {
        let mut out = Outputs::default();
        let mut encoder = false;
        for w in &mut self.wheels {
            match w.axis.handle_frame(frame, now_ns) {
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

    /// Odometry: when both axes delivered a new estimate, integrate model (2) over the
    /// wheel angles turned since the previous pair (from the encoder *positions*).
    /// Over an interval of constant wheel speeds the pose change depends only on the
    /// angles turned, not on how long it took: model (2) is linear in the wheel speeds,
    /// so RK4 over a unit interval with the angle increments as "speeds" is RK4 over
    /// the true interval with the true speeds. The arrival times of the frames, which
    /// carry bus and scheduling jitter, do not enter; and the positions see a set-point
    /// change inside the interval, which the velocity estimate at either end does not.
    fn odometry(&mut self, now_ns: u64) -> Option<RobotState> {
        let samples = [self.wheels[0].axis.encoder()?, self.wheels[1].axis.encoder()?];
        if self.wheels.iter().zip(&samples).any(|(w, s)| w.used.is_some_and(|u| u.count == s.count)) {
            return None;
        }
        let mut turned_rad = [0.0; 2];
        let mut have_interval = true;
        for (i, (w, s)) in self.wheels.iter_mut().zip(&samples).enumerate() {
            match w.used {
                Some(prev) => turned_rad[i] = w.cfg.wheel_rad(s.pos_turns - prev.pos_turns),
                None => have_interval = false,
            }
            w.used = Some(*s);
        }
        if have_interval {
            let g = self.cfg.geometry;
            let per_unit = WheelSpeeds { right_rad_s: turned_rad[0], left_rad_s: turned_rad[1] };
            self.pose = rk4_step(&self.pose, 0.0, 1.0, |_, p| g.pose_rate_from_wheels(p, per_unit));
        }
        self.odom_wheels = WheelSpeeds {
            right_rad_s: self.wheels[0].cfg.wheel_rad_s(samples[0].vel_turns_s),
            left_rad_s: self.wheels[1].cfg.wheel_rad_s(samples[1].vel_turns_s),
        };
        if !self.ever_ready {
            return None;
        }
        let header = Header { seq: self.state_seq, stamp_ns: now_ns, clock: ClockKind::Monotonic, sender: self.id };
        self.state_seq += 1;
        if self.published.len() == self.published.capacity() {
            self.published.pop_front();
        }
        self.published.push_back((header.seq, now_ns));
        Some(RobotState { header, pose: Pose::from_vector(self.pose).into(), wheels: self.odom_wheels.into() })
    }

    /// Lets time pass: start-up completion, heartbeat loss, drive faults, the command
    /// timeout, and the periodic status.
    pub fn poll(&mut self, now_ns: u64) -> Outputs {
        let mut out = Outputs::default();
        for w in &mut self.wheels {
            w.axis.handle_timeout(now_ns);
        }
        let faulted = self.wheels.iter().any(|w| w.axis.phase() == AxisPhase::Fault);
        match self.mode {
            _ if faulted && !matches!(self.mode, Mode::Stopped(StopReason::Fault | StopReason::EStop)) => {
                self.stop_all(StopReason::Fault, &mut out);
                self.retry_start_ns = now_ns + START_RETRY_NS;
                out.status = Some(self.status(now_ns));
            }
            Mode::Stopped(StopReason::Fault)
                if !self.ever_ready
                    && !self.estop
                    && self.start_retries < START_RETRIES
                    && now_ns >= self.retry_start_ns
                    && self.wheels.iter().all(|w| w.axis.heard(now_ns)) =>
            {
                self.start_retries += 1;
                out.frames = self.start(now_ns).frames;
                out.status = Some(self.status(now_ns));
            }
            Mode::Starting if self.wheels.iter().all(|w| w.axis.phase() == AxisPhase::Ready) => {
                self.mode = Mode::Driving;
                self.ever_ready = true;
                // Armed: holding zero in closed loop until the first fresh command (at
                // most the start-up timeout); the command timeout runs from then on.
                self.armed_at_ns = now_ns;
                self.last_fresh_ns = None;
                out.status = Some(self.status(now_ns));
            }
            Mode::Driving
                if match self.last_fresh_ns {
                    Some(t) => now_ns.saturating_sub(t) > self.cfg.cmd_timeout_ns,
                    None => now_ns.saturating_sub(self.armed_at_ns) > self.cfg.startup_timeout_ns,
                } =>
            {
                self.counters.timeouts += 1;
                self.stop_all(StopReason::CommandTimeout, &mut out);
                out.status = Some(self.status(now_ns));
            }
            // Armed and no controller heard yet: hold zero, keeping the drives' own
            // watchdogs fed (there is no controller whose death this could hide).
            Mode::Driving if self.last_fresh_ns.is_none() && now_ns >= self.next_hold_ns => {
                self.next_hold_ns = now_ns + HOLD_PERIOD_NS;
                for w in &mut self.wheels {
                    out.frames.extend(w.axis.velocity(0.0));
                }
            }
            _ => {}
        }
        if out.status.is_none() && now_ns >= self.next_status_ns {
            out.status = Some(self.status(now_ns));
        }
        if out.status.is_some() {
            self.next_status_ns = now_ns + self.cfg.status_period_ns;
        }
        out
    }

    /// The current drive status.
    pub fn status(&mut self, now_ns: u64) -> DriveStatus {
        let header = Header { seq: self.status_seq, stamp_ns: now_ns, clock: ClockKind::Monotonic, sender: self.id };
        self.status_seq += 1;
        let speed = |i: usize| if i == 0 { self.odom_wheels.right_rad_s } else { self.odom_wheels.left_rad_s };
        let c = self.counters;
        DriveStatus {
            header,
            right: self.wheels[0].axis.status(now_ns, speed(0)),
            left: self.wheels[1].axis.status(now_ns, speed(1)),
            driving: self.mode == Mode::Driving,
            estop_engaged: self.estop,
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
