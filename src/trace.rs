//! The per-step trace (SCENARIO.md, "Trace format") and the recorder that assembles
//! it from the messages of a run, whichever transport carried them.

use proto::{ControllerTelemetry, Reference, RobotState, SimStatus};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// The trace CSV header, exactly as SCENARIO.md gives it.
pub const TRACE_HEADER: &str =
    "t,x,y,theta,x_r,y_r,theta_r,x_e,y_e,theta_e,s1,s2,v,omega,omega_1,omega_2,beta1_hat,beta2_hat,k11,k12,k21,k22";

/// Row k: the state at t = k·dt before the plant integrates the step, the control
/// computed from it, and the estimates used for it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub state: RobotState,
    pub reference: Reference,
    pub telemetry: ControllerTelemetry,
}

impl Row {
    pub fn t_s(&self) -> f64 {
        self.telemetry.t_s
    }

    pub fn position_error_m(&self) -> f64 {
        self.telemetry.x_e_m.hypot(self.telemetry.y_e_m)
    }

    /// The CSV fields in header order. Floats are written in Rust's shortest
    /// round-trip form, so the text is exact and deterministic.
    pub fn fields(&self) -> [f64; 22] {
        let (s, r, c) = (&self.state, &self.reference, &self.telemetry);
        [
            c.t_s,
            s.pose.x_m,
            s.pose.y_m,
            s.pose.theta_rad,
            r.pose.x_m,
            r.pose.y_m,
            r.pose.theta_rad,
            c.x_e_m,
            c.y_e_m,
            c.theta_e_rad,
            c.s1,
            c.s2,
            c.v_m_s,
            c.omega_rad_s,
            c.wheels.right_rad_s,
            c.wheels.left_rad_s,
            c.beta1_hat,
            c.beta2_hat,
            c.k11,
            c.k12,
            c.k21,
            c.k22,
        ]
    }
}

/// Writes rows as CSV text with [`TRACE_HEADER`].
pub fn to_csv(rows: &[Row]) -> String {
    let mut out = String::with_capacity(rows.len() * 400 + TRACE_HEADER.len() + 1);
    out.push_str(TRACE_HEADER);
    out.push('\n');
    for row in rows {
        for (i, v) in row.fields().iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            write!(out, "{v}").expect("writing to a String cannot fail");
        }
        out.push('\n');
    }
    out
}

/// Collects the messages of a run, keyed by the state they belong to. Duplicates
/// (lockstep retransmissions) collapse: the first copy is kept.
#[derive(Debug, Default)]
pub struct Recorder {
    states: BTreeMap<u64, RobotState>,
    references: BTreeMap<u64, Reference>,
    telemetry: BTreeMap<u64, ControllerTelemetry>,
    pub status: Option<SimStatus>,
}

/// What the recorder could not match up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct Gaps {
    /// States without the controller's telemetry or reference for them.
    pub unanswered_states: u64,
    /// Telemetry or references for a state that was not recorded.
    pub orphan_outputs: u64,
}

impl Recorder {
    pub fn state(&mut self, s: RobotState) {
        self.states.entry(s.header.seq).or_insert(s);
    }

    pub fn reference(&mut self, r: Reference) {
        self.references.entry(r.state_seq).or_insert(r);
    }

    pub fn telemetry(&mut self, t: ControllerTelemetry) {
        self.telemetry.entry(t.state_seq).or_insert(t);
    }

    pub fn states(&self) -> usize {
        self.states.len()
    }

    /// Number of states with all three messages.
    pub fn complete_rows(&self) -> usize {
        self.states.keys().filter(|k| self.telemetry.contains_key(k) && self.references.contains_key(k)).count()
    }

    /// Keeps the first `n` complete rows and the states between them: states before
    /// the first answered one (published before the controller heard) and after the
    /// `n`-th are dropped.
    pub fn keep_answered(&mut self, n: usize) {
        let answered: Vec<u64> = self
            .states
            .keys()
            .copied()
            .filter(|k| self.telemetry.contains_key(k) && self.references.contains_key(k))
            .take(n)
            .collect();
        let (Some(&first), Some(&last)) = (answered.first(), answered.last()) else { return };
        self.states.retain(|k, _| (first..=last).contains(k));
        self.telemetry.retain(|k, _| (first..=last).contains(k));
        self.references.retain(|k, _| (first..=last).contains(k));
    }

    /// The rows in step order, and what did not match.
    pub fn rows(&self) -> (Vec<Row>, Gaps) {
        let mut gaps = Gaps::default();
        let mut rows = Vec::with_capacity(self.states.len());
        for (seq, state) in &self.states {
            match (self.references.get(seq), self.telemetry.get(seq)) {
                (Some(r), Some(t)) => rows.push(Row { state: *state, reference: *r, telemetry: *t }),
                _ => gaps.unanswered_states += 1,
            }
        }
        let orphan = |seq: &u64| !self.states.contains_key(seq);
        gaps.orphan_outputs = (self.references.keys().filter(|s| orphan(s)).count()
            + self.telemetry.keys().filter(|s| orphan(s)).count()) as u64;
        (rows, gaps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_the_scenario_format() {
        // SCENARIO.md's column list, one name at a time.
        let names = [
            "t",
            "x",
            "y",
            "theta",
            "x_r",
            "y_r",
            "theta_r",
            "x_e",
            "y_e",
            "theta_e",
            "s1",
            "s2",
            "v",
            "omega",
            "omega_1",
            "omega_2",
            "beta1_hat",
            "beta2_hat",
            "k11",
            "k12",
            "k21",
            "k22",
        ];
        assert_eq!(TRACE_HEADER.split(',').collect::<Vec<_>>(), names);
    }
}
