//! An emulated ODrive axis for the bench and for CI, sans-IO: it answers the same
//! CANSimple protocol as a real one — heartbeat every 100 ms, encoder estimates every
//! 10 ms, the idle / closed-loop state machine, velocity control with a first-order
//! lag and an acceleration limit, its own watchdog — and faults can be injected.

use crate::frame::Frame;
use crate::odrive::{self, Message};

/// A velocity loop without a lag over `dt`: a ramp to `target` at the acceleration
/// limit, then the target held, integrated exactly (with no limit, the zero-order
/// hold of plant-sim). Shared by the emulated ODrive axis and CiA 402 drive.
pub(crate) fn ramp_and_hold(vel: &mut f64, pos: &mut f64, target: f64, accel: f64, dt: f64) {
    let dv = target - *vel;
    let ramp_s = if accel.is_infinite() { 0.0 } else { dv.abs() / accel };
    if ramp_s <= dt {
        *pos += (*vel + dv / 2.0) * ramp_s + target * (dt - ramp_s);
        *vel = target;
    } else {
        let dv = dv.signum() * accel * dt;
        *pos += (*vel + dv / 2.0) * dt;
        *vel += dv;
    }
}

/// One sub-step `dt` of a velocity loop with a first-order lag `tau` within the
/// acceleration limit.
pub(crate) fn lagged_substep(vel: &mut f64, pos: &mut f64, target: f64, tau: f64, accel: f64, dt: f64) {
    let wanted = (target - *vel) * (1.0 - (-dt / tau).exp());
    let max = accel * dt;
    let dv = wanted.clamp(-max, max);
    *pos += (*vel + dv / 2.0) * dt;
    *vel += dv;
}

/// Parameters of an emulated axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VirtualAxisParams {
    pub heartbeat_period_ns: u64,
    pub encoder_period_ns: u64,
    /// Time constant of the velocity loop (0: follows the set-point at once, within
    /// the acceleration limit).
    pub velocity_time_constant_s: f64,
    pub accel_limit_turns_s2: f64,
    /// Watchdog: in closed loop, no frame addressed to the axis for this long →
    /// WATCHDOG_TIMER_EXPIRED and idle. 0 disables it.
    pub watchdog_ns: u64,
}

/// A fault to inject.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// Raise this axis error and drop to idle.
    AxisError(u32),
    /// Stop sending heartbeats (the axis keeps running).
    HeartbeatStop,
    /// Drop every frame, received and sent, until [`VirtualAxis::clear_fault`].
    DropFrames,
}

/// One emulated axis.
#[derive(Debug, Clone)]
pub struct VirtualAxis {
    node: u8,
    p: VirtualAxisParams,
    closed_loop: bool,
    velocity_mode: bool,
    axis_error: u32,
    setpoint_turns_s: f64,
    vel_turns_s: f64,
    pos_turns: f64,
    last_ns: Option<u64>,
    last_rx_ns: u64,
    next_heartbeat_ns: u64,
    next_encoder_ns: u64,
    heartbeat_stopped: bool,
    dropping: bool,
}

impl VirtualAxis {
    pub fn new(node: u8, p: VirtualAxisParams) -> Self {
        Self {
            node,
            p,
            closed_loop: false,
            velocity_mode: false,
            axis_error: 0,
            setpoint_turns_s: 0.0,
            vel_turns_s: 0.0,
            pos_turns: 0.0,
            last_ns: None,
            last_rx_ns: 0,
            next_heartbeat_ns: 0,
            next_encoder_ns: 0,
            heartbeat_stopped: false,
            dropping: false,
        }
    }

    pub fn velocity_turns_s(&self) -> f64 {
        self.vel_turns_s
    }

    pub fn is_closed_loop(&self) -> bool {
        self.closed_loop
    }

    pub fn axis_error(&self) -> u32 {
        self.axis_error
    }

    pub fn inject(&mut self, fault: Fault) {
        match fault {
            Fault::AxisError(e) => {
                self.axis_error |= e;
                self.closed_loop = false;
            }
            Fault::HeartbeatStop => self.heartbeat_stopped = true,
            Fault::DropFrames => self.dropping = true,
        }
    }

    /// Ends heartbeat stops and frame dropping (axis errors need Clear_Errors).
    pub fn clear_fault(&mut self) {
        self.heartbeat_stopped = false;
        self.dropping = false;
    }

    /// A frame from the bus; returns the frames the axis answers with.
    pub fn handle_frame(&mut self, frame: &Frame, now_ns: u64) -> Vec<Frame> {
        if self.dropping || odrive::split_id(frame.id).0 != self.node {
            return Vec::new();
        }
        let Ok((_, msg)) = odrive::decode(frame) else { return Vec::new() };
        self.advance_to(now_ns);
        self.last_rx_ns = now_ns;
        match msg {
            Message::Estop => {
                self.axis_error |= odrive::AXIS_ERROR_ESTOP_REQUESTED;
                self.closed_loop = false;
            }
            Message::ClearErrors => self.axis_error = 0,
            Message::SetAxisState { requested_state } => match requested_state {
                odrive::AXIS_STATE_CLOSED_LOOP if self.axis_error == 0 && self.velocity_mode => self.closed_loop = true,
                odrive::AXIS_STATE_IDLE => self.closed_loop = false,
                _ => {}
            },
            Message::SetControllerMode { control_mode, .. } => {
                self.velocity_mode = control_mode == odrive::CONTROL_MODE_VELOCITY
            }
            Message::SetInputVel { vel_turns_s, .. } if vel_turns_s.is_finite() => {
                self.setpoint_turns_s = f64::from(vel_turns_s)
            }
            Message::EncoderEstimatesRequest => return vec![self.encoder_frame()],
            _ => {}
        }
        Vec::new()
    }

    fn encoder_frame(&self) -> Frame {
        odrive::encode(
            self.node,
            &Message::EncoderEstimates { pos_turns: self.pos_turns as f32, vel_turns_s: self.vel_turns_s as f32 },
        )
    }

    /// Integrates the velocity loop up to `now_ns`, then runs the drive's watchdog.
    ///
    /// Without a lag (`velocity_time_constant_s` = 0) the speed ramps to the set-point
    /// at the acceleration limit and holds it, integrated exactly over the interval
    /// whatever its length (a lockstep step is a whole control period): with no limit
    /// this is the zero-order hold of plant-sim. With a lag, sub-steps of at most 1 ms.
    pub fn advance_to(&mut self, now_ns: u64) {
        let Some(last) = self.last_ns.replace(now_ns) else { return };
        let dt = now_ns.saturating_sub(last) as f64 / 1e9;
        if dt > 0.0 {
            let target = if self.closed_loop { self.setpoint_turns_s } else { 0.0 };
            if self.p.velocity_time_constant_s > 0.0 {
                let n = (dt / 1e-3).ceil().max(1.0);
                for _ in 0..n as u64 {
                    self.lagged_substep(target, dt / n);
                }
            } else {
                self.ramp_and_hold(target, dt);
            }
        }
        if self.closed_loop && self.p.watchdog_ns > 0 && now_ns.saturating_sub(self.last_rx_ns) > self.p.watchdog_ns {
            self.axis_error |= odrive::AXIS_ERROR_WATCHDOG_TIMER_EXPIRED;
            self.closed_loop = false;
        }
    }

    fn ramp_and_hold(&mut self, target: f64, dt: f64) {
        ramp_and_hold(&mut self.vel_turns_s, &mut self.pos_turns, target, self.p.accel_limit_turns_s2, dt);
    }

    fn lagged_substep(&mut self, target: f64, dt: f64) {
        let (tau, a) = (self.p.velocity_time_constant_s, self.p.accel_limit_turns_s2);
        lagged_substep(&mut self.vel_turns_s, &mut self.pos_turns, target, tau, a, dt);
    }

    /// The heartbeat, when one is due at `now_ns` (and not stopped by a fault).
    pub fn heartbeat(&mut self, now_ns: u64) -> Option<Frame> {
        if now_ns < self.next_heartbeat_ns {
            return None;
        }
        self.next_heartbeat_ns = now_ns + self.p.heartbeat_period_ns;
        if self.heartbeat_stopped || self.dropping {
            return None;
        }
        let state = if self.closed_loop { odrive::AXIS_STATE_CLOSED_LOOP } else { odrive::AXIS_STATE_IDLE } as u8;
        Some(odrive::encode(
            self.node,
            &Message::Heartbeat {
                axis_error: self.axis_error,
                axis_state: state,
                procedure_result: 0,
                trajectory_done: true,
            },
        ))
    }

    /// The encoder estimates now (none while dropping frames).
    pub fn encoder_estimates(&self) -> Option<Frame> {
        (!self.dropping).then(|| self.encoder_frame())
    }

    /// The set-point the velocity loop follows now (zero out of closed loop).
    pub fn target_turns_s(&self) -> f64 {
        if self.closed_loop {
            self.setpoint_turns_s
        } else {
            0.0
        }
    }

    pub fn node(&self) -> u8 {
        self.node
    }

    /// Lets time pass; returns the cyclic frames due (heartbeat, encoder estimates).
    pub fn poll(&mut self, now_ns: u64) -> Vec<Frame> {
        self.advance_to(now_ns);
        let mut out: Vec<Frame> = self.heartbeat(now_ns).into_iter().collect();
        if now_ns >= self.next_encoder_ns {
            self.next_encoder_ns = now_ns + self.p.encoder_period_ns;
            out.extend(self.encoder_estimates());
        }
        out
    }

    /// When the next heartbeat is due.
    pub fn next_heartbeat_ns(&self) -> u64 {
        self.next_heartbeat_ns
    }

    /// When the next cyclic frame is due.
    pub fn next_due_ns(&self) -> u64 {
        self.next_heartbeat_ns.min(self.next_encoder_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const P: VirtualAxisParams = VirtualAxisParams {
        heartbeat_period_ns: 100 * MS,
        encoder_period_ns: 10 * MS,
        velocity_time_constant_s: 0.0,
        accel_limit_turns_s2: 100.0,
        watchdog_ns: 200 * MS,
    };

    fn send(a: &mut VirtualAxis, m: Message, now: u64) -> Vec<Frame> {
        a.handle_frame(&odrive::encode(0, &m), now)
    }

    #[test]
    fn closed_loop_needs_velocity_mode_and_no_error_and_speed_follows_within_the_accel_limit() {
        let mut a = VirtualAxis::new(0, P);
        a.poll(0);
        send(&mut a, Message::SetAxisState { requested_state: 8 }, 0);
        assert!(!a.is_closed_loop(), "not in velocity mode yet");
        send(&mut a, Message::SetControllerMode { control_mode: 2, input_mode: 1 }, 0);
        send(&mut a, Message::SetAxisState { requested_state: 8 }, 0);
        assert!(a.is_closed_loop());
        send(&mut a, Message::SetInputVel { vel_turns_s: 5.0, torque_ff_nm: 0.0 }, 0);
        a.poll(10 * MS);
        // 100 turns/s² for 10 ms: 1 turn/s.
        assert!((a.velocity_turns_s() - 1.0).abs() < 1e-9, "{}", a.velocity_turns_s());
        a.poll(100 * MS);
        assert!((a.velocity_turns_s() - 5.0).abs() < 1e-9);
    }

    #[test]
    fn cyclic_frames_and_rtr_answers() {
        let mut a = VirtualAxis::new(0, P);
        let f0 = a.poll(0);
        assert_eq!(f0.len(), 2, "heartbeat and encoder at t = 0");
        let n_enc = (1..=100).map(|ms| a.poll(ms * MS).len()).sum::<usize>();
        assert_eq!(n_enc, 11, "10 encoder frames and one heartbeat in the next 100 ms");
        let answer = a.handle_frame(&Frame::remote(odrive::frame_id(0, odrive::CMD_ENCODER_ESTIMATES), 8), 101 * MS);
        assert!(matches!(odrive::decode(&answer[0]), Ok((0, Message::EncoderEstimates { .. }))));
    }

    #[test]
    fn watchdog_errors_and_idles_a_silent_axis() {
        let mut a = VirtualAxis::new(0, P);
        send(&mut a, Message::SetControllerMode { control_mode: 2, input_mode: 1 }, 0);
        send(&mut a, Message::SetAxisState { requested_state: 8 }, 0);
        a.poll(200 * MS);
        assert!(a.is_closed_loop());
        a.poll(201 * MS);
        assert!(!a.is_closed_loop());
        assert_eq!(a.axis_error(), odrive::AXIS_ERROR_WATCHDOG_TIMER_EXPIRED);
        send(&mut a, Message::ClearErrors, 300 * MS);
        assert_eq!(a.axis_error(), 0);
    }

    #[test]
    fn injected_faults() {
        let mut a = VirtualAxis::new(0, P);
        a.inject(Fault::HeartbeatStop);
        assert!(a.poll(0).iter().all(|f| odrive::split_id(f.id).1 != odrive::CMD_HEARTBEAT));
        a.inject(Fault::DropFrames);
        assert!(a.poll(10 * MS).is_empty());
        a.clear_fault();
        a.inject(Fault::AxisError(0x40));
        let hb = a.poll(100 * MS).into_iter().find(|f| odrive::split_id(f.id).1 == odrive::CMD_HEARTBEAT).unwrap();
        assert!(matches!(odrive::decode(&hb), Ok((0, Message::Heartbeat { axis_error: 0x40, axis_state: 1, .. }))));
    }
}
