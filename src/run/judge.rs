//! The rig's own judgment of a run, never the controller's report of itself: for each
//! recorded state the scenario's reference at that state's time (the controller
//! crate's sans-IO generator, called here with the scenario's own `[reference]`), the
//! tracking error of eq. (5) between them, and the wheel command that answered it. The
//! verdict and the summary's tracking figures are computed from these (docs/src/model.md,
//! "Verdict"); a controller whose reported reference is not the scenario's is named.
//!
//! Call [`Judge::new`] with the run's checked controller configuration and the time
//! base the controller was given, then [`Judge::step`] once per state, in order.

use controller::law::TrackingError;
use controller::reference::ReferenceGenerator;
use controller::{ControllerConfig, TimeBase};
use proto::{ClockKind, Reference, RobotState};

/// A reported reference further than this from the scenario's (position in m, heading
/// in rad) is a mismatch: the built-in laws agree to the last bit.
pub const REFERENCE_TOLERANCE: f64 = 1e-6;

/// The rig's view of one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Judged {
    /// The state's time on the run's timeline.
    pub t_s: f64,
    /// The scenario's reference then.
    pub reference: kinematics::Pose,
    /// Eq. (5) of the state against it.
    pub error: TrackingError,
}

/// Where a controller's reported reference first left the scenario's, and how often.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReferenceMismatch {
    /// Steps whose reported reference differs.
    pub steps: u64,
    /// The first of them: the state it answered, its time, and by how much.
    pub first_state_seq: u64,
    pub first_t_s: f64,
    pub first_by: f64,
}

/// The scenario's reference along the states of a run, and the reported one checked
/// against it.
#[derive(Debug, Clone)]
pub struct Judge {
    reference: ReferenceGenerator,
    /// A second generator for the times the controller says its references are of
    /// (with delay compensation, a horizon after the state's).
    reported: ReferenceGenerator,
    time_base: TimeBase,
    /// The first state's stamp and seq: the origin of a real-time timeline.
    first: Option<(u64, u64)>,
    mismatch: Option<ReferenceMismatch>,
}

impl Judge {
    pub fn new(config: &ControllerConfig, time_base: TimeBase) -> Self {
        Self { reference: config.reference(), reported: config.reference(), time_base, first: None, mismatch: None }
    }

    /// Counts a real-time timeline from `first` (the state the controller took its
    /// first step on) instead of from the first state judged: a first step whose
    /// answers the recorder missed does not shift the timeline.
    pub fn with_origin(mut self, first: &RobotState) -> Self {
        self.first = Some((first.header.stamp_ns, first.header.seq));
        self
    }

    /// The time of `state` on the run's timeline, as the controller was told to count
    /// it: simulated stamps as they are, real-time stamps from the first state, or the
    /// sequence number times the period.
    fn t_ns(&mut self, state: &RobotState) -> u64 {
        let h = state.header;
        let (first_stamp, first_seq) = *self.first.get_or_insert((h.stamp_ns, h.seq));
        match (self.time_base, h.clock) {
            (TimeBase::Seq { period_ns }, _) => h.seq.saturating_sub(first_seq).saturating_mul(period_ns),
            (TimeBase::Stamp, ClockKind::Sim) => h.stamp_ns,
            (TimeBase::Stamp, ClockKind::Monotonic) => h.stamp_ns.saturating_sub(first_stamp),
        }
    }

    /// Judges the next state (states in order; a time earlier than the last one gets
    /// the last reference: the reference never runs back).
    pub fn step(&mut self, state: &RobotState) -> Judged {
        let t_ns = self.t_ns(state);
        let r = self.reference.sample_at(t_ns);
        let pose = kinematics::Pose::from(state.pose);
        Judged { t_s: t_ns as f64 / 1e9, reference: r.pose, error: TrackingError::between(&pose, &r.pose) }
    }

    /// Checks the reference a controller reported for a state against the scenario's
    /// at the time it names.
    pub fn check_reported(&mut self, reported: &Reference) {
        let t_ns = (reported.t_s * 1e9).round();
        if !(t_ns.is_finite() && t_ns >= 0.0) {
            return self.note_mismatch(reported, f64::INFINITY);
        }
        let r = self.reported.sample_at(t_ns as u64);
        let p = reported.pose;
        let by = (p.x_m - r.pose.x_m)
            .abs()
            .max((p.y_m - r.pose.y_m).abs())
            .max(kinematics::wrap_angle(p.theta_rad - r.pose.theta_rad).abs());
        if by.is_nan() || by > REFERENCE_TOLERANCE {
            self.note_mismatch(reported, by);
        }
    }

    fn note_mismatch(&mut self, reported: &Reference, by: f64) {
        let m = self.mismatch.get_or_insert(ReferenceMismatch {
            steps: 0,
            first_state_seq: reported.state_seq,
            first_t_s: reported.t_s,
            first_by: by,
        });
        m.steps += 1;
    }

    pub fn mismatch(&self) -> Option<ReferenceMismatch> {
        self.mismatch
    }
}

/// The timeline a launch gives its controller: `rig hil --lockstep` counts periods
/// (`controller --time-from-seq`), every other run the states' stamps.
pub fn time_base(hil_lockstep: bool, period_ns: u64) -> TimeBase {
    match hil_lockstep {
        true => TimeBase::Seq { period_ns },
        false => TimeBase::Stamp,
    }
}

/// The judgment of a run's rows (states in order, each with what answered it), with
/// the scenario `file`'s reference for a controller of `kind`; and where the reported
/// references left the scenario's.
pub fn judge_rows(
    file: &std::path::Path,
    kind: proto::ControllerKind,
    time_base: TimeBase,
    origin: Option<&RobotState>,
    rows: &[crate::run::trace::Row],
) -> anyhow::Result<(Vec<Judged>, Option<ReferenceMismatch>)> {
    let config = rig_node::config::controller(file, kind)?;
    let mut judge = Judge::new(&config, time_base);
    if let Some(first) = origin {
        judge = judge.with_origin(first);
    }
    let judged = rows
        .iter()
        .map(|r| {
            if let Some(reported) = &r.reference {
                judge.check_reported(reported);
            }
            judge.step(&r.state)
        })
        .collect();
    Ok((judged, judge.mismatch()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{Header, Pose, SenderId, WheelSpeeds};

    fn config() -> ControllerConfig {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/scenarios/paper.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let fuzzy = |rel: &std::path::Path| {
            let p = path.parent().unwrap().join(rel);
            std::fs::read_to_string(&p)
                .map(|t| (p, t))
                .map_err(|error| params::LoadError::Read { file: rel.into(), error })
        };
        ControllerConfig::from_texts(&path, &text, proto::ControllerKind::Kanayama, &fuzzy).unwrap()
    }

    fn state(seq: u64, stamp_ns: u64, clock: ClockKind, x_m: f64) -> RobotState {
        let sender = SenderId { role: proto::Role::PlantSim, instance: 1 };
        RobotState {
            header: Header { seq, stamp_ns, clock, sender },
            pose: Pose { x_m, y_m: 0.0, theta_rad: 0.0 },
            wheels: WheelSpeeds::default(),
        }
    }

    #[test]
    fn the_reference_is_the_scenarios_at_the_states_time_and_the_error_is_eq_5() {
        let c = config();
        let mut judge = Judge::new(&c, TimeBase::Stamp);
        let mut generator = c.reference();
        for k in 0..50u64 {
            let j = judge.step(&state(k, k * 1_000_000, ClockKind::Sim, 0.01 * k as f64));
            let r = generator.sample_at(k * 1_000_000);
            assert_eq!(j.reference, r.pose, "step {k}");
            let pose = kinematics::Pose::new(0.01 * k as f64, 0.0, 0.0);
            assert_eq!(j.error, TrackingError::between(&pose, &r.pose));
            assert_eq!(j.t_s, k as f64 / 1e3);
        }
        // A real-time timeline starts at the first state; a seq one counts periods.
        let mut rt = Judge::new(&c, TimeBase::Stamp);
        assert_eq!(rt.step(&state(7, 5_000_000_000, ClockKind::Monotonic, 0.0)).t_s, 0.0);
        assert_eq!(rt.step(&state(8, 5_002_000_000, ClockKind::Monotonic, 0.0)).t_s, 0.002);
        // From the controller's first state, when the first judged is a later one.
        let first = state(6, 4_999_000_000, ClockKind::Monotonic, 0.0);
        let mut from = Judge::new(&c, TimeBase::Stamp).with_origin(&first);
        assert_eq!(from.step(&state(7, 5_000_000_000, ClockKind::Monotonic, 0.0)).t_s, 0.001);
        let mut seq = Judge::new(&c, TimeBase::Seq { period_ns: 20_000_000 });
        assert_eq!(seq.step(&state(3, 1, ClockKind::Monotonic, 0.0)).t_s, 0.0);
        assert_eq!(seq.step(&state(5, 2, ClockKind::Monotonic, 0.0)).t_s, 0.04);
    }

    #[test]
    fn a_reported_reference_that_is_not_the_scenarios_is_named() {
        let c = config();
        let mut judge = Judge::new(&c, TimeBase::Stamp);
        let mut generator = c.reference();
        let sender = SenderId { role: proto::Role::Controller, instance: 1 };
        let header = Header { seq: 0, stamp_ns: 0, clock: ClockKind::Sim, sender };
        for k in 0..20u64 {
            let r = generator.sample_at(k * 1_000_000);
            let mut reported = Reference {
                header,
                state_seq: k,
                t_s: r.t_s,
                pose: r.pose.into(),
                v_m_s: r.v_m_s,
                omega_rad_s: r.omega_rad_s,
                v_dot_m_s2: r.v_dot_m_s2,
            };
            if k >= 12 {
                reported.pose.x_m += 0.5;
            }
            judge.check_reported(&reported);
        }
        let m = judge.mismatch().expect("a mismatch");
        assert_eq!((m.steps, m.first_state_seq), (8, 12));
        assert!((m.first_by - 0.5).abs() < 1e-9, "{m:?}");
    }
}
