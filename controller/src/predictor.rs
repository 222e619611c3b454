//! Delay compensation (`[controller.latency]`, docs/src/model.md "Delay compensation"): the
//! state is predicted forward to the instant the command being computed will take
//! effect, t + h, by integrating the nominal kinematics of P (model (2)/(4) with d)
//! over the body velocities (v, ω) of the commands already sent that act in between;
//! the paper's law then runs on the predicted state and the reference at t + h. This
//! is the state predictor of Alvarez-Aguirre et al., "Predictor-Based Remote Tracking
//! Control of a Mobile Robot" (IEEE TCST 22(6), 2014). Sans-IO and deterministic.

use kinematics::{pose_rate, rk4_step, Pose, Twist};
use std::collections::VecDeque;

/// Longest integration sub-step of the prediction.
const MAX_SUBSTEP_NS: u64 = 1_000_000;

/// The predictor of one control loop.
#[derive(Debug, Clone)]
pub struct Predictor {
    horizon_ns: u64,
    p_offset_m: f64,
    /// (time of the state it answered, v, ω) of the commands sent, oldest first; each
    /// acts from that time + horizon on.
    sent: VecDeque<(u64, Twist)>,
}

impl Predictor {
    pub fn new(horizon_ns: u64, p_offset_m: f64) -> Self {
        Self { horizon_ns, p_offset_m, sent: VecDeque::new() }
    }

    pub fn horizon_ns(&self) -> u64 {
        self.horizon_ns
    }

    /// A new horizon (`mode = "measured"`), from the next prediction on. The commands
    /// kept stay: each then acts one new horizon after its state.
    pub fn set_horizon_ns(&mut self, horizon_ns: u64) {
        self.horizon_ns = horizon_ns;
    }

    /// The pose at `t_ns` + horizon, from the pose measured at `t_ns`. With a zero
    /// horizon, `pose` itself.
    pub fn predict(&self, pose: &Pose, t_ns: u64) -> Pose {
        if self.horizon_ns == 0 {
            return *pose;
        }
        let (h, d) = (self.horizon_ns, self.p_offset_m);
        let end = t_ns + h;
        // The commands act one horizon after their state, in order: the one acting at t
        // is the latest acting by then (none: standing still), and each later one
        // takes over at its own instant.
        let first_later = self.sent.iter().position(|&(at, _)| at + h > t_ns).unwrap_or(self.sent.len());
        let mut twist = first_later.checked_sub(1).map_or(Twist { v_m_s: 0.0, omega_rad_s: 0.0 }, |i| self.sent[i].1);
        let switches = self.sent.iter().skip(first_later).map(|&(at, tw)| (at + h, tw)).filter(|&(s, _)| s < end);
        let mut q = pose.to_vector();
        let mut s = t_ns;
        for (until, next) in switches.chain(std::iter::once((end, twist))) {
            while s < until {
                let step = (until - s).min(MAX_SUBSTEP_NS);
                q = rk4_step(&q, 0.0, step as f64 / 1e9, |_, p| pose_rate(d, p, twist));
                s += step;
            }
            twist = next;
        }
        Pose::from_vector(q)
    }

    /// The command computed for the state at `t_ns`, with body velocities `twist`.
    pub fn sent(&mut self, t_ns: u64, twist: Twist) {
        self.sent.push_back((t_ns, twist));
        // Keep what can still act within a horizon from the next state on: everything
        // after t − h, and the one before it (acting at the start).
        let h = self.horizon_ns;
        while self.sent.len() > 1 && self.sent[1].0 + h <= t_ns {
            self.sent.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn with_no_command_in_flight_the_prediction_is_the_last_commands_motion() {
        let mut p = Predictor::new(20_000_000, 0.3);
        let start = Pose::new(1.0, 2.0, 0.0);
        assert_eq!(p.predict(&start, 0), start, "standing still before any command");
        // 1 m/s straight ahead, sent for the state at 0: acts from 20 ms on.
        p.sent(0, Twist { v_m_s: 1.0, omega_rad_s: 0.0 });
        let at_10ms = p.predict(&start, 10_000_000);
        assert!((at_10ms.x_m - 1.01).abs() < 1e-12, "10 ms of the 20 ms horizon under it: {at_10ms:?}");
        let at_40ms = p.predict(&start, 40_000_000);
        assert!((at_40ms.x_m - 1.02).abs() < 1e-12, "the whole horizon: {at_40ms:?}");
        assert_eq!(Predictor::new(0, 0.3).predict(&start, 5), start, "a zero horizon predicts nothing");
    }
}
