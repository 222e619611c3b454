//! How a run ended (docs/src/model.md, "Verdict"): `tracked`, `diverged` or `incomplete`,
//! in summary.json and as the exit status of `rig` (0 only for `tracked`).

use crate::run::trace::Row;
use params::scenario::Safety;
use proto::{guard, ControllerTelemetry, RobotState};
use serde::{Deserialize, Serialize};

/// Exit status of a run that diverged.
pub const EXIT_DIVERGED: u8 = 3;
/// Exit status of a run that is incomplete.
pub const EXIT_INCOMPLETE: u8 = 4;
/// Exit status of a run that stayed within `[safety]` but missed `[verdict]`.
pub const EXIT_OFF_TRACK: u8 = 5;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Every step recorded, nothing crossed a bound of `[safety]`, and from
    /// `[verdict] settle_time_s` on every state within its tolerances.
    Tracked,
    /// Bounded and complete, but a state after the settling time outside a tolerance
    /// of `[verdict]`.
    OffTrack,
    /// A non-finite state or estimate, or a bound of `[safety]` crossed.
    Diverged,
    /// Steps missing from the record, a process that died, a stop before the end.
    Incomplete,
}

/// The first step that crossed a bound.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Crossing {
    /// `safety.max_position_error_m`, `safety.max_wheel_speed_rad_s` or `finite`.
    pub bound: String,
    /// The bound's value (null for `finite`).
    pub limit: Option<f64>,
    /// What the step had (null when it was not a number).
    pub value: Option<f64>,
    pub t_s: f64,
    /// The state's sequence number.
    pub step: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    pub outcome: Outcome,
    /// One line for people: which bound was crossed and when, or what is missing.
    pub reason: String,
    pub crossing: Option<Crossing>,
}

impl Verdict {
    /// From the rows' first crossing (if any) and what cut the run short (if
    /// anything): a crossing makes the run diverged even when it was then stopped.
    pub fn judge(crossing: Option<Crossing>, cut_short: Option<String>) -> Self {
        Self::judge_tracking(crossing, cut_short, None)
    }

    /// As [`Verdict::judge`], and a complete, bounded run whose first `miss` of a
    /// `[verdict]` tolerance is given is `off_track`.
    pub fn judge_tracking(crossing: Option<Crossing>, cut_short: Option<String>, miss: Option<Crossing>) -> Self {
        match (crossing, cut_short, miss) {
            (Some(c), _, _) => Verdict { outcome: Outcome::Diverged, reason: c.describe(), crossing: Some(c) },
            (None, Some(why), _) => Verdict { outcome: Outcome::Incomplete, reason: why, crossing: None },
            (None, None, Some(m)) => Verdict { outcome: Outcome::OffTrack, reason: m.describe(), crossing: Some(m) },
            (None, None, None) => {
                Verdict { outcome: Outcome::Tracked, reason: "every step within [safety]".into(), crossing: None }
            }
        }
    }

    /// `Ok` for a tracked run, the error `rig` exits with otherwise.
    pub fn require_tracked(&self, what: &str) -> Result<(), NotTracked> {
        match self.outcome {
            Outcome::Tracked => Ok(()),
            outcome => Err(NotTracked { outcome, what: what.to_owned(), reason: self.reason.clone() }),
        }
    }
}

impl Crossing {
    /// One line for people: which bound was crossed, when, and by what.
    pub fn describe(&self) -> String {
        if self.bound.starts_with("verdict.") {
            let (limit, value) = (self.limit.unwrap_or(f64::NAN), self.value.unwrap_or(f64::NAN));
            return format!(
                "{} = {limit} missed at t = {} s (step {}), after the settling time: {value:.6e}",
                self.bound, self.t_s, self.step
            );
        }
        match (self.limit, self.value) {
            (Some(limit), Some(value)) => {
                format!("{} = {limit} crossed at t = {} s (step {}): {value:.6e}", self.bound, self.t_s, self.step)
            }
            _ => format!("a non-finite state, estimate or command at t = {} s (step {})", self.t_s, self.step),
        }
    }
}

/// A run that did not track: `rig` prints it and exits with [`NotTracked::exit_code`].
#[derive(Debug, Clone, thiserror::Error)]
#[error("{what} {}: {reason}", outcome_name(*outcome))]
pub struct NotTracked {
    pub outcome: Outcome,
    pub what: String,
    pub reason: String,
}

fn outcome_name(o: Outcome) -> &'static str {
    match o {
        Outcome::Tracked => "tracked",
        Outcome::Diverged => "diverged",
        Outcome::Incomplete => "is incomplete",
        Outcome::OffTrack => "is off track",
    }
}

impl NotTracked {
    pub fn exit_code(&self) -> u8 {
        match self.outcome {
            Outcome::Diverged => EXIT_DIVERGED,
            Outcome::OffTrack => EXIT_OFF_TRACK,
            _ => EXIT_INCOMPLETE,
        }
    }
}

impl Outcome {
    pub const fn name(self) -> &'static str {
        match self {
            Outcome::Tracked => "tracked",
            Outcome::Diverged => "diverged",
            Outcome::Incomplete => "incomplete",
            Outcome::OffTrack => "off_track",
        }
    }
}

/// The first state after `[verdict] settle_time_s` outside a tolerance, by the rig's
/// judgment of each (`judged`); none without a `[verdict]`.
pub fn first_miss(safety: &Safety, judged: &[crate::run::judge::Judged], steps: &[u64]) -> Option<Crossing> {
    let v = safety.tracking?;
    judged.iter().zip(steps).filter(|(j, _)| j.t_s >= v.settle_time_s).find_map(|(j, &step)| {
        let at = |bound: &str, limit: f64, value: f64| {
            Some(Crossing { bound: bound.to_owned(), limit: Some(limit), value: Some(value), t_s: j.t_s, step })
        };
        let (position, heading) = (j.error.position_m(), j.error.theta_e_rad.abs());
        if position > v.position_tolerance_m {
            return at("verdict.position_tolerance_m", v.position_tolerance_m, position);
        }
        if heading > v.heading_tolerance_rad {
            return at("verdict.heading_tolerance_rad", v.heading_tolerance_rad, heading);
        }
        None
    })
}

/// The first step of `rows` that crosses a bound, by the controller's telemetry
/// (rows without it are not judged here), if any.
pub fn first_crossing(safety: &Safety, rows: &[Row]) -> Option<Crossing> {
    rows.iter().find_map(|r| check_step(safety, Some(&r.state), r.telemetry.as_ref()?))
}

/// The first bound a run crosses, judged by the rig: the position error of each state
/// against the scenario's reference (`judged`, one per row), not the one the
/// controller reported, and the wheel command that answered it; a controller's
/// non-finite estimates count too.
pub fn first_crossing_judged(safety: &Safety, rows: &[Row], judged: &[crate::run::judge::Judged]) -> Option<Crossing> {
    rows.iter().zip(judged).find_map(|(r, j)| {
        let estimates_finite = r.telemetry.is_none_or(|t| {
            [t.beta1_hat, t.beta2_hat].iter().all(|v| v.is_finite())
                && t.guards & (guard::NON_FINITE_INPUT | guard::NON_FINITE_OUTPUT) == 0
        });
        if !(estimates_finite && r.command.is_finite()) {
            let step = r.state.header.seq;
            return Some(Crossing { bound: "finite".into(), limit: None, value: None, t_s: j.t_s, step });
        }
        let command = proto::WheelCommand { header: r.state.header, state_seq: r.state.header.seq, wheels: r.command };
        check_judged_state(safety, &r.state, j).or_else(|| check_command(safety, &command, j.t_s))
    })
}

/// The bound a state crosses by the rig's own judgment of it: not finite, or further
/// from the scenario's reference than `[safety] max_position_error_m`.
pub fn check_judged_state(safety: &Safety, s: &RobotState, j: &crate::run::judge::Judged) -> Option<Crossing> {
    let at = |bound: &str, limit: Option<f64>, value: Option<f64>| {
        Some(Crossing { bound: bound.to_owned(), limit, value, t_s: j.t_s, step: s.header.seq })
    };
    let pose = [s.pose.x_m, s.pose.y_m, s.pose.theta_rad];
    if !(pose.iter().all(|v| v.is_finite()) && s.wheels.is_finite()) {
        return at("finite", None, None);
    }
    let error = j.error.position_m();
    if error > safety.max_position_error_m {
        return at("safety.max_position_error_m", Some(safety.max_position_error_m), Some(error));
    }
    None
}

/// The bound a wheel command crosses: not finite, or faster than `[safety]
/// max_wheel_speed_rad_s`.
/// `t_s` is the time of the state it answers.
pub fn check_command(safety: &Safety, c: &proto::WheelCommand, t_s: f64) -> Option<Crossing> {
    let at = |bound: &str, limit: Option<f64>, value: Option<f64>| {
        Some(Crossing { bound: bound.to_owned(), limit, value, t_s, step: c.state_seq })
    };
    if !c.wheels.is_finite() {
        return at("finite", None, None);
    }
    let wheel = c.wheels.right_rad_s.abs().max(c.wheels.left_rad_s.abs());
    if wheel > safety.max_wheel_speed_rad_s {
        return at("safety.max_wheel_speed_rad_s", Some(safety.max_wheel_speed_rad_s), Some(wheel));
    }
    None
}

/// The first bound a step crosses: the controller's telemetry for it and, where it
/// is known, its state.
pub fn check_step(safety: &Safety, state: Option<&RobotState>, t: &ControllerTelemetry) -> Option<Crossing> {
    let at = |bound: &str, limit: Option<f64>, value: Option<f64>| {
        Some(Crossing { bound: bound.to_owned(), limit, value, t_s: t.t_s, step: t.state_seq })
    };
    let state_finite = state.is_none_or(|s| {
        [s.pose.x_m, s.pose.y_m, s.pose.theta_rad].iter().all(|v| v.is_finite()) && s.wheels.is_finite()
    });
    let finite = [t.beta1_hat, t.beta2_hat, t.x_e_m, t.y_e_m].iter().all(|v| v.is_finite())
        && state_finite
        && t.wheels.is_finite()
        && t.guards & (guard::NON_FINITE_INPUT | guard::NON_FINITE_OUTPUT) == 0;
    if !finite {
        return at("finite", None, None);
    }
    let error = t.x_e_m.hypot(t.y_e_m);
    if error > safety.max_position_error_m {
        return at("safety.max_position_error_m", Some(safety.max_position_error_m), Some(error));
    }
    let wheel = t.wheels.right_rad_s.abs().max(t.wheels.left_rad_s.abs());
    if wheel > safety.max_wheel_speed_rad_s {
        return at("safety.max_wheel_speed_rad_s", Some(safety.max_wheel_speed_rad_s), Some(wheel));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{ClockKind, ControllerKind, Header, Pose, Role, SenderId, WheelSpeeds};

    fn step(x_e_m: f64, wheel: f64, beta: f64) -> (RobotState, ControllerTelemetry) {
        let header = Header {
            seq: 7,
            stamp_ns: 0,
            clock: ClockKind::Sim,
            sender: SenderId { role: Role::PlantSim, instance: 0 },
        };
        let wheels = WheelSpeeds { right_rad_s: wheel, left_rad_s: -wheel };
        let state = RobotState { header, pose: Pose::default(), wheels: WheelSpeeds::default() };
        let t = ControllerTelemetry {
            x_e_m,
            beta1_hat: beta,
            wheels,
            ..crate::run::trace::zero_telemetry(header, ControllerKind::Fuzzy, 0.07)
        };
        (state, t)
    }

    #[test]
    fn each_bound_is_named_with_its_value_and_time() {
        let safety = Safety { max_position_error_m: 1.0, max_wheel_speed_rad_s: 10.0, tracking: None };
        let check = |x, w, b| {
            let (s, t) = step(x, w, b);
            check_step(&safety, Some(&s), &t)
        };
        assert_eq!(check(0.5, 9.0, 1.0), None);
        let c = check(1.5, 9.0, 1.0).unwrap();
        assert_eq!(
            (c.bound.as_str(), c.limit, c.value, c.t_s, c.step),
            ("safety.max_position_error_m", Some(1.0), Some(1.5), 0.07, 7)
        );
        let c = check(0.5, -11.0, 1.0).unwrap();
        assert_eq!((c.bound.as_str(), c.value), ("safety.max_wheel_speed_rad_s", Some(11.0)));
        assert_eq!(check(0.5, 9.0, f64::NAN).unwrap().bound, "finite");
        assert_eq!(check(0.5, f64::INFINITY, 1.0).unwrap().bound, "finite");
    }

    #[test]
    fn the_rig_judges_states_by_its_own_error_and_commands_by_their_wheels_not_the_telemetry() {
        let safety = Safety { max_position_error_m: 1.0, max_wheel_speed_rad_s: 10.0, tracking: None };
        // The telemetry says all is well (x_e = 0.1 m, wheels 1 rad/s) ...
        let (s, t) = step(0.1, 1.0, 1.0);
        assert_eq!(check_step(&safety, Some(&s), &t), None);
        // ... but the rig's own error of the state is 1.5 m.
        let error = controller::law::TrackingError { x_e_m: 1.2, y_e_m: 0.9, theta_e_rad: 0.0 };
        let judged = crate::run::judge::Judged { t_s: 0.07, reference: kinematics::Pose::new(1.2, 0.9, 0.0), error };
        let c = check_judged_state(&safety, &s, &judged).unwrap();
        assert_eq!((c.bound.as_str(), c.step, c.t_s), ("safety.max_position_error_m", 7, 0.07));
        assert!((c.value.unwrap() - 1.5).abs() < 1e-12);
        let near = crate::run::judge::Judged { error: controller::law::TrackingError::default(), ..judged };
        assert_eq!(check_judged_state(&safety, &s, &near), None);
        // ... and the command it sent is 11 rad/s, or not finite.
        let mut c = proto::WheelCommand { header: s.header, state_seq: 7, wheels: WheelSpeeds::default() };
        assert_eq!(check_command(&safety, &c, 0.07), None);
        c.wheels.left_rad_s = -11.0;
        let x = check_command(&safety, &c, 0.07).unwrap();
        assert_eq!((x.bound.as_str(), x.value), ("safety.max_wheel_speed_rad_s", Some(11.0)));
        c.wheels.left_rad_s = f64::NAN;
        assert_eq!(check_command(&safety, &c, 0.07).unwrap().bound, "finite");
    }

    #[test]
    fn a_crossing_outranks_a_cut_short_run_and_only_tracked_exits_zero() {
        let (s, t) = step(2.0, 0.0, 0.0);
        let c = check_step(&Safety::DEFAULT, Some(&s), &t);
        assert_eq!(c, None, "2 m is within the default 5 m");
        let crossing = Crossing { bound: "finite".into(), limit: None, value: None, t_s: 1.0, step: 3 };
        let v = Verdict::judge(Some(crossing), Some("stopped".into()));
        assert_eq!(v.outcome, Outcome::Diverged);
        assert_eq!(v.require_tracked("run").unwrap_err().exit_code(), EXIT_DIVERGED);
        let v = Verdict::judge(None, Some("controller died".into()));
        assert_eq!((v.outcome, v.reason.as_str()), (Outcome::Incomplete, "controller died"));
        assert_eq!(v.require_tracked("run").unwrap_err().exit_code(), EXIT_INCOMPLETE);
        assert!(Verdict::judge(None, None).require_tracked("run").is_ok());
    }
}
