//! The simulator's two clocks, sans-IO.
//!
//! * [`Lockstep`]: the state of step k is published, and the plant advances only when
//!   the command answering step k arrives. Deterministic, and as fast as the round
//!   trip allows.
//! * [`RealTime`]: the plant advances with the wall clock (passed in as `now_ns`), the
//!   latest command held; late and missing commands are counted.

use crate::latency::DelayLine;
use crate::{Plant, PlantConfig};
use proto::{ClockKind, DelayMeter, Header, LoopDelay, RobotState, SenderId, SimPhase, SimStatus, WheelCommand};

/// Counters reported in [`SimStatus`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    pub late_commands: u64,
    pub missing_commands: u64,
    pub rejected_commands: u64,
    pub malformed_messages: u64,
    /// Commands for a step other than the one awaited (duplicates, strays).
    pub ignored_commands: u64,
}

/// What a command did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandOutcome {
    /// Applied; in lockstep the plant advanced one step.
    Applied,
    /// Not finite: counted, not applied (the previous command stays held).
    Rejected,
    /// Answers a step other than the awaited one: counted, not applied.
    Ignored,
    /// Real time: applied, but after its step had been integrated.
    Late,
}

fn state_msg(plant: &mut Plant, header: Header) -> RobotState {
    let (pose, wheels) = plant.measure();
    RobotState { header, pose: pose.into(), wheels: wheels.into() }
}

/// The e-stop of plant-sim, as a drive's: engaging drops the commands on their way
/// and sets the wheels' command to zero at once (the plant's limits and motor lag
/// still apply, as a real wheel's inertia would); while engaged every command acts as
/// zero; releasing lets the next command act.
fn estop_wheels(flag: &mut bool, engaged: bool, plant: &mut Plant, delay: &mut Option<DelayLine>) {
    *flag = engaged;
    if engaged {
        zero_wheels(plant, delay);
    }
}

/// Drops the commands on their way to the wheels and commands zero at once.
fn zero_wheels(plant: &mut Plant, delay: &mut Option<DelayLine>) {
    if let Some(d) = delay {
        d.clear();
    }
    let _ = plant.apply_command(kinematics::WheelSpeeds::default());
}

/// Lockstep clock: simulated time k·dt, stamped [`ClockKind::Sim`].
#[derive(Debug, Clone)]
pub struct Lockstep {
    plant: Plant,
    /// Commands on their way to the wheels (`[plant.latency]`), if delayed.
    delay: Option<DelayLine>,
    period_ns: u64,
    steps: u64,
    k: u64,
    id: SenderId,
    current: Option<RobotState>,
    counters: Counters,
    status_seq: u64,
    rtts_ns: Vec<u64>,
    /// Loop delay of every applied command, in simulated time: the configured delay.
    loop_delay: DelayMeter,
    /// E-stop engaged: the wheels are held at zero, commands act as zero.
    estop: bool,
    /// The state seq the last command ignored while a state awaited its answer named,
    /// and the step it came at (a controller answering the wrong seq).
    last_wrong_seq: Option<(u64, u64)>,
}

impl Lockstep {
    pub fn new(config: &PlantConfig, id: SenderId) -> Self {
        Self {
            plant: Plant::new(config.plant.clone()),
            delay: config.plant.latency.clone().map(DelayLine::new),
            period_ns: config.timing.control_period_ns,
            steps: config.timing.steps,
            k: 0,
            id,
            current: None,
            counters: Counters::default(),
            status_seq: 0,
            rtts_ns: Vec::with_capacity(config.timing.steps as usize),
            loop_delay: DelayMeter::new(),
            estop: false,
            last_wrong_seq: None,
        }
    }

    /// Engages or releases the e-stop ([`estop_wheels`]).
    pub fn set_estop(&mut self, engaged: bool) {
        estop_wheels(&mut self.estop, engaged, &mut self.plant, &mut self.delay);
    }

    /// The state seq named by the last command ignored because it answered another
    /// state than the one awaiting its answer, and the step then awaiting it.
    pub fn last_wrong_seq(&self) -> Option<(u64, u64)> {
        self.last_wrong_seq
    }

    /// The step awaiting its command.
    pub fn step_index(&self) -> u64 {
        self.k
    }

    pub fn finished(&self) -> bool {
        self.k >= self.steps
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The state of the current step (the same message every time it is asked for,
    /// so a retransmission is identical).
    pub fn state(&mut self) -> RobotState {
        if let Some(s) = self.current {
            return s;
        }
        let header = Header { seq: self.k, stamp_ns: self.k * self.period_ns, clock: ClockKind::Sim, sender: self.id };
        let s = state_msg(&mut self.plant, header);
        self.current = Some(s);
        s
    }

    /// Handles a command; `rtt_ns` is the measured time since the state was first
    /// published (for the latency summary), if the caller measures it.
    pub fn handle_command(&mut self, cmd: &WheelCommand, rtt_ns: Option<u64>) -> CommandOutcome {
        if self.finished() || cmd.state_seq != self.k || self.current.is_none() {
            if self.current.is_some() && !self.finished() && cmd.state_seq > self.k {
                self.last_wrong_seq = Some((cmd.state_seq, self.k));
            }
            self.counters.ignored_commands += 1;
            return CommandOutcome::Ignored;
        }
        let wheels = if self.estop { kinematics::WheelSpeeds::default() } else { cmd.wheels.into() };
        let outcome = match (&mut self.delay, cmd.wheels.is_finite()) {
            (_, false) => {
                self.counters.rejected_commands += 1;
                CommandOutcome::Rejected
            }
            (None, true) => {
                let _ = self.plant.apply_command(wheels);
                self.loop_delay.record(0);
                CommandOutcome::Applied
            }
            (Some(d), true) => {
                let sampled = self.k * self.period_ns;
                self.loop_delay.record(d.push(sampled, wheels) - sampled);
                CommandOutcome::Applied
            }
        };
        // A rejected command still ends the step, with the previous command held: the
        // plant, like a drive, cannot stop time.
        self.rtts_ns.extend(rtt_ns);
        let t_ns = self.k * self.period_ns;
        match &mut self.delay {
            None => self.plant.step(self.period_ns as f64 / 1e9),
            // The step, with each command applied at its due time in simulated time.
            Some(d) => d.advance(&mut self.plant, t_ns, t_ns + self.period_ns, self.period_ns),
        }
        self.k += 1;
        self.current = None;
        outcome
    }

    /// Sets the count of undecodable command payloads (counted by the transport).
    pub fn set_malformed(&mut self, count: u64) {
        self.counters.malformed_messages = count;
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// A status message; `failed` marks a run that gave up.
    pub fn status(&mut self, failed: bool) -> SimStatus {
        let phase = if failed {
            SimPhase::Failed
        } else if self.finished() {
            SimPhase::Finished
        } else {
            SimPhase::Running
        };
        let header =
            Header { seq: self.status_seq, stamp_ns: self.k * self.period_ns, clock: ClockKind::Sim, sender: self.id };
        self.status_seq += 1;
        status(header, phase, self.k, self.steps, &self.counters, &mut self.rtts_ns.clone())
    }

    /// The loop delay so far, stamped in simulated time like the status.
    pub fn loop_delay(&mut self) -> LoopDelay {
        let header = Header { seq: 0, stamp_ns: self.k * self.period_ns, clock: ClockKind::Sim, sender: self.id };
        self.loop_delay.message(header)
    }
}

fn status(
    header: Header,
    phase: SimPhase,
    steps_done: u64,
    steps_total: u64,
    c: &Counters,
    rtts: &mut [u64],
) -> SimStatus {
    SimStatus {
        header,
        phase,
        steps_done,
        steps_total,
        late_commands: c.late_commands,
        missing_commands: c.missing_commands,
        rejected_commands: c.rejected_commands,
        malformed_messages: c.malformed_messages,
        latency: proto::delay::summarize(rtts),
    }
}

/// Real-time clock: the caller ticks it at the control rate with its monotonic time;
/// states are stamped [`ClockKind::Monotonic`].
#[derive(Debug, Clone)]
pub struct RealTime {
    plant: Plant,
    /// Commands held until their due time (`[plant.latency]`), if delayed.
    delay: Option<DelayLine>,
    period_ns: u64,
    steps: u64,
    k: u64,
    id: SenderId,
    last_tick_ns: Option<u64>,
    /// Publish time of each state, by seq.
    sent_ns: Vec<u64>,
    /// `state_seq` of the held command, if any.
    held_seq: Option<u64>,
    fresh_since_tick: bool,
    counters: Counters,
    status_seq: u64,
    rtts_ns: Vec<u64>,
    /// Loop delay of every applied command, on the caller's monotonic clock.
    loop_delay: DelayMeter,
    /// E-stop engaged: the wheels are held at zero, commands act as zero.
    estop: bool,
    /// Zero the wheels when no command came for this long (`None`: hold the last one).
    command_timeout_ns: Option<u64>,
    /// Arrival of the last applied command.
    last_command_ns: Option<u64>,
    /// The wheels were zeroed for want of commands, until the next command.
    timed_out: bool,
    gaps: CommandGaps,
}

/// Real time with a command timeout: the gaps in the commands that zeroed the wheels.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CommandGaps {
    /// Times the wheels were zeroed for want of commands.
    pub timeouts: u64,
    /// Ticks integrated with the wheels so zeroed.
    pub zero_ticks: u64,
    /// The longest time between two applied commands (or since the last, if none
    /// came after it), over the run.
    pub longest_ns: u64,
}

impl RealTime {
    pub fn new(config: &PlantConfig, id: SenderId) -> Self {
        Self {
            plant: Plant::new(config.plant.clone()),
            delay: config.plant.latency.clone().map(DelayLine::new),
            period_ns: config.timing.control_period_ns,
            steps: config.timing.steps,
            k: 0,
            id,
            last_tick_ns: None,
            sent_ns: Vec::with_capacity(config.timing.steps as usize),
            held_seq: None,
            fresh_since_tick: false,
            counters: Counters::default(),
            status_seq: 0,
            rtts_ns: Vec::with_capacity(config.timing.steps as usize),
            loop_delay: DelayMeter::new(),
            estop: false,
            command_timeout_ns: None,
            last_command_ns: None,
            timed_out: false,
            gaps: CommandGaps::default(),
        }
    }

    /// Zero the wheels once no command came for `timeout_ns` after the last one, as
    /// the CAN bridge's command timeout and the drives' watchdog do on the robot.
    pub fn with_command_timeout(mut self, timeout_ns: u64) -> Self {
        self.command_timeout_ns = Some(timeout_ns);
        self
    }

    pub fn command_gaps(&self) -> CommandGaps {
        self.gaps
    }

    /// Engages or releases the e-stop ([`estop_wheels`]).
    pub fn set_estop(&mut self, engaged: bool) {
        estop_wheels(&mut self.estop, engaged, &mut self.plant, &mut self.delay);
    }

    /// At a tick: zero the wheels if the command timeout passed since the last command.
    fn check_command_timeout(&mut self, now_ns: u64) {
        let (Some(timeout), Some(last)) = (self.command_timeout_ns, self.last_command_ns) else { return };
        let gap = now_ns.saturating_sub(last);
        self.gaps.longest_ns = self.gaps.longest_ns.max(gap);
        if gap > timeout && !self.timed_out {
            self.timed_out = true;
            self.gaps.timeouts += 1;
            zero_wheels(&mut self.plant, &mut self.delay);
        }
        if self.timed_out {
            self.gaps.zero_ticks += 1;
        }
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    pub fn finished(&self) -> bool {
        self.k >= self.steps
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// One tick at `now_ns`: integrate the time since the previous tick with the held
    /// command (in sub-steps of at most one period), then return the state to publish.
    pub fn tick(&mut self, now_ns: u64) -> RobotState {
        self.check_command_timeout(now_ns);
        if let Some(last) = self.last_tick_ns {
            if !self.fresh_since_tick {
                self.counters.missing_commands += 1;
            }
            match &mut self.delay {
                None => {
                    let mut left = now_ns.saturating_sub(last);
                    while left > 0 {
                        let h = left.min(self.period_ns);
                        self.plant.step(h as f64 / 1e9);
                        left -= h;
                    }
                }
                Some(d) => d.advance(&mut self.plant, last, now_ns.max(last), self.period_ns),
            }
        }
        self.last_tick_ns = Some(now_ns);
        self.fresh_since_tick = false;
        let header = Header { seq: self.k, stamp_ns: now_ns, clock: ClockKind::Monotonic, sender: self.id };
        self.sent_ns.push(now_ns);
        self.k += 1;
        state_msg(&mut self.plant, header)
    }

    /// A command arrived at `now_ns`. The newest command is held; one answering a
    /// state older than the last published one arrived late.
    pub fn handle_command(&mut self, cmd: &WheelCommand, now_ns: u64) -> CommandOutcome {
        let Some(&sent) = self.sent_ns.get(cmd.state_seq as usize) else {
            self.counters.ignored_commands += 1;
            return CommandOutcome::Ignored;
        };
        if self.held_seq.is_some_and(|h| cmd.state_seq <= h) {
            self.counters.ignored_commands += 1;
            return CommandOutcome::Ignored;
        }
        if !cmd.wheels.is_finite() {
            self.counters.rejected_commands += 1;
            return CommandOutcome::Rejected;
        }
        let wheels = if self.estop { kinematics::WheelSpeeds::default() } else { cmd.wheels.into() };
        let effect_ns = match &mut self.delay {
            None => {
                let _ = self.plant.apply_command(wheels);
                now_ns
            }
            // Held until due: the delay runs from the state's sample instant (a
            // command that arrives after its due time acts at once).
            Some(d) => d.push(sent, wheels).max(now_ns),
        };
        self.loop_delay.record(effect_ns.saturating_sub(sent));
        self.rtts_ns.push(now_ns.saturating_sub(sent));
        self.held_seq = Some(cmd.state_seq);
        if let Some(last) = self.last_command_ns {
            self.gaps.longest_ns = self.gaps.longest_ns.max(now_ns.saturating_sub(last));
        }
        self.last_command_ns = Some(now_ns);
        self.timed_out = false;
        if cmd.state_seq + 1 == self.k {
            self.fresh_since_tick = true;
            CommandOutcome::Applied
        } else {
            self.counters.late_commands += 1;
            CommandOutcome::Late
        }
    }

    /// Sets the count of undecodable command payloads (counted by the transport).
    pub fn set_malformed(&mut self, count: u64) {
        self.counters.malformed_messages = count;
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    pub fn status(&mut self, now_ns: u64, failed: bool) -> SimStatus {
        let phase = if failed {
            SimPhase::Failed
        } else if self.finished() {
            SimPhase::Finished
        } else {
            SimPhase::Running
        };
        let header = Header { seq: self.status_seq, stamp_ns: now_ns, clock: ClockKind::Monotonic, sender: self.id };
        self.status_seq += 1;
        status(header, phase, self.k, self.steps, &self.counters, &mut self.rtts_ns.clone())
    }

    /// The loop delay so far, stamped `now_ns`.
    pub fn loop_delay(&mut self, now_ns: u64) -> LoopDelay {
        let header = Header { seq: 0, stamp_ns: now_ns, clock: ClockKind::Monotonic, sender: self.id };
        self.loop_delay.message(header)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::latency::{DelayLine, LatencyParams};
    use crate::{NoiseParams, PlantParams};
    use kinematics::{Geometry, Pose};
    use params::scenario::Timing;
    use proto::{Role, WheelSpeeds};

    const ID: SenderId = SenderId { role: Role::PlantSim, instance: 1 };

    fn config(steps: u64) -> PlantConfig {
        PlantConfig {
            timing: Timing { control_period_ns: 1_000_000, steps },
            plant: PlantParams {
                geometry: Geometry { wheel_radius_m: 0.15, half_track_m: 0.75, p_offset_m: 0.3 },
                start: Pose::new(0.0, 0.0, 0.0),
                wheel_speed_limit_rad_s: f64::INFINITY,
                motor_time_constant_s: 0.0,
                noise: NoiseParams::OFF,
                latency: None,
            },
            mujoco: None,
        }
    }

    fn cmd(state_seq: u64, w: f64) -> WheelCommand {
        WheelCommand {
            header: Header {
                seq: state_seq,
                stamp_ns: 0,
                clock: ClockKind::Sim,
                sender: SenderId { role: Role::Controller, instance: 0 },
            },
            state_seq,
            wheels: WheelSpeeds { right_rad_s: w, left_rad_s: w },
        }
    }

    #[test]
    fn an_engaged_estop_holds_the_wheels_at_zero_whatever_is_commanded() {
        let mut l = Lockstep::new(&config(4), ID);
        l.state();
        l.handle_command(&cmd(0, 10.0), None);
        let moving = l.state().pose.x_m;
        assert!(moving > 0.0);
        l.set_estop(true);
        l.handle_command(&cmd(1, 10.0), None);
        assert_eq!(l.state().pose.x_m, moving, "no motion while engaged");
        l.set_estop(false);
        l.handle_command(&cmd(2, 10.0), None);
        assert!(l.state().pose.x_m > moving, "a command acts again once released");

        let mut r = RealTime::new(&config(4), ID);
        r.tick(0);
        r.handle_command(&cmd(0, 10.0), 0);
        let x1 = r.tick(1_000_000).pose.x_m;
        assert!(x1 > 0.0);
        r.set_estop(true);
        assert_eq!(r.tick(2_000_000).pose.x_m, x1, "the held command is dropped at once");
        r.handle_command(&cmd(2, 10.0), 2_000_000);
        assert_eq!(r.tick(3_000_000).pose.x_m, x1);
    }

    #[test]
    fn lockstep_advances_only_on_the_awaited_command() {
        let mut l = Lockstep::new(&config(3), ID);
        let s0 = l.state();
        assert_eq!((s0.header.seq, s0.header.stamp_ns), (0, 0));
        assert_eq!(l.state(), s0, "a retransmitted state is identical");
        assert_eq!(l.handle_command(&cmd(1, 10.0), None), CommandOutcome::Ignored);
        assert_eq!(l.handle_command(&cmd(0, 10.0), Some(5)), CommandOutcome::Applied);
        assert_eq!(l.handle_command(&cmd(0, 10.0), None), CommandOutcome::Ignored, "duplicate");
        let s1 = l.state();
        assert_eq!((s1.header.seq, s1.header.stamp_ns), (1, 1_000_000));
        assert!((s1.pose.x_m - 0.15 * 10.0 * 1e-3).abs() < 1e-15);
        assert_eq!(l.handle_command(&cmd(1, f64::NAN), None), CommandOutcome::Rejected);
        let s2 = l.state();
        assert!((s2.pose.x_m - 2.0 * 0.15 * 10.0 * 1e-3).abs() < 1e-15, "the previous command stays held");
        l.handle_command(&cmd(2, 0.0), None);
        assert!(l.finished());
        let st = l.status(false);
        assert_eq!((st.phase, st.steps_done, st.rejected_commands), (SimPhase::Finished, 3, 1));
        assert_eq!(l.counters().ignored_commands, 2);
        assert_eq!(st.latency.samples, 1);
    }

    #[test]
    fn real_time_counts_missing_and_late_commands() {
        let mut r = RealTime::new(&config(100), ID);
        let s0 = r.tick(1_000);
        assert_eq!(s0.header.clock, ClockKind::Monotonic);
        assert_eq!(r.handle_command(&cmd(0, 10.0), 1_200), CommandOutcome::Applied);
        let _s1 = r.tick(1_001_000);
        // No command for state 1 before the next tick: missing, previous command held.
        let s2 = r.tick(2_001_000);
        assert!((s2.pose.x_m - 2.0 * 0.15 * 10.0 * 1e-3).abs() < 1e-12, "held for both periods: {}", s2.pose.x_m);
        // The command for state 1 arrives after state 2 went out: late.
        assert_eq!(r.handle_command(&cmd(1, 0.0), 2_100_000), CommandOutcome::Late);
        // An older one than the held one is ignored.
        assert_eq!(r.handle_command(&cmd(0, 5.0), 2_200_000), CommandOutcome::Ignored);
        assert_eq!(r.handle_command(&cmd(99, 5.0), 2_200_000), CommandOutcome::Ignored, "never published");
        let st = r.status(2_300_000, false);
        assert_eq!((st.missing_commands, st.late_commands), (1, 1));
        assert_eq!(st.latency.samples, 2);
        assert_eq!(st.latency.p50_ns, 200, "rtts 200 and 1 099 000 ns: the nearest-rank median is the lower");
    }

    fn delayed(steps: u64, delay_ns: u64, jitter_ns: u64) -> PlantConfig {
        let mut c = config(steps);
        c.plant.latency = Some(LatencyParams::uniform(delay_ns, jitter_ns, 7));
        c
    }

    /// Runs `l` with the command `w(k)` at each step; the states.
    fn run(l: &mut Lockstep, w: impl Fn(u64) -> f64) -> Vec<RobotState> {
        let mut states = vec![];
        while !l.finished() {
            let s = l.state();
            states.push(s);
            l.handle_command(&cmd(s.header.seq, w(s.header.seq)), None);
        }
        states
    }

    #[test]
    fn a_zero_delay_gives_the_undelayed_states_bit_for_bit() {
        let w = |k: u64| 10.0 * ((k as f64) * 0.01).sin() + if k.is_multiple_of(7) { f64::NAN } else { 0.0 };
        let plain = run(&mut Lockstep::new(&config(300), ID), w);
        let zero = run(&mut Lockstep::new(&delayed(300, 0, 0), ID), w);
        assert_eq!(plain, zero);
    }

    #[test]
    fn a_command_takes_effect_its_delay_after_the_state_it_answers() {
        // 2.5 periods: the command answering state 0 acts from t = 2.5 ms on.
        let states = run(&mut Lockstep::new(&delayed(6, 2_500_000, 0), ID), |_| 10.0);
        for s in &states[..3] {
            assert_eq!((s.pose.x_m, s.pose.y_m), (0.0, 0.0), "moved before the delay at seq {}", s.header.seq);
        }
        // From then on, straight ahead at r·ω = 1.5 m/s: 0.5 ms of it by state 3.
        for (k, s) in states.iter().enumerate().skip(3) {
            let want = 1.5 * (k as f64 - 2.5) * 1e-3;
            assert!((s.pose.x_m - want).abs() < 1e-12, "seq {k}: x {} m, expected {want} m", s.pose.x_m);
        }
    }

    #[test]
    fn jittered_delays_are_seeded_bounded_and_keep_their_order() {
        let a = run(&mut Lockstep::new(&delayed(200, 3_000_000, 4_000_000), ID), |k| (k % 13) as f64);
        let b = run(&mut Lockstep::new(&delayed(200, 3_000_000, 4_000_000), ID), |k| (k % 13) as f64);
        assert_eq!(a, b, "the same seed gives the same run");
        let mut line = DelayLine::new(LatencyParams::uniform(3, 1000, 1));
        let mut last = 0;
        let dues: Vec<u64> = (0..500).map(|k| line.push(k * 10, kinematics::WheelSpeeds::ZERO)).collect();
        for (k, &due) in dues.iter().enumerate() {
            let sampled = k as u64 * 10;
            assert!(due >= sampled + 3 && due >= last, "due {due} for a state sampled at {sampled}");
            // Bounded by its own jitter, unless an earlier command was due later still.
            assert!(due <= (sampled + 3 + 1000).max(last), "due {due}");
            last = due;
        }
        assert!(dues.windows(2).any(|w| w[1] - w[0] != 10), "no jitter seen");
    }

    #[test]
    fn real_time_with_a_command_timeout_zeroes_the_wheels_in_a_gap_and_resumes() {
        let config = config(1000);
        let period = config.timing.control_period_ns;
        let mut rt = RealTime::new(&config, ID).with_command_timeout(10 * period);
        let mut now = 0;
        for k in 0..5 {
            rt.tick(now);
            assert_eq!(rt.handle_command(&cmd(k, 5.0), now + 1000), CommandOutcome::Applied);
            now += period;
        }
        // Commands stop: the wheels keep the last one until the timeout, then go to zero.
        let mut speeds = Vec::new();
        for _ in 0..30 {
            speeds.push(rt.tick(now).wheels.right_rad_s);
            now += period;
        }
        assert!(speeds[5] > 1.0, "{speeds:?}");
        assert!(speeds[20..].iter().all(|w| w.abs() < 1e-9), "{speeds:?}");
        let g = rt.command_gaps();
        assert_eq!(g.timeouts, 1);
        assert!((15..=20).contains(&g.zero_ticks), "{g:?}");
        // A command again: driving resumes, the gap is on record.
        let k = rt.k - 1;
        assert_eq!(rt.handle_command(&cmd(k, 5.0), now), CommandOutcome::Applied);
        rt.tick(now + period);
        assert!(rt.tick(now + 2 * period).wheels.right_rad_s > 1.0);
        assert!(rt.command_gaps().longest_ns >= 30 * period, "{:?}", rt.command_gaps());
        assert_eq!(rt.command_gaps().timeouts, 1);
        // Without a timeout the last command is held however long the gap.
        let mut held = RealTime::new(&config, ID);
        held.tick(0);
        held.handle_command(&cmd(0, 5.0), 1000);
        let last = (1..100).map(|k| held.tick(k * period).wheels.right_rad_s).last().unwrap();
        assert!(last > 1.0);
    }

    #[test]
    fn real_time_holds_a_command_until_its_due_time() {
        let mut r = RealTime::new(&delayed(100, 1_500_000, 0), ID);
        r.tick(0);
        assert_eq!(r.handle_command(&cmd(0, 10.0), 100_000), CommandOutcome::Applied);
        let s1 = r.tick(1_000_000);
        assert_eq!(s1.pose.x_m, 0.0, "not due before 1.5 ms");
        let s2 = r.tick(2_000_000);
        assert!((s2.pose.x_m - 1.5 * 0.5e-3).abs() < 1e-12, "0.5 ms of motion: {}", s2.pose.x_m);
    }
}
