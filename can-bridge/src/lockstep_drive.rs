//! Emulated drives in lockstep, sans-IO: the axes of [`crate::virtual_drive`] advance
//! by one control period only when every axis has received its set-point for the
//! current step, then send the encoder estimates of the new step. A HIL run through
//! real SocketCAN frames, the real codec and the real bridge is then deterministic,
//! however slow or irregular the machine: `rig hil --lockstep`.
//!
//! The bridge knows nothing of this; only the drives' time is virtual. What the
//! drives see of the bridge, and what they do about it:
//!
//! * a set-point on every axis (`Set_Input_Vel`, in bus order) completes a step: the
//!   axes integrate one period with it (zero-order hold) and the estimates of the
//!   new step go out at once;
//! * a set of zero set-points while every axis is at rest is not a step: nothing
//!   would move, and the bridge sends such sets on its own (the start sequence, the
//!   zero it holds until the first command). The first such set after every axis
//!   entered closed loop sends the estimates of step 0, so the first state the bridge
//!   publishes is that of an armed bridge;
//! * estimates not answered by a step within the retransmit timeout are sent again
//!   (a state lost on the way, or a controller that commanded zero at rest, which a
//!   step with the same state answers exactly as plant-sim's zero step would);
//! * heartbeats keep the wall clock, as the bridge's heartbeat watch needs; so does a
//!   CANopen node's watch of the bridge (its heartbeat consumer and RPDO deadline):
//!   a bridge that dies mid-run is a communication error at once, though the axes'
//!   virtual time stands still with it;
//! * with an actuation delay ([`LockstepParams::latency`], the model of plant-sim's
//!   `[plant.latency]`), the set-points completing step k take effect τ after the
//!   step's sample instant k·dt, in virtual time: the axes integrate the step with
//!   the set-points in force, switching to each delayed set at its due time.
//!
//! A retransmission while the answer to the first copy is still on its way would be
//! answered twice; the timeout must exceed the loop's longest round trip (the launcher
//! checks the recorded run for it).

use crate::canopen::device::VirtualCia402;
use crate::frame::Frame;
use crate::odrive::{self, Message};
use crate::virtual_drive::{VirtualAxis, VirtualAxisParams};
use kinematics::delay::DelaySchedule;
pub use kinematics::delay::LatencyParams;
use std::collections::VecDeque;

/// One emulated drive as the lockstep needs it: an ODrive axis ([`VirtualAxis`]) or a
/// CANopen node of one or two axes ([`VirtualCia402`], whose RPDO is its set-point).
pub trait Stepped {
    /// If `f` is a (finite) set-point for this drive: whether it is all zero.
    fn set_point(&self, f: &Frame) -> Option<bool>;
    /// A frame at virtual time `t_ns`: the drive's answers.
    fn handle_frame(&mut self, f: &Frame, t_ns: u64) -> Vec<Frame>;
    fn advance_to(&mut self, t_ns: u64);
    /// Standing still with zero targets.
    fn at_rest(&self) -> bool;
    /// In velocity control (closed loop, OPERATION ENABLED).
    fn ready(&self) -> bool;
    /// The encoder frames of now.
    fn estimates(&mut self) -> Vec<Frame>;
    /// The heartbeat due at wall time `wall_ns`, if any.
    fn heartbeat(&mut self, wall_ns: u64) -> Option<Frame>;
    fn next_heartbeat_ns(&self) -> u64;
    /// A frame from the bus at wall time `wall_ns`, for the drive's watch of its
    /// master (a CANopen node's heartbeat consumer and RPDO deadline).
    fn hear(&mut self, _f: &Frame, _wall_ns: u64) {}
    /// The watch at wall time `wall_ns`: the frames a communication error sends.
    fn watch(&mut self, _wall_ns: u64) -> Vec<Frame> {
        Vec::new()
    }
    /// When [`Stepped::watch`] next has something to check, in wall time.
    fn next_watch_ns(&self) -> Option<u64> {
        None
    }
}

impl Stepped for VirtualAxis {
    fn set_point(&self, f: &Frame) -> Option<bool> {
        match odrive::decode(f) {
            Ok((node, Message::SetInputVel { vel_turns_s, .. })) if vel_turns_s.is_finite() && node == self.node() => {
                Some(vel_turns_s == 0.0)
            }
            _ => None,
        }
    }

    fn handle_frame(&mut self, f: &Frame, t_ns: u64) -> Vec<Frame> {
        VirtualAxis::handle_frame(self, f, t_ns)
    }

    fn advance_to(&mut self, t_ns: u64) {
        VirtualAxis::advance_to(self, t_ns)
    }

    fn at_rest(&self) -> bool {
        self.target_turns_s() == 0.0 && self.velocity_turns_s() == 0.0
    }

    fn ready(&self) -> bool {
        self.is_closed_loop()
    }

    fn estimates(&mut self) -> Vec<Frame> {
        self.encoder_estimates().into_iter().collect()
    }

    fn heartbeat(&mut self, wall_ns: u64) -> Option<Frame> {
        VirtualAxis::heartbeat(self, wall_ns)
    }

    fn next_heartbeat_ns(&self) -> u64 {
        VirtualAxis::next_heartbeat_ns(self)
    }
}

/// A CANopen node in lockstep: its TPDOs go out per step, not at their event timer;
/// its heartbeat (at the producer time the master wrote, 0x1017) keeps wall time.
#[derive(Debug, Clone)]
pub struct SteppedCia402 {
    pub node: VirtualCia402,
    booted: bool,
    next_heartbeat_ns: u64,
}

impl SteppedCia402 {
    pub fn new(node: VirtualCia402) -> Self {
        Self { node, booted: false, next_heartbeat_ns: 0 }
    }
}

impl Stepped for SteppedCia402 {
    fn set_point(&self, f: &Frame) -> Option<bool> {
        self.node.rpdo_is_zero(f)
    }

    fn handle_frame(&mut self, f: &Frame, t_ns: u64) -> Vec<Frame> {
        let mut out = self.node.handle_frame_unwatched(f, t_ns);
        // TPDOs answering an RPDO are the step's, sent when the step is complete.
        out.retain(|f| !(0x180..0x580).contains(&(f.id & 0x780)));
        out
    }

    fn advance_to(&mut self, t_ns: u64) {
        self.node.advance_to(t_ns)
    }

    fn at_rest(&self) -> bool {
        self.node.at_rest()
    }

    fn ready(&self) -> bool {
        self.node.enabled()
    }

    fn estimates(&mut self) -> Vec<Frame> {
        self.node.tpdo_frames()
    }

    fn heartbeat(&mut self, wall_ns: u64) -> Option<Frame> {
        if wall_ns < self.next_heartbeat_ns {
            return None;
        }
        let period_ns = u64::from(self.node.heartbeat_ms().max(1)) * 1_000_000;
        self.next_heartbeat_ns = wall_ns + period_ns;
        if !std::mem::replace(&mut self.booted, true) {
            return Some(self.node.boot(wall_ns));
        }
        (self.node.heartbeat_ms() > 0).then(|| self.node.nmt_state().heartbeat(self.node.node()))
    }

    fn next_heartbeat_ns(&self) -> u64 {
        self.next_heartbeat_ns
    }

    fn hear(&mut self, f: &Frame, wall_ns: u64) {
        self.node.watch_frame(f, wall_ns);
    }

    fn watch(&mut self, wall_ns: u64) -> Vec<Frame> {
        self.node.watch(wall_ns)
    }

    fn next_watch_ns(&self) -> Option<u64> {
        self.node.watch_due_ns()
    }
}

/// Timing of the lockstep drives.
#[derive(Debug, Clone, PartialEq)]
pub struct LockstepParams {
    /// Virtual time one step advances.
    pub period_ns: u64,
    /// Wall time after which unanswered estimates are sent again.
    pub retransmit_ns: u64,
    /// Actuation delay of the set-points, in virtual time; `None` for none.
    pub latency: Option<LatencyParams>,
}

/// Counters of a lockstep run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LockstepStats {
    pub steps: u64,
    /// Sets of zero set-points at rest, which are not steps.
    pub idle_sets: u64,
    pub retransmits: u64,
}

/// Emulated drives stepping in lockstep.
#[derive(Debug, Clone)]
pub struct LockstepDrives<A: Stepped = VirtualAxis> {
    axes: Vec<A>,
    p: LockstepParams,
    /// Virtual time of the current step.
    t_ns: u64,
    /// Which axes have their set-point for the current step.
    pending: Vec<bool>,
    /// Wall time the current step's estimates were last sent; `None` before step 0's.
    sent_at_ns: Option<u64>,
    stats: LockstepStats,
    /// With a delay: the due times of the steps' set-points, the set-points received
    /// for the current step (one per axis), and the sets on their way (due time, one
    /// frame per axis), in due order.
    schedule: Option<DelaySchedule>,
    held: Vec<Option<Frame>>,
    in_flight: VecDeque<(u64, Vec<Frame>)>,
}

impl LockstepDrives<VirtualAxis> {
    /// One ODrive axis per node id, with the parameters of a real-time emulated axis
    /// (its encoder period is unused: estimates go out per step).
    pub fn new(nodes: &[u8], axis: VirtualAxisParams, p: LockstepParams) -> Self {
        Self::of(nodes.iter().map(|&n| VirtualAxis::new(n, axis)).collect(), p)
    }

    /// Injects a fault into the axis of `node` (see [`crate::virtual_drive::Fault`]).
    pub fn axis_mut(&mut self, node: u8) -> Option<&mut VirtualAxis> {
        self.axes.iter_mut().find(|a| a.node() == node)
    }
}

impl<A: Stepped> LockstepDrives<A> {
    /// These drives, in lockstep.
    pub fn of(mut axes: Vec<A>, p: LockstepParams) -> Self {
        for a in &mut axes {
            a.advance_to(0);
        }
        Self {
            pending: vec![false; axes.len()],
            held: vec![None; axes.len()],
            axes,
            schedule: p.latency.clone().map(DelaySchedule::new),
            p,
            t_ns: 0,
            sent_at_ns: None,
            stats: LockstepStats::default(),
            in_flight: VecDeque::new(),
        }
    }

    pub fn stats(&self) -> LockstepStats {
        self.stats
    }

    /// Virtual time of the current step.
    pub fn time_ns(&self) -> u64 {
        self.t_ns
    }

    pub fn axes(&self) -> &[A] {
        &self.axes
    }

    pub fn axes_mut(&mut self) -> &mut [A] {
        &mut self.axes
    }

    /// A frame from the bus, at wall time `wall_ns`; returns the frames to send.
    pub fn handle_frame(&mut self, frame: &Frame, wall_ns: u64) -> Vec<Frame> {
        let mut out = Vec::new();
        for a in &mut self.axes {
            a.hear(frame, wall_ns);
        }
        let delayed = self.schedule.is_some();
        for ((a, pending), held) in self.axes.iter_mut().zip(&mut self.pending).zip(&mut self.held) {
            let mine = a.set_point(frame).is_some();
            if mine && delayed {
                // Held until the step is complete: then it is applied or sent on its way.
                *held = Some(*frame);
            } else {
                // Within a step the axes stand still: frames act at the step's start.
                out.extend(a.handle_frame(frame, self.t_ns));
            }
            *pending |= mine;
        }
        if !self.pending.iter().all(|p| *p) {
            return out;
        }
        self.pending.iter_mut().for_each(|p| *p = false);
        let held: Vec<Frame> = self.held.iter_mut().filter_map(Option::take).collect();
        let zero_held = held.iter().all(|f| self.axes.iter().all(|a| a.set_point(f).unwrap_or(true)));
        let at_rest = zero_held && self.in_flight.is_empty() && self.axes.iter().all(Stepped::at_rest);
        if at_rest {
            for (a, f) in self.axes.iter_mut().zip(&held) {
                out.extend(a.handle_frame(f, self.t_ns));
            }
            self.stats.idle_sets += 1;
            if self.sent_at_ns.is_none() && self.axes.iter().all(Stepped::ready) {
                out.extend(self.estimates(wall_ns));
            }
            return out;
        }
        if let Some(schedule) = &mut self.schedule {
            self.in_flight.push_back((schedule.due_ns(self.t_ns), held));
        }
        self.t_ns += self.p.period_ns;
        self.advance_to_step_end();
        self.stats.steps += 1;
        out.extend(self.estimates(wall_ns));
        out
    }

    /// Integrates the axes to the current step time, applying each delayed set of
    /// set-points at its due time (their answers to these frames are not sent: an
    /// axis answers a set-point with nothing).
    fn advance_to_step_end(&mut self) {
        while let Some((due, _)) = self.in_flight.front() {
            if *due > self.t_ns {
                break;
            }
            let (due, frames) = self.in_flight.pop_front().expect("front exists");
            for (a, f) in self.axes.iter_mut().zip(&frames) {
                a.handle_frame(f, due);
            }
        }
        for a in &mut self.axes {
            a.advance_to(self.t_ns);
        }
    }

    fn estimates(&mut self, wall_ns: u64) -> Vec<Frame> {
        self.sent_at_ns = Some(wall_ns);
        self.axes.iter_mut().flat_map(Stepped::estimates).collect()
    }

    /// Lets wall time pass: heartbeats, and retransmission of unanswered estimates.
    pub fn poll(&mut self, wall_ns: u64) -> Vec<Frame> {
        let mut out: Vec<Frame> = self.axes.iter_mut().filter_map(|a| a.heartbeat(wall_ns)).collect();
        for a in &mut self.axes {
            out.extend(a.watch(wall_ns));
        }
        if self.sent_at_ns.is_some_and(|t| wall_ns.saturating_sub(t) >= self.retransmit_ns()) {
            self.stats.retransmits += 1;
            out.extend(self.estimates(wall_ns));
        }
        out
    }

    /// How long unanswered estimates wait before they are sent again: the retransmit
    /// timeout for step 0 (whose first copy the controller may miss while its route is
    /// new), four times that once steps run, where a re-sent step that is answered
    /// twice breaks the run and a loaded guest's round trip has exceeded 2 s.
    fn retransmit_ns(&self) -> u64 {
        if self.stats.steps == 0 {
            self.p.retransmit_ns
        } else {
            4 * self.p.retransmit_ns
        }
    }

    /// Wall time of the next heartbeat, watch check or retransmission.
    pub fn next_due_ns(&self) -> u64 {
        let hb = self.axes.iter().map(Stepped::next_heartbeat_ns).min().unwrap_or(u64::MAX);
        let hb = self.axes.iter().filter_map(Stepped::next_watch_ns).fold(hb, u64::min);
        self.sent_at_ns.map_or(hb, |t| hb.min(t + self.retransmit_ns()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const AXIS: VirtualAxisParams = VirtualAxisParams {
        heartbeat_period_ns: 100 * MS,
        encoder_period_ns: 10 * MS,
        velocity_time_constant_s: 0.0,
        accel_limit_turns_s2: f64::INFINITY,
        watchdog_ns: 500 * MS,
    };
    const P: LockstepParams = LockstepParams { period_ns: 20 * MS, retransmit_ns: 1000 * MS, latency: None };

    fn send(d: &mut LockstepDrives, node: u8, m: Message, wall: u64) -> Vec<Frame> {
        d.handle_frame(&odrive::encode(node, &m), wall)
    }

    fn vel(d: &mut LockstepDrives, node: u8, v: f32, wall: u64) -> Vec<Frame> {
        send(d, node, Message::SetInputVel { vel_turns_s: v, torque_ff_nm: 0.0 }, wall)
    }

    /// The bridge's start sequence for both axes: clear, velocity mode, zero, closed loop.
    fn start(d: &mut LockstepDrives) -> Vec<Frame> {
        let mut out = Vec::new();
        for n in [0, 1] {
            out.extend(send(d, n, Message::ClearErrors, 0));
            out.extend(send(d, n, Message::SetControllerMode { control_mode: 2, input_mode: 1 }, 0));
            out.extend(vel(d, n, 0.0, 0));
            out.extend(send(d, n, Message::SetAxisState { requested_state: 8 }, 0));
        }
        out
    }

    fn estimates(frames: &[Frame]) -> Vec<(u8, f32, f32)> {
        frames
            .iter()
            .filter_map(|f| match odrive::decode(f) {
                Ok((n, Message::EncoderEstimates { pos_turns, vel_turns_s })) => Some((n, pos_turns, vel_turns_s)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn the_start_sequence_is_not_a_step_and_the_first_zero_hold_sends_step_0() {
        let mut d = LockstepDrives::new(&[0, 1], AXIS, P);
        assert!(estimates(&start(&mut d)).is_empty(), "no estimates before closed loop");
        assert!(d.axes().iter().all(VirtualAxis::is_closed_loop));
        let first = [vel(&mut d, 0, 0.0, 5 * MS), vel(&mut d, 1, 0.0, 5 * MS)].concat();
        assert_eq!(estimates(&first), vec![(0, 0.0, 0.0), (1, 0.0, 0.0)]);
        // Further held zeros are not steps and send nothing.
        let again = [vel(&mut d, 0, 0.0, 55 * MS), vel(&mut d, 1, 0.0, 55 * MS)].concat();
        assert!(estimates(&again).is_empty());
        assert_eq!(d.stats(), LockstepStats { steps: 0, idle_sets: 3, retransmits: 0 });
        assert_eq!(d.time_ns(), 0);
    }

    #[test]
    fn a_step_waits_for_every_axis_and_integrates_one_period_with_the_set_point_held() {
        let mut d = LockstepDrives::new(&[0, 1], AXIS, P);
        start(&mut d);
        vel(&mut d, 0, 0.0, 0);
        vel(&mut d, 1, 0.0, 0);
        assert!(estimates(&vel(&mut d, 0, 2.5, 10 * MS)).is_empty(), "one axis is not a step");
        // However long the other axis' set-point takes, the step is one period.
        let out = vel(&mut d, 1, -1.0, 900 * MS);
        assert_eq!(estimates(&out), vec![(0, 0.05, 2.5), (1, -0.02, -1.0)]);
        assert_eq!((d.stats().steps, d.time_ns()), (1, 20 * MS));
        let out = [vel(&mut d, 0, 2.5, 901 * MS), vel(&mut d, 1, 0.0, 901 * MS)].concat();
        assert_eq!(estimates(&out), vec![(0, 0.1, 2.5), (1, -0.02, 0.0)]);
    }

    #[test]
    fn unanswered_estimates_are_sent_again_after_the_retransmit_timeout_and_heartbeats_keep_wall_time() {
        let mut d = LockstepDrives::new(&[0, 1], AXIS, P);
        let hb = |f: &[Frame]| f.iter().filter(|f| odrive::split_id(f.id).1 == odrive::CMD_HEARTBEAT).count();
        assert_eq!(hb(&d.poll(0)), 2);
        assert!(d.poll(50 * MS).is_empty());
        assert_eq!(hb(&d.poll(100 * MS)), 2, "heartbeats every 100 ms of wall time, steps or not");
        start(&mut d);
        vel(&mut d, 0, 0.0, 100 * MS);
        vel(&mut d, 1, 0.0, 100 * MS);
        assert!(estimates(&d.poll(1099 * MS)).is_empty());
        assert_eq!(d.next_due_ns(), 1100 * MS);
        assert_eq!(estimates(&d.poll(1100 * MS)), vec![(0, 0.0, 0.0), (1, 0.0, 0.0)]);
        assert_eq!(d.stats().retransmits, 1);
    }

    #[test]
    fn with_a_delay_a_step_s_set_points_act_their_delay_after_its_sample_instant() {
        // 30 ms delay at 20 ms steps: step 0's set-point acts at 30 ms, inside step 1.
        let latency = Some(LatencyParams::uniform(30 * MS, 0, 0));
        let mut d = LockstepDrives::new(&[0, 1], AXIS, LockstepParams { latency, ..P });
        start(&mut d);
        vel(&mut d, 0, 0.0, 0);
        vel(&mut d, 1, 0.0, 0);
        assert_eq!(d.stats().idle_sets, 2, "zero sets at rest act at once, as without a delay");
        vel(&mut d, 0, 1.0, 0);
        let out = vel(&mut d, 1, -1.0, 0);
        assert_eq!(estimates(&out), vec![(0, 0.0, 0.0), (1, 0.0, 0.0)], "step 0 ends before its set-point acts");
        let out = [vel(&mut d, 0, 2.0, 0), vel(&mut d, 1, 0.0, 0)].concat();
        // Step 1 (20..40 ms): 1 turn/s from 30 ms on.
        assert_eq!(estimates(&out), vec![(0, 0.01, 1.0), (1, -0.01, -1.0)]);
        let out = [vel(&mut d, 0, 0.0, 0), vel(&mut d, 1, 0.0, 0)].concat();
        // Step 2 (40..60 ms): 1 turn/s until 50 ms, then step 1's 2 turn/s.
        let e = estimates(&out);
        assert!((f64::from(e[0].1) - 0.04).abs() < 1e-6 && e[0].2 == 2.0, "{e:?}");
        assert_eq!(d.stats().steps, 3);
    }

    #[test]
    fn a_zero_delay_steps_exactly_as_no_delay() {
        let zero = Some(LatencyParams::uniform(0, 0, 0));
        let mut a = LockstepDrives::new(&[0, 1], AXIS, P);
        let mut b = LockstepDrives::new(&[0, 1], AXIS, LockstepParams { latency: zero, ..P });
        for d in [&mut a, &mut b] {
            start(d);
            vel(d, 0, 0.0, 0);
            vel(d, 1, 0.0, 0);
        }
        for k in 0..50 {
            let (r, l) = ((k as f32 * 0.37).sin(), (k as f32 * 0.11).cos());
            let ea = [vel(&mut a, 0, r, 0), vel(&mut a, 1, l, 0)].concat();
            let eb = [vel(&mut b, 0, r, 0), vel(&mut b, 1, l, 0)].concat();
            assert_eq!(ea, eb, "step {k}");
        }
    }

    #[test]
    fn the_ramp_and_hold_is_exact_over_a_whole_period() {
        // 100 turns/s² to 1 turn/s: 10 ms ramp (0.005 turns), then 10 ms at 1 turn/s.
        let mut a = VirtualAxis::new(0, VirtualAxisParams { accel_limit_turns_s2: 100.0, ..AXIS });
        a.advance_to(0);
        a.handle_frame(&odrive::encode(0, &Message::SetControllerMode { control_mode: 2, input_mode: 1 }), 0);
        a.handle_frame(&odrive::encode(0, &Message::SetAxisState { requested_state: 8 }), 0);
        a.handle_frame(&odrive::encode(0, &Message::SetInputVel { vel_turns_s: 1.0, torque_ff_nm: 0.0 }), 0);
        a.advance_to(20 * MS);
        let Ok((_, Message::EncoderEstimates { pos_turns, vel_turns_s })) =
            odrive::decode(&a.encoder_estimates().unwrap())
        else {
            panic!()
        };
        assert_eq!(vel_turns_s, 1.0);
        assert!((f64::from(pos_turns) - 0.015).abs() < 1e-7, "{pos_turns}");
    }
}
