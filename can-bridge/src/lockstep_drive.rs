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
//! * heartbeats keep the wall clock, as the bridge's heartbeat watch needs.
//!
//! A retransmission while the answer to the first copy is still on its way would be
//! answered twice; the timeout must exceed the loop's longest round trip (the launcher
//! checks the recorded run for it).

use crate::frame::Frame;
use crate::odrive::{self, Message};
use crate::virtual_drive::{VirtualAxis, VirtualAxisParams};

/// Timing of the lockstep drives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LockstepParams {
    /// Virtual time one step advances.
    pub period_ns: u64,
    /// Wall time after which unanswered estimates are sent again.
    pub retransmit_ns: u64,
}

/// Counters of a lockstep run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LockstepStats {
    pub steps: u64,
    /// Sets of zero set-points at rest, which are not steps.
    pub idle_sets: u64,
    pub retransmits: u64,
}

/// Emulated axes stepping in lockstep.
#[derive(Debug, Clone)]
pub struct LockstepDrives {
    axes: Vec<VirtualAxis>,
    p: LockstepParams,
    /// Virtual time of the current step.
    t_ns: u64,
    /// Which axes have their set-point for the current step.
    pending: Vec<bool>,
    /// Wall time the current step's estimates were last sent; `None` before step 0's.
    sent_at_ns: Option<u64>,
    stats: LockstepStats,
}

impl LockstepDrives {
    /// One axis per node id, with the parameters of a real-time emulated axis (its
    /// encoder period is unused: estimates go out per step).
    pub fn new(nodes: &[u8], axis: VirtualAxisParams, p: LockstepParams) -> Self {
        let mut axes: Vec<VirtualAxis> = nodes.iter().map(|&n| VirtualAxis::new(n, axis)).collect();
        for a in &mut axes {
            a.advance_to(0);
        }
        Self { pending: vec![false; axes.len()], axes, p, t_ns: 0, sent_at_ns: None, stats: LockstepStats::default() }
    }

    pub fn stats(&self) -> LockstepStats {
        self.stats
    }

    /// Virtual time of the current step.
    pub fn time_ns(&self) -> u64 {
        self.t_ns
    }

    pub fn axes(&self) -> &[VirtualAxis] {
        &self.axes
    }

    /// A frame from the bus, at wall time `wall_ns`; returns the frames to send.
    pub fn handle_frame(&mut self, frame: &Frame, wall_ns: u64) -> Vec<Frame> {
        let mut out = Vec::new();
        let set_point = matches!(
            odrive::decode(frame),
            Ok((_, Message::SetInputVel { vel_turns_s, .. })) if vel_turns_s.is_finite()
        );
        let node = odrive::split_id(frame.id).0;
        for (a, pending) in self.axes.iter_mut().zip(&mut self.pending) {
            // Within a step the axes stand still: frames act at the step's start.
            out.extend(a.handle_frame(frame, self.t_ns));
            if set_point && a.node() == node {
                *pending = true;
            }
        }
        if !self.pending.iter().all(|p| *p) {
            return out;
        }
        self.pending.iter_mut().for_each(|p| *p = false);
        let at_rest = self.axes.iter().all(|a| a.target_turns_s() == 0.0 && a.velocity_turns_s() == 0.0);
        if at_rest {
            self.stats.idle_sets += 1;
            if self.sent_at_ns.is_none() && self.axes.iter().all(VirtualAxis::is_closed_loop) {
                out.extend(self.estimates(wall_ns));
            }
            return out;
        }
        self.t_ns += self.p.period_ns;
        for a in &mut self.axes {
            a.advance_to(self.t_ns);
        }
        self.stats.steps += 1;
        out.extend(self.estimates(wall_ns));
        out
    }

    fn estimates(&mut self, wall_ns: u64) -> Vec<Frame> {
        self.sent_at_ns = Some(wall_ns);
        self.axes.iter().filter_map(VirtualAxis::encoder_estimates).collect()
    }

    /// Lets wall time pass: heartbeats, and retransmission of unanswered estimates.
    pub fn poll(&mut self, wall_ns: u64) -> Vec<Frame> {
        let mut out: Vec<Frame> = self.axes.iter_mut().filter_map(|a| a.heartbeat(wall_ns)).collect();
        if self.sent_at_ns.is_some_and(|t| wall_ns.saturating_sub(t) >= self.p.retransmit_ns) {
            self.stats.retransmits += 1;
            out.extend(self.estimates(wall_ns));
        }
        out
    }

    /// Wall time of the next heartbeat or retransmission.
    pub fn next_due_ns(&self) -> u64 {
        let hb = self.axes.iter().map(VirtualAxis::next_heartbeat_ns).min().unwrap_or(u64::MAX);
        self.sent_at_ns.map_or(hb, |t| hb.min(t + self.p.retransmit_ns))
    }

    /// Injects a fault into the axis of `node` (see [`crate::virtual_drive::Fault`]).
    pub fn axis_mut(&mut self, node: u8) -> Option<&mut VirtualAxis> {
        self.axes.iter_mut().find(|a| a.node() == node)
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
    const P: LockstepParams = LockstepParams { period_ns: 20 * MS, retransmit_ns: 1000 * MS };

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
