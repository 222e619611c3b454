//! Any [`ControlLaw`] as a controller, without I/O: robot states in, the wheel
//! command and the reference sample it used out, as a controller program must answer
//! (proto/WIRE.md, "A controller of your own"). `rig_node::law::run` puts it on Zenoh.
//!
//! A state's time is the one the rig judges it at: a simulated stamp as it is; in
//! lockstep on a wall clock (the CAN path, `rig hil --lockstep`) one period per
//! sequence number after the first state; in real time the stamp since the first
//! state. A state sent again gets the same answer, an older one none; a state from
//! another sender starts the reference afresh.

use crate::law::{ControlLaw, StepOutput};
use crate::limits::{Limiter, WheelLimits};
use crate::reference::ReferenceGenerator;
use kinematics::Pose;
use proto::{ClockKind, Reference, RobotState, SenderId, WheelCommand, WheelSpeeds};

#[derive(Debug, Clone, Copy)]
struct Stream {
    sender: SenderId,
    first_stamp_ns: u64,
    first_seq: u64,
    last_t_ns: u64,
    last: (WheelCommand, Reference),
}

/// A law answering states.
#[derive(Debug, Clone)]
pub struct LawLoop<L> {
    law: L,
    reference: ReferenceGenerator,
    initial_reference: ReferenceGenerator,
    period_ns: u64,
    lockstep: bool,
    id: SenderId,
    seq: u64,
    stream: Option<Stream>,
    /// `[controller.limits]`, if set: every command goes through it.
    limiter: Option<Limiter>,
}

impl<L: ControlLaw> LawLoop<L> {
    /// `reference` is the scenario's; `lockstep` as the rig says (RIG_LOCKSTEP).
    pub fn new(law: L, reference: ReferenceGenerator, period_ns: u64, lockstep: bool, id: SenderId) -> Self {
        let initial_reference = reference.clone();
        Self { law, reference, initial_reference, period_ns, lockstep, id, seq: 0, stream: None, limiter: None }
    }

    /// The same loop with the scenario's wheel limits (docs/src/model.md, "Wheel limits"):
    /// every command the law computes is limited, and the law is told what was sent
    /// ([`ControlLaw::applied`]).
    pub fn with_limits(mut self, limits: Option<WheelLimits>) -> Self {
        self.limiter = limits.map(Limiter::new);
        self
    }

    pub fn law(&self) -> &L {
        &self.law
    }

    /// The answer to `state` (`now_ns`: this node's monotonic clock, the stamp of a
    /// real-time answer), or `None` for a state older than the last.
    pub fn handle_state(&mut self, state: &RobotState, now_ns: u64) -> Option<(WheelCommand, Reference)> {
        let h = state.header;
        if self.stream.is_some_and(|s| s.sender != h.sender) {
            self.reference = self.initial_reference.clone();
            self.stream = None;
            if let Some(l) = &mut self.limiter {
                l.reset();
            }
        }
        if let Some(s) = &self.stream {
            if h.seq == s.last.0.state_seq {
                return Some(s.last);
            }
            if h.seq < s.last.0.state_seq {
                return None;
            }
        }
        let (first_stamp_ns, first_seq) = self.stream.map_or((h.stamp_ns, h.seq), |s| (s.first_stamp_ns, s.first_seq));
        let t_ns = match (h.clock, self.lockstep) {
            (ClockKind::Sim, _) => h.stamp_ns,
            (ClockKind::Monotonic, true) => h.seq.saturating_sub(first_seq).saturating_mul(self.period_ns),
            (ClockKind::Monotonic, false) => h.stamp_ns.saturating_sub(first_stamp_ns),
        };
        let dt_s = self.stream.map_or(0.0, |s| t_ns.saturating_sub(s.last_t_ns) as f64 / 1e9);
        let r = self.reference.sample_at(t_ns);
        let pose = Pose::from(state.pose);
        let out = match pose.is_finite() {
            true => self.law.step(&pose, &r, dt_s),
            false => StepOutput::default(),
        };
        let wheels = match (out.wheels.is_finite() && pose.is_finite(), &mut self.limiter) {
            (true, Some(l)) => {
                let limited = l.apply(out.wheels, dt_s);
                self.law.applied(&limited, l.limits().adaptation);
                limited.wheels.into()
            }
            (true, None) => out.wheels.into(),
            (false, limiter) => {
                // Nothing to send but a stop, at once.
                if let Some(l) = limiter {
                    l.reset();
                }
                WheelSpeeds::default()
            }
        };
        let header = crate::control_loop::answer_header(self.seq, &h, self.id, now_ns);
        self.seq += 1;
        let answer = (WheelCommand { header, state_seq: h.seq, wheels }, r.message(header, h.seq));
        self.stream = Some(Stream { sender: h.sender, first_stamp_ns, first_seq, last_t_ns: t_ns, last: answer });
        Some(answer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::{Profile, RefSample};
    use proto::{Header, Role};

    /// Drives at the reference's speeds, whatever the pose: its command shows the
    /// reference sample it was given.
    struct Feedforward;

    impl ControlLaw for Feedforward {
        fn step(&mut self, _pose: &Pose, r: &RefSample, dt_s: f64) -> StepOutput {
            let wheels = kinematics::WheelSpeeds { right_rad_s: r.v_m_s, left_rad_s: dt_s };
            StepOutput { wheels, ..Default::default() }
        }
    }

    fn state(seq: u64, stamp_ns: u64, clock: ClockKind, instance: u32) -> RobotState {
        RobotState {
            header: Header { seq, stamp_ns, clock, sender: SenderId { role: Role::PlantSim, instance } },
            pose: proto::Pose::default(),
            wheels: proto::WheelSpeeds::default(),
        }
    }

    fn looped(lockstep: bool) -> LawLoop<Feedforward> {
        let start = Pose::new(0.0, 0.0, 0.0);
        let g = ReferenceGenerator::new(Profile::Line { v_m_s: 2.0 }, start, 0.0, 10_000_000);
        LawLoop::new(Feedforward, g, 10_000_000, lockstep, SenderId { role: Role::Controller, instance: 9 })
    }

    #[test]
    fn each_state_is_answered_once_on_the_rigs_timeline() {
        let mut l = looped(false);
        let (c, r) = l.handle_state(&state(0, 0, ClockKind::Sim, 1), 5).unwrap();
        assert_eq!((c.state_seq, c.header.seq, r.t_s, r.pose.x_m), (0, 0, 0.0, 0.0));
        let (c, r) = l.handle_state(&state(1, 10_000_000, ClockKind::Sim, 1), 5).unwrap();
        assert_eq!((c.state_seq, c.header.seq, r.t_s, c.wheels.left_rad_s), (1, 1, 0.01, 0.01));
        assert!((r.pose.x_m - 0.02).abs() < 1e-12, "{r:?}");
        // Again: the same answer; older: none.
        assert_eq!(l.handle_state(&state(1, 10_000_000, ClockKind::Sim, 1), 5).unwrap().0, c);
        assert_eq!(l.handle_state(&state(0, 0, ClockKind::Sim, 1), 5), None);
        // Lockstep on a wall clock counts periods; real time counts the stamps.
        let mut ls = looped(true);
        ls.handle_state(&state(40, 7_000_000_000, ClockKind::Monotonic, 1), 0);
        assert_eq!(ls.handle_state(&state(43, 7_000_000_001, ClockKind::Monotonic, 1), 0).unwrap().1.t_s, 0.03);
        let mut rt = looped(false);
        rt.handle_state(&state(40, 7_000_000_000, ClockKind::Monotonic, 1), 0);
        let (c, r) = rt.handle_state(&state(41, 7_050_000_000, ClockKind::Monotonic, 1), 123).unwrap();
        assert_eq!((r.t_s, c.header.stamp_ns), (0.05, 123));
        // Another plant: the reference starts afresh.
        assert_eq!(rt.handle_state(&state(0, 9_000_000_000, ClockKind::Monotonic, 2), 0).unwrap().1.t_s, 0.0);
    }

    #[test]
    fn a_non_finite_pose_or_output_commands_zero() {
        struct Wild;
        impl ControlLaw for Wild {
            fn step(&mut self, _: &Pose, _: &RefSample, _: f64) -> StepOutput {
                let wheels = kinematics::WheelSpeeds { right_rad_s: f64::NAN, left_rad_s: 1.0 };
                StepOutput { wheels, ..Default::default() }
            }
        }
        let start = Pose::new(0.0, 0.0, 0.0);
        let g = ReferenceGenerator::new(Profile::Line { v_m_s: 2.0 }, start, 0.0, 10_000_000);
        let mut l = LawLoop::new(Wild, g, 10_000_000, true, SenderId { role: Role::Controller, instance: 0 });
        let c = l.handle_state(&state(0, 0, ClockKind::Sim, 1), 0).unwrap().0;
        assert_eq!(c.wheels, proto::WheelSpeeds::default());
        let mut s = state(1, 10_000_000, ClockKind::Sim, 1);
        s.pose.x_m = f64::INFINITY;
        assert_eq!(l.handle_state(&s, 0).unwrap().0.wheels, proto::WheelSpeeds::default());
    }

    /// A law of one's own gets the scenario's limits: its command is limited, and it is
    /// told what was sent.
    #[test]
    fn a_law_of_ones_own_is_limited_and_told_what_was_sent() {
        use crate::limits::{Adaptation, Limited, Saturation, WheelLimits};
        #[derive(Default)]
        struct Greedy {
            told: Vec<(Limited, Adaptation)>,
        }
        impl ControlLaw for Greedy {
            fn step(&mut self, _: &Pose, _: &RefSample, _: f64) -> StepOutput {
                let wheels = kinematics::WheelSpeeds { right_rad_s: 80.0, left_rad_s: 40.0 };
                StepOutput { wheels, ..Default::default() }
            }
            fn applied(&mut self, limited: &Limited, adaptation: Adaptation) {
                self.told.push((*limited, adaptation));
            }
        }
        let start = Pose::new(0.0, 0.0, 0.0);
        let g = ReferenceGenerator::new(Profile::Line { v_m_s: 2.0 }, start, 0.0, 10_000_000);
        let limits = WheelLimits {
            wheel_speed_limit_rad_s: 20.0,
            wheel_accel_limit_rad_s2: f64::INFINITY,
            saturation: Saturation::Scale,
            adaptation: Adaptation::Conditional,
        };
        let id = SenderId { role: Role::Controller, instance: 0 };
        let mut l = LawLoop::new(Greedy::default(), g, 10_000_000, true, id).with_limits(Some(limits));
        let c = l.handle_state(&state(0, 0, ClockKind::Sim, 1), 0).unwrap().0;
        assert_eq!((c.wheels.right_rad_s, c.wheels.left_rad_s), (20.0, 10.0));
        let told = &l.law().told;
        assert_eq!(told.len(), 1);
        assert_eq!((told[0].0.factor, told[0].1), (0.25, Adaptation::Conditional));
    }
}
