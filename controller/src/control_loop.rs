//! The controller node's logic without its I/O: robot states in, wheel command,
//! telemetry and reference out. The Zenoh binary (`src/main.rs`) and the in-process
//! runner of `rig` both drive this, so they compute the same bytes.
//!
//! Time: a state stamped with the simulated clock is at t = stamp; one stamped with
//! the sender's monotonic clock is at t = stamp − (stamp of the first state), so the
//! reference is evaluated at the instant the state was measured, whatever the offset
//! between the sender's clock and ours. With [`TimeBase::Seq`] a state is at
//! t = (seq − seq of the first state) · period instead: for a plant that advances one
//! period per command and stamps its states with a wall clock (the CAN path with
//! lockstep drives, `rig hil --lockstep`).

use crate::config::{ControllerConfig, DelayPercentile, PlantRestart};
use crate::law::{ControlLaw, Law, StepOutput};
use crate::limits::{applied_twist, Limited, Limiter};
use crate::predictor::Predictor;
use crate::reference::{RefSample, ReferenceGenerator};
use kinematics::{Pose, Twist};
use proto::{
    guard, ClockKind, ControllerTelemetry, Header, LoopDelay, Reference, RobotState, Role, SenderId, WheelCommand,
};

/// The three messages the controller publishes for one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outputs {
    pub command: WheelCommand,
    pub telemetry: ControllerTelemetry,
    pub reference: Reference,
}

/// What became of one incoming state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Handled {
    /// A new state: the law stepped; publish these.
    Fresh(Outputs),
    /// The state already answered (a sender retransmitting in lockstep): the same
    /// outputs again, the law did not step.
    Repeat(Outputs),
    /// Older than the last state from this sender: dropped.
    Stale,
}

/// Where the time of a state comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TimeBase {
    /// Its stamp (simulated time, or the sender's elapsed monotonic time).
    #[default]
    Stamp,
    /// Its sequence number: one period per state after the first.
    Seq { period_ns: u64 },
}

/// Counters of the loop, for the node's logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LoopStats {
    pub fresh: u64,
    pub repeats: u64,
    pub stale: u64,
    pub non_finite_states: u64,
    pub sender_changes: u64,
    /// States ignored because their sequence number jumped further ahead than the time
    /// since the last state allows ([`max_seq_jump`]).
    pub seq_jumps: u64,
    /// Horizons taken from the plant side's loop delay (`mode = "measured"`).
    pub horizon_updates: u64,
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    sender: SenderId,
    clock: ClockKind,
    first_stamp_ns: u64,
    first_seq: u64,
    /// Added to a monotonic stream's elapsed time: where the reference was when this
    /// plant took over from a restarted one ([`PlantRestart::Continue`]).
    t_offset_ns: u64,
    last_t_ns: u64,
    /// This node's clock when the last fresh state was handled.
    last_now_ns: u64,
    last: Outputs,
}

/// States a plant publishing every `period_ns` can have published in `elapsed_ns`
/// (this node's clock) after the last one, with a margin for a plant whose clock runs
/// ahead or a burst after a stall: twice the periods, plus 16. A state whose sequence
/// number is further ahead (a forged seq of 2⁶², which would make every real state
/// after it look stale) is ignored.
pub fn max_seq_jump(elapsed_ns: u64, period_ns: u64) -> u64 {
    16 + 2 * (elapsed_ns / period_ns.max(1))
}

/// Sans-IO controller node.
#[derive(Debug, Clone)]
pub struct ControlLoop {
    law: Law,
    reference: ReferenceGenerator,
    /// `[controller.limits]`, if set: every command goes through it.
    limiter: Option<Limiter>,
    /// Delay compensation, if on.
    predictor: Option<Predictor>,
    /// `mode = "measured"`: the percentile of the plant side's loop delay it follows.
    measured: Option<DelayPercentile>,
    initial: (Law, ReferenceGenerator, Option<Predictor>),
    max_step_ns: u64,
    period_ns: u64,
    time_base: TimeBase,
    id: SenderId,
    seq: u64,
    stream: Option<Stream>,
    on_plant_restart: PlantRestart,
    /// The reference time the next stream starts at (a real-time plant restarted).
    resume_at_ns: u64,
    stats: LoopStats,
}

impl ControlLoop {
    pub fn new(config: &ControllerConfig, id: SenderId) -> Self {
        let reference = config.reference();
        let predictor = config.prediction_horizon_ns.map(|h| Predictor::new(h, config.p_offset_m));
        Self {
            law: config.law.clone(),
            limiter: config.limits.map(Limiter::new),
            initial: (config.law.clone(), reference.clone(), predictor.clone()),
            reference,
            predictor,
            measured: config.measured_percentile,
            max_step_ns: config.max_step_ns,
            period_ns: config.timing.control_period_ns,
            time_base: TimeBase::Stamp,
            id,
            seq: 0,
            stream: None,
            on_plant_restart: config.on_plant_restart,
            resume_at_ns: 0,
            stats: LoopStats::default(),
        }
    }

    /// The same loop, taking the time of each state from `time_base`.
    pub fn with_time_base(mut self, time_base: TimeBase) -> Self {
        self.time_base = time_base;
        self
    }

    pub fn stats(&self) -> LoopStats {
        self.stats
    }

    /// Handles one state. `now_ns` is this node's monotonic clock, used to stamp the
    /// outputs when the state is not in simulated time.
    pub fn handle_state(&mut self, state: &RobotState, now_ns: u64) -> Handled {
        let h = state.header;
        if let Some(done) = self.already_handled(&h, now_ns) {
            return done;
        }
        let first_stamp_ns = self.stream.map_or(h.stamp_ns, |s| s.first_stamp_ns);
        let first_seq = self.stream.map_or(h.seq, |s| s.first_seq);
        let t_offset_ns = self.stream.map_or(self.resume_at_ns, |s| s.t_offset_ns);
        let t_ns = match (self.time_base, h.clock) {
            (TimeBase::Seq { period_ns }, _) => h.seq.saturating_sub(first_seq).saturating_mul(period_ns),
            (TimeBase::Stamp, ClockKind::Sim) => h.stamp_ns,
            (TimeBase::Stamp, ClockKind::Monotonic) => t_offset_ns + h.stamp_ns.saturating_sub(first_stamp_ns),
        };
        let mut guards = 0u8;
        let mut dt_ns = self.stream.map_or(0, |s| t_ns.saturating_sub(s.last_t_ns));
        if dt_ns > self.max_step_ns {
            dt_ns = self.max_step_ns;
            guards |= guard::DT_CLAMPED;
        }
        let pose = Pose::from(state.pose);
        // With delay compensation, the law acts on the state predicted to the instant
        // its command takes effect, against the reference there.
        let (pose, t_act_ns) = match &self.predictor {
            Some(p) if pose.is_finite() => (p.predict(&pose, t_ns), t_ns + p.horizon_ns()),
            _ => (pose, t_ns),
        };
        let r = self.reference.sample_at(t_act_ns);
        let mut out = if pose.is_finite() {
            self.law.step(&pose, &r, dt_ns as f64 / 1e9)
        } else {
            self.stats.non_finite_states += 1;
            StepOutput { guards: guard::NON_FINITE_INPUT, ..Default::default() }
        };
        // The wheel limits (docs/src/model.md, "Wheel limits"), and the law told what was sent.
        // A step that could not compute a command sends zero at once, not ramped down.
        let stop = out.guards & (guard::NON_FINITE_INPUT | guard::NON_FINITE_OUTPUT) != 0;
        let limited = self.limiter.as_mut().map(|l| {
            if stop {
                l.reset();
                return Limited::unchanged(out.wheels);
            }
            let limited = l.apply(out.wheels, dt_ns as f64 / 1e9);
            self.law.applied(&limited, l.limits().adaptation);
            limited
        });
        let unlimited = out.wheels;
        let (mut v_sent, mut omega_sent) = (out.v_m_s, out.omega_rad_s);
        if let Some(l) = &limited {
            out.wheels = l.wheels;
            (v_sent, omega_sent) = applied_twist(out.v_m_s, out.omega_rad_s, out.beta_hat, l);
            guards |= if l.is_limited() { guard::COMMAND_LIMITED } else { 0 };
        }
        let header = answer_header(self.seq, &h, self.id, now_ns);
        self.seq += 1;
        if let Some(p) = &mut self.predictor {
            p.sent(t_ns, Twist { v_m_s: v_sent, omega_rad_s: omega_sent });
        }
        let mut outputs = outputs_of(header, h.seq, self.law.kind(), &r, &out, guards | out.guards);
        let limits = limited.unwrap_or_else(|| Limited::unchanged(unlimited));
        outputs.telemetry.limits_on = limited.is_some();
        outputs.telemetry.limit_factor = limits.factor;
        outputs.telemetry.unlimited = limits.unlimited.into();
        outputs.telemetry.predicted_pose = pose.into();
        if self.predictor.is_some() {
            // The telemetry is of the state's time; the reference sample is of t + h.
            outputs.telemetry.t_s = t_ns as f64 / 1e9;
            outputs.telemetry.horizon_s = (t_act_ns - t_ns) as f64 / 1e9;
        }
        let stream = Stream {
            sender: h.sender,
            clock: h.clock,
            first_stamp_ns,
            first_seq,
            t_offset_ns,
            last_t_ns: t_ns,
            last_now_ns: now_ns,
            last: outputs,
        };
        self.stream = Some(stream);
        self.stats.fresh += 1;
        Handled::Fresh(outputs)
    }

    /// A state of the current stream this loop already answered (a repeat, answered
    /// again from cache), that is older than the last one (stale), or that jumps
    /// further ahead than the time since the last one allows (ignored, as stale); a
    /// state from another source starts the loop afresh.
    fn already_handled(&mut self, h: &Header, now_ns: u64) -> Option<Handled> {
        if let Some(s) = self.stream.filter(|s| s.sender != h.sender || s.clock != h.clock) {
            // Another source took over (a restarted plant or bridge).
            self.stats.sender_changes += 1;
            let real_time = s.clock == ClockKind::Monotonic && h.clock == ClockKind::Monotonic;
            if real_time && self.on_plant_restart == PlantRestart::Continue && self.time_base == TimeBase::Stamp {
                // The reference goes on from where it would be by now.
                self.resume_at_ns = s.last_t_ns + now_ns.saturating_sub(s.last_now_ns);
                self.stream = None;
            } else {
                self.restart();
            }
        }
        let s = self.stream.as_ref()?;
        if h.seq == s.last.command.state_seq {
            self.stats.repeats += 1;
            return Some(Handled::Repeat(s.last));
        }
        if h.seq < s.last.command.state_seq {
            self.stats.stale += 1;
            return Some(Handled::Stale);
        }
        let jump = h.seq - s.last.command.state_seq;
        if jump > max_seq_jump(now_ns.saturating_sub(s.last_now_ns), self.period_ns) {
            self.stats.seq_jumps += 1;
            return Some(Handled::Stale);
        }
        None
    }

    /// The plant side's loop delay (`mode = "measured"`): the prediction horizon follows
    /// the chosen percentile of its latest window from the next state on. Ignored in
    /// other modes, and before the plant side measured anything. Returns the horizon.
    pub fn handle_loop_delay(&mut self, d: &LoopDelay) -> Option<u64> {
        let (Some(which), Some(p)) = (self.measured, &mut self.predictor) else { return None };
        if d.window.samples == 0 || !matches!(d.header.sender.role, Role::PlantSim | Role::CanBridge) {
            return None;
        }
        let ns = match which {
            DelayPercentile::P50 => d.window.p50_ns,
            DelayPercentile::P90 => d.window.p90_ns,
            DelayPercentile::P99 => d.window.p99_ns,
        };
        p.set_horizon_ns(ns);
        self.stats.horizon_updates += 1;
        Some(ns)
    }

    /// Sets the prediction horizon directly (what [`ControlLoop::handle_loop_delay`]
    /// does), e.g. to the one a recording's telemetry says a step used; ignored without
    /// delay compensation.
    pub fn set_prediction_horizon_ns(&mut self, horizon_ns: u64) {
        if let Some(p) = &mut self.predictor {
            p.set_horizon_ns(horizon_ns);
        }
    }

    /// Back to the initial estimates and reference, as at start-up.
    pub fn restart(&mut self) {
        self.law = self.initial.0.clone();
        self.reference = self.initial.1.clone();
        self.predictor = self.initial.2.clone();
        if let Some(l) = &mut self.limiter {
            l.reset();
        }
        self.stream = None;
        self.resume_at_ns = 0;
    }
}

/// The header of a controller's answer `seq` to a state of header `state`: a
/// simulated state's stamp and clock, else this node's monotonic clock `now_ns`.
pub(crate) fn answer_header(seq: u64, state: &Header, id: SenderId, now_ns: u64) -> Header {
    let stamp_ns = if state.clock == ClockKind::Sim { state.stamp_ns } else { now_ns };
    Header { seq, stamp_ns, clock: state.clock, sender: id }
}

/// The messages of one step: the command, the telemetry and the reference sample, all
/// answering state `state_seq`.
fn outputs_of(
    header: Header,
    state_seq: u64,
    kind: proto::ControllerKind,
    r: &RefSample,
    out: &StepOutput,
    guards: u8,
) -> Outputs {
    Outputs {
        command: WheelCommand { header, state_seq, wheels: out.wheels.into() },
        telemetry: ControllerTelemetry {
            header,
            state_seq,
            kind,
            t_s: r.t_s,
            x_e_m: out.error.x_e_m,
            y_e_m: out.error.y_e_m,
            theta_e_rad: out.error.theta_e_rad,
            s1: out.s1,
            s2: out.s2,
            k11: out.gains.k11,
            k12: out.gains.k12,
            k21: out.gains.k21,
            k22: out.gains.k22,
            beta1_hat: out.beta_hat[0],
            beta2_hat: out.beta_hat[1],
            v_m_s: out.v_m_s,
            omega_rad_s: out.omega_rad_s,
            wheels: out.wheels.into(),
            guards,
            horizon_s: 0.0,
            predicted_pose: proto::Pose::default(),
            limits_on: false,
            limit_factor: 1.0,
            unlimited: out.wheels.into(),
        },
        reference: r.message(header, state_seq),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::law::{AdaptiveSmc, GainSchedule, Gains, SmcParams};
    use crate::limits::{Adaptation, Saturation, WheelLimits};
    use crate::reference::Profile;
    use params::scenario::Timing;
    use proto::{Pose as WirePose, WheelSpeeds};

    fn config() -> ControllerConfig {
        let params = SmcParams {
            p_offset_m: 0.3,
            delta: [0.05; 2],
            alpha: [0.5; 2],
            gamma: [6.0; 2],
            lambda: 1.0,
            g_min: 0.1,
            beta_hat_init: [1.0, 1.0],
        };
        ControllerConfig {
            timing: Timing { control_period_ns: 1_000_000, steps: 10 },
            profile: Profile::Line { v_m_s: 1.0 },
            reference_start: Pose::new(0.0, 0.0, 0.0),
            p_offset_m: 0.3,
            max_step_ns: 100_000_000,
            law: Law::Smc {
                kind: proto::ControllerKind::Conventional,
                smc: AdaptiveSmc::new(params, GainSchedule::Fixed(Gains { k11: 5.0, k12: 5.0, k21: 5.0, k22: 5.0 })),
            },
            prediction_horizon_ns: None,
            measured_percentile: None,
            on_plant_restart: PlantRestart::Continue,
            limits: None,
        }
    }

    fn limited(saturation: Saturation, adaptation: Adaptation) -> ControllerConfig {
        let limits = WheelLimits {
            wheel_speed_limit_rad_s: 3.0,
            wheel_accel_limit_rad_s2: f64::INFINITY,
            saturation,
            adaptation,
        };
        ControllerConfig { limits: Some(limits), ..config() }
    }

    proptest::proptest! {
        /// Under conditional integration the estimates stand still across a step whose
        /// command was limited; with `applied` they move, and the command sent is
        /// within the limit either way.
        #[test]
        fn conditional_integration_holds_the_estimates_while_the_command_is_limited(
            xs in proptest::collection::vec(-3.0..3.0f64, 2..30),
            scale in proptest::bool::ANY,
        ) {
            let sat = if scale { Saturation::Scale } else { Saturation::Clip };
            let id = SenderId { role: Role::Controller, instance: 1 };
            let mut held = ControlLoop::new(&limited(sat, Adaptation::Conditional), id);
            let mut learning = ControlLoop::new(&limited(sat, Adaptation::Applied), id);
            let mut previous: Option<ControllerTelemetry> = None;
            let mut moved = false;
            let mut first_limited = false;
            for (k, x) in xs.iter().enumerate() {
                let st = state(k as u64, k as u64 * 1_000_000, ClockKind::Sim, *x);
                let Handled::Fresh(out) = held.handle_state(&st, 0) else { panic!("state {k} not fresh") };
                let Handled::Fresh(other) = learning.handle_state(&st, 0) else { panic!("state {k} not fresh") };
                let t = out.telemetry;
                first_limited |= k == 0 && t.guards & guard::COMMAND_LIMITED != 0;
                proptest::prop_assert!(t.limits_on);
                for w in [out.command.wheels, other.command.wheels] {
                    proptest::prop_assert!(w.right_rad_s.abs().max(w.left_rad_s.abs()) <= 3.0, "{w:?}");
                }
                if let Some(p) = previous.filter(|p| p.guards & guard::COMMAND_LIMITED != 0) {
                    proptest::prop_assert_eq!((t.beta1_hat, t.beta2_hat), (p.beta1_hat, p.beta2_hat), "step {}", k);
                    moved |= other.telemetry.beta1_hat != t.beta1_hat || other.telemetry.beta2_hat != t.beta2_hat;
                }
                previous = Some(t);
            }
            // A first command past the limit (β̂(0) = (1, 1), |x_e| up to 3 m: most of
            // them) is a step the two ways of adapting part at. Whether a small x_e
            // gives one is the law's to say, not this test's (x_e = 0.16 m does not).
            proptest::prop_assert!(!first_limited || moved || xs.len() < 3);
            // And such steps are not rare: the check above is not vacuous.
            proptest::prop_assert!(xs[0].abs() < 1.0 || first_limited, "x_e = {} m: not limited", xs[0]);
        }
    }

    #[test]
    fn a_limited_command_is_reported_in_the_telemetry() {
        let id = SenderId { role: Role::Controller, instance: 1 };
        let mut free = ControlLoop::new(&config(), id);
        let mut capped = ControlLoop::new(&limited(Saturation::Scale, Adaptation::Applied), id);
        let st = state(0, 0, ClockKind::Sim, -2.0);
        let (Handled::Fresh(a), Handled::Fresh(b)) = (free.handle_state(&st, 0), capped.handle_state(&st, 0)) else {
            panic!("not fresh")
        };
        let (ta, tb) = (a.telemetry, b.telemetry);
        assert!(!ta.limits_on && ta.limit_factor == 1.0 && ta.unlimited == ta.wheels, "{ta:?}");
        assert_eq!(ta.guards & guard::COMMAND_LIMITED, 0);
        assert!(tb.limits_on && tb.guards & guard::COMMAND_LIMITED != 0, "{tb:?}");
        assert_eq!(tb.unlimited, ta.wheels, "the law's own command, before the limits");
        let peak = ta.wheels.right_rad_s.abs().max(ta.wheels.left_rad_s.abs());
        assert!(peak > 3.0, "the test needs a command past the limit: {peak}");
        assert!((tb.limit_factor - 3.0 / peak).abs() < 1e-15, "{}", tb.limit_factor);
        assert_eq!(b.command.wheels, tb.wheels);
        assert!((tb.wheels.right_rad_s - tb.limit_factor * ta.wheels.right_rad_s).abs() < 1e-12);
    }

    fn state(seq: u64, stamp_ns: u64, clock: ClockKind, x_m: f64) -> RobotState {
        RobotState {
            header: Header { seq, stamp_ns, clock, sender: SenderId { role: Role::PlantSim, instance: 3 } },
            pose: WirePose { x_m, y_m: 0.0, theta_rad: 0.0 },
            wheels: WheelSpeeds::default(),
        }
    }

    const ME: SenderId = SenderId { role: Role::Controller, instance: 9 };

    #[test]
    fn repeats_answer_identically_and_stale_states_are_dropped() {
        let mut l = ControlLoop::new(&config(), ME);
        let Handled::Fresh(a) = l.handle_state(&state(0, 0, ClockKind::Sim, -0.5), 0) else { panic!() };
        assert_eq!(l.handle_state(&state(0, 0, ClockKind::Sim, -0.5), 0), Handled::Repeat(a));
        let Handled::Fresh(b) = l.handle_state(&state(1, 1_000_000, ClockKind::Sim, -0.5), 0) else { panic!() };
        assert_eq!((b.command.state_seq, b.command.header.seq, b.telemetry.t_s), (1, 1, 0.001));
        assert_eq!(b.command.header.sender, ME);
        assert_eq!(l.handle_state(&state(0, 0, ClockKind::Sim, -0.5), 0), Handled::Stale);
        assert_eq!(
            l.stats(),
            LoopStats { fresh: 2, repeats: 1, stale: 1, non_finite_states: 0, sender_changes: 0, ..Default::default() }
        );
    }

    #[test]
    fn a_seq_jump_beyond_what_the_elapsed_time_allows_is_ignored_and_the_real_states_go_on() {
        let mut l = ControlLoop::new(&config(), ME);
        let ms = 1_000_000;
        assert!(matches!(l.handle_state(&state(0, 0, ClockKind::Sim, 0.0), 0), Handled::Fresh(_)));
        // 1 ms later (one period of config()): a forged seq of 2^62, and one just past the
        // allowance of 16 + 2 · 1; then the real next state is answered.
        assert_eq!(l.handle_state(&state(1 << 62, ms, ClockKind::Sim, 0.0), ms), Handled::Stale);
        assert_eq!(l.handle_state(&state(19, ms, ClockKind::Sim, 0.0), ms), Handled::Stale);
        assert_eq!(l.stats().seq_jumps, 2);
        let Handled::Fresh(out) = l.handle_state(&state(1, ms, ClockKind::Sim, 0.0), ms) else { panic!() };
        assert_eq!(out.command.state_seq, 1);
        // After a second of silence, a jump of a thousand states is what a plant running
        // on makes: answered.
        let Handled::Fresh(out) = l.handle_state(&state(1001, 1001 * ms, ClockKind::Sim, 0.0), 1001 * ms) else {
            panic!()
        };
        assert_eq!(out.command.state_seq, 1001);
        assert_eq!(max_seq_jump(1000 * ms, ms), 2016);
    }

    #[test]
    fn a_restarted_real_time_plant_gets_the_reference_where_it_is_by_now_unless_the_scenario_says_restart() {
        let ms = 1_000_000u64;
        let from = |instance: u32, seq: u64, stamp_ns: u64| {
            let mut s = state(seq, stamp_ns, ClockKind::Monotonic, 0.0);
            s.header.sender.instance = instance;
            s
        };
        for (policy, want_t_s) in [(PlantRestart::Continue, 0.109), (PlantRestart::Restart, 0.0)] {
            let mut l = ControlLoop::new(&ControllerConfig { on_plant_restart: policy, ..config() }, ME);
            // The first plant for 10 states, 1 ms apart (our clock says the same).
            for k in 0..10 {
                l.handle_state(&from(1, k, 7_000 * ms + k * ms), 50 * ms + k * ms);
            }
            // It restarts: the new one's clock and seq start anew, 100 ms later on ours.
            let Handled::Fresh(out) = l.handle_state(&from(2, 0, 3 * ms), 159 * ms) else { panic!() };
            assert!((out.telemetry.t_s - want_t_s).abs() < 1e-9, "{policy:?}: t = {}", out.telemetry.t_s);
            let Handled::Fresh(out) = l.handle_state(&from(2, 1, 4 * ms), 160 * ms) else { panic!() };
            assert!((out.telemetry.t_s - want_t_s - 0.001).abs() < 1e-9, "{policy:?}: t = {}", out.telemetry.t_s);
            assert_eq!(l.stats().sender_changes, 1);
        }
        // A lockstep plant's time is its own: a restart starts at t = 0 whatever the policy.
        let mut l = ControlLoop::new(&config(), ME);
        for k in 0..10 {
            l.handle_state(&state(k, k * ms, ClockKind::Sim, 0.0), k * ms);
        }
        let mut s = state(0, 0, ClockKind::Sim, 0.0);
        s.header.sender.instance = 4;
        let Handled::Fresh(out) = l.handle_state(&s, 20 * ms) else { panic!() };
        assert_eq!(out.telemetry.t_s, 0.0);
    }

    #[test]
    fn monotonic_states_use_the_senders_elapsed_time_and_our_stamp() {
        let mut l = ControlLoop::new(&config(), ME);
        l.handle_state(&state(0, 5_000_000_000, ClockKind::Monotonic, 0.0), 77);
        let Handled::Fresh(out) = l.handle_state(&state(1, 5_002_000_000, ClockKind::Monotonic, 0.0), 88) else {
            panic!()
        };
        assert_eq!(out.telemetry.t_s, 0.002, "t from the first state's stamp");
        assert_eq!((out.command.header.stamp_ns, out.command.header.clock), (88, ClockKind::Monotonic));
        // A long gap is clamped for the adaptive law and flagged.
        let Handled::Fresh(out) = l.handle_state(&state(2, 9_000_000_000, ClockKind::Monotonic, 0.0), 99) else {
            panic!()
        };
        assert_ne!(out.telemetry.guards & guard::DT_CLAMPED, 0);
    }

    #[test]
    fn with_the_seq_time_base_a_state_is_one_period_after_the_previous_one_whatever_its_stamp() {
        let mut l = ControlLoop::new(&config(), ME).with_time_base(TimeBase::Seq { period_ns: 20_000_000 });
        let Handled::Fresh(a) = l.handle_state(&state(7, 5_000_000_000, ClockKind::Monotonic, 0.0), 1) else {
            panic!()
        };
        assert_eq!(a.telemetry.t_s, 0.0, "the first state is t = 0");
        let Handled::Fresh(b) = l.handle_state(&state(8, 5_900_000_000, ClockKind::Monotonic, 0.0), 2) else {
            panic!()
        };
        assert_eq!(b.telemetry.t_s, 0.02, "one period later, not 0.9 s");
        let Handled::Fresh(c) = l.handle_state(&state(10, 5_910_000_000, ClockKind::Monotonic, 0.0), 3) else {
            panic!()
        };
        assert_eq!(c.telemetry.t_s, 0.06);
        assert_eq!(c.telemetry.guards & guard::DT_CLAMPED, 0);
    }

    fn loop_delay(role: Role, p50_ms: u64, p90_ms: u64) -> LoopDelay {
        let mut m = proto::DelayMeter::new();
        m.record(p50_ms * 1_000_000);
        let header =
            Header { seq: 0, stamp_ns: 0, clock: ClockKind::Monotonic, sender: SenderId { role, instance: 1 } };
        let mut d = m.message(header);
        (d.window.p50_ns, d.window.p90_ns) = (p50_ms * 1_000_000, p90_ms * 1_000_000);
        d
    }

    #[test]
    fn a_measured_horizon_follows_the_plant_sides_loop_delay() {
        let measured = ControllerConfig {
            prediction_horizon_ns: Some(5_000_000),
            measured_percentile: Some(DelayPercentile::P90),
            ..config()
        };
        let mut l = ControlLoop::new(&measured, ME);
        let Handled::Fresh(a) = l.handle_state(&state(0, 0, ClockKind::Sim, 0.0), 0) else { panic!() };
        assert_eq!(a.reference.t_s, 0.005, "the initial horizon until a measurement");
        assert_eq!(l.handle_loop_delay(&loop_delay(Role::Tool, 10, 30)), None, "only the plant side measures");
        assert_eq!(l.handle_loop_delay(&loop_delay(Role::CanBridge, 10, 30)), Some(30_000_000));
        let Handled::Fresh(b) = l.handle_state(&state(1, 1_000_000, ClockKind::Sim, 0.0), 0) else { panic!() };
        assert!((b.reference.t_s - 0.031).abs() < 1e-12, "the p90 of the window: {}", b.reference.t_s);
        let fixed = ControllerConfig { prediction_horizon_ns: Some(5_000_000), ..config() };
        let mut f = ControlLoop::new(&fixed, ME);
        assert_eq!(f.handle_loop_delay(&loop_delay(Role::CanBridge, 10, 30)), None, "a fixed horizon stays");
    }

    #[test]
    fn a_non_finite_state_gives_a_zero_command() {
        let mut l = ControlLoop::new(&config(), ME);
        let Handled::Fresh(out) = l.handle_state(&state(0, 0, ClockKind::Sim, f64::NAN), 0) else { panic!() };
        assert_eq!(out.command.wheels, WheelSpeeds::default());
        assert_ne!(out.telemetry.guards & guard::NON_FINITE_INPUT, 0);
        assert_eq!(l.stats().non_finite_states, 1);
    }
}
