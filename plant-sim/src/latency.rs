//! Actuation delay (`[plant.latency]`): what the real path adds between the instant a
//! state is sampled and the instant the command computed from it reaches the wheels
//! (encoder period, CAN, Zenoh, the controller's own step). A command answering the
//! state sampled at t takes effect at t + τ, τ = `actuation_delay` + a seeded uniform
//! part in [0, `actuation_jitter`]; until then the previous command stays applied.
//! Sans-IO and deterministic: the same seed gives the same delays.

use crate::Plant;
use kinematics::delay::DelaySchedule;
use kinematics::WheelSpeeds;
use std::collections::VecDeque;

pub use kinematics::delay::LatencyParams;

/// Commands on their way to the wheels, applied to the plant at their due times.
#[derive(Debug, Clone)]
pub struct DelayLine {
    schedule: DelaySchedule,
    /// (due time, command), in due order.
    pending: VecDeque<(u64, WheelSpeeds)>,
}

impl DelayLine {
    pub fn new(params: LatencyParams) -> Self {
        Self { schedule: DelaySchedule::new(params), pending: VecDeque::new() }
    }

    /// A (finite) command answering the state sampled at `sampled_ns`; returns its due
    /// time. Commands keep their order, like frames on a bus: a command is never due
    /// before the one sent ahead of it.
    /// Drops every command on its way (an e-stop acts at once, not after the delay).
    pub fn clear(&mut self) {
        self.pending.clear();
    }

    pub fn push(&mut self, sampled_ns: u64, cmd: WheelSpeeds) -> u64 {
        let due = self.schedule.due_ns(sampled_ns);
        self.pending.push_back((due, cmd));
        due
    }

    /// Integrates `plant` from `from_ns` to `to_ns`, applying each command at its due
    /// time: sub-steps end at every due time inside the interval and are at most
    /// `max_step_ns` long.
    pub fn advance(&mut self, plant: &mut Plant, from_ns: u64, to_ns: u64, max_step_ns: u64) {
        let mut t = from_ns;
        loop {
            while let Some(&(due, cmd)) = self.pending.front() {
                if due > t {
                    break;
                }
                // Pushed commands are finite; the plant clamps them to its limits.
                let _ = plant.apply_command(cmd);
                self.pending.pop_front();
            }
            if t >= to_ns {
                return;
            }
            let next_due = self.pending.front().map_or(u64::MAX, |&(due, _)| due);
            let end = to_ns.min(next_due).min(t + max_step_ns.max(1));
            plant.step((end - t) as f64 / 1e9);
            t = end;
        }
    }
}
