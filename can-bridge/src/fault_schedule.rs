//! Faults injected into emulated axes on a schedule (`virtual-drive --fault
//! KIND:NODE@T[+D]`), sans-IO: time is passed in. T counts from the moment the axis
//! was first driven (in closed loop with a non-zero velocity target), so a fault lands
//! while the bridge is driving, however long the bring-up and the first command took.

use crate::canopen::device::VirtualCia402;
use crate::frame::Frame;
use crate::virtual_drive::{Fault, VirtualAxis};

/// What a specification looks like.
const SYNTAX: &str = "KIND:NODE@T[+D], e.g. heartbeat-stop:1@1.5+0.5";
/// The fault kinds a specification names.
const KINDS: &str = "axis-error, heartbeat-stop, drop-frames";

/// Why a fault specification was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FaultSpecError {
    #[error("{0:?}: expected {SYNTAX}")]
    Syntax(String),
    #[error("{0:?}: expected {SYNTAX}: unknown kind {1:?} ({KINDS})")]
    UnknownKind(String, String),
}

/// One fault of the schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScheduledFault {
    pub node: u8,
    pub fault: Fault,
    /// Seconds after the axis was first driven.
    pub at_s: f64,
    /// How long it lasts; for good if `None`.
    pub for_s: Option<f64>,
}

impl std::str::FromStr for ScheduledFault {
    type Err = FaultSpecError;

    /// `KIND:NODE@T[+D]`: KIND is axis-error (raises 0x40), heartbeat-stop or
    /// drop-frames.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let syntax = || FaultSpecError::Syntax(s.to_owned());
        let (kind, rest) = s.split_once(':').ok_or_else(syntax)?;
        let (node, when) = rest.split_once('@').ok_or_else(syntax)?;
        let (at, dur) = match when.split_once('+') {
            Some((a, d)) => (a, Some(d.parse::<f64>().map_err(|_| syntax())?)),
            None => (when, None),
        };
        let fault = match kind {
            "axis-error" => Fault::AxisError(0x40),
            "heartbeat-stop" => Fault::HeartbeatStop,
            "drop-frames" => Fault::DropFrames,
            _ => return Err(FaultSpecError::UnknownKind(s.to_owned(), kind.to_owned())),
        };
        let node = node.parse().map_err(|_| syntax())?;
        Ok(Self { node, fault, at_s: at.parse().map_err(|_| syntax())?, for_s: dur })
    }
}

/// What [`FaultSchedule::apply`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultEvent {
    Injected { node: u8, fault: Fault },
    Over { node: u8 },
}

#[derive(Debug, Clone)]
struct Entry {
    fault: ScheduledFault,
    injected: bool,
    cleared: bool,
}

/// The faults of a set of axes, injected and cleared as time passes.
#[derive(Debug, Clone)]
pub struct FaultSchedule {
    entries: Vec<Entry>,
    /// When each axis was first driven.
    driven_since_ns: Vec<Option<u64>>,
}

impl FaultSchedule {
    /// The schedule for `axes` axes (in the order [`FaultSchedule::apply`] gets them).
    pub fn new(faults: &[ScheduledFault], axes: usize) -> Self {
        let entries = faults.iter().map(|&fault| Entry { fault, injected: false, cleared: false }).collect();
        Self { entries, driven_since_ns: vec![None; axes] }
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Injects the faults due at `now_ns` and clears those that are over.
    pub fn apply(&mut self, axes: &mut [VirtualAxis], now_ns: u64) -> Vec<FaultEvent> {
        self.apply_to(axes, now_ns).0
    }

    /// [`FaultSchedule::apply`] for any emulated drive, with the frames the faults
    /// send (a CANopen drive's EMCY).
    pub fn apply_to<A: Faultable>(&mut self, axes: &mut [A], now_ns: u64) -> (Vec<FaultEvent>, Vec<Frame>) {
        let mut events = Vec::new();
        let mut frames = Vec::new();
        for (i, a) in axes.iter_mut().enumerate() {
            if a.driven() && self.driven_since_ns[i].is_none() {
                self.driven_since_ns[i] = Some(now_ns);
            }
            let Some(t0) = self.driven_since_ns[i] else { continue };
            let t_s = now_ns.saturating_sub(t0) as f64 / 1e9;
            let node = a.node_id();
            for e in self.entries.iter_mut().filter(|e| e.fault.node == node) {
                if !e.injected && t_s >= e.fault.at_s {
                    frames.extend(a.inject_fault(e.fault.fault));
                    e.injected = true;
                    events.push(FaultEvent::Injected { node: e.fault.node, fault: e.fault.fault });
                }
                if let (true, false, Some(d)) = (e.injected, e.cleared, e.fault.for_s) {
                    if t_s >= e.fault.at_s + d {
                        a.end_fault();
                        e.cleared = true;
                        events.push(FaultEvent::Over { node: e.fault.node });
                    }
                }
            }
        }
        (events, frames)
    }
}

/// An emulated drive faults can be injected into.
pub trait Faultable {
    fn node_id(&self) -> u8;
    /// In velocity control (closed loop, OPERATION ENABLED) with a non-zero target: the
    /// schedule's time runs from the first time it is.
    fn driven(&self) -> bool;
    /// Injects `fault`: the frames it sends at once.
    fn inject_fault(&mut self, fault: Fault) -> Vec<Frame>;
    /// Ends heartbeat stops and frame dropping, and an error's cause (the error itself
    /// stays until the master clears it).
    fn end_fault(&mut self);
}

impl Faultable for VirtualAxis {
    fn node_id(&self) -> u8 {
        self.node()
    }

    fn driven(&self) -> bool {
        self.is_closed_loop() && self.target_turns_s() != 0.0
    }

    fn inject_fault(&mut self, fault: Fault) -> Vec<Frame> {
        self.inject(fault);
        Vec::new()
    }

    fn end_fault(&mut self) {
        self.clear_fault()
    }
}

impl Faultable for VirtualCia402 {
    fn node_id(&self) -> u8 {
        self.node().get()
    }

    fn driven(&self) -> bool {
        self.enabled() && (0..self.channels()).any(|a| self.target_counts_s(a) != 0.0)
    }

    /// An axis error is FAULT on every axis of the node and its EMCY; a heartbeat stop
    /// and dropped frames as for ODrive.
    fn inject_fault(&mut self, fault: Fault) -> Vec<Frame> {
        match fault {
            Fault::AxisError(_) => {
                let emcys: Vec<Frame> = (0..self.channels()).map(|a| VirtualCia402::inject_fault(self, a)).collect();
                emcys.into_iter().take(1).collect()
            }
            Fault::HeartbeatStop => {
                self.stop_heartbeats(true);
                Vec::new()
            }
            Fault::DropFrames => {
                self.drop_frames(true);
                Vec::new()
            }
        }
    }

    fn end_fault(&mut self) {
        self.stop_heartbeats(false);
        self.drop_frames(false);
        (0..self.channels()).for_each(|a| self.clear_fault_cause(a));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::odrive::{self, Message};
    use crate::virtual_drive::VirtualAxisParams;

    const MS: u64 = 1_000_000;

    #[test]
    fn specifications_parse_and_bad_ones_say_what_is_expected() {
        let f: ScheduledFault = "heartbeat-stop:1@1.5+0.5".parse().unwrap();
        assert_eq!(f, ScheduledFault { node: 1, fault: Fault::HeartbeatStop, at_s: 1.5, for_s: Some(0.5) });
        let f: ScheduledFault = "axis-error:0@3".parse().unwrap();
        assert_eq!(f, ScheduledFault { node: 0, fault: Fault::AxisError(0x40), at_s: 3.0, for_s: None });
        for bad in ["heartbeat-stop", "heartbeat-stop:1", "drop-frames:x@1", "drop-frames:1@1+y"] {
            assert_eq!(bad.parse::<ScheduledFault>(), Err(FaultSpecError::Syntax(bad.into())), "{bad}");
        }
        let err = "melt:1@1".parse::<ScheduledFault>().unwrap_err();
        assert!(err.to_string().contains("unknown kind \"melt\""), "{err}");
    }

    #[test]
    fn a_fault_lands_t_after_the_axis_is_first_driven_on_its_node_only_and_ends_after_d() {
        let p = VirtualAxisParams {
            heartbeat_period_ns: 100 * MS,
            encoder_period_ns: 10 * MS,
            velocity_time_constant_s: 0.0,
            accel_limit_turns_s2: 100.0,
            watchdog_ns: 0,
        };
        let mut axes = [VirtualAxis::new(0, p), VirtualAxis::new(1, p)];
        let fault = ScheduledFault { node: 1, fault: Fault::DropFrames, at_s: 0.5, for_s: Some(0.25) };
        let mut s = FaultSchedule::new(&[fault], 2);
        assert!(s.apply(&mut axes, 0).is_empty(), "not in closed loop: the clock has not started");
        for (node, a) in axes.iter_mut().enumerate() {
            let node = node as u8;
            a.handle_frame(&odrive::encode(node, &Message::SetControllerMode { control_mode: 2, input_mode: 1 }), 0);
            a.handle_frame(&odrive::encode(node, &Message::SetAxisState { requested_state: 8 }), 0);
        }
        // In closed loop from 0 s but standing still: the clock waits for a set-point.
        assert!(s.apply(&mut axes, 1000 * MS).is_empty());
        let drive = |a: &mut VirtualAxis, v: f32| {
            let node = a.node();
            a.handle_frame(&odrive::encode(node, &Message::SetInputVel { vel_turns_s: v, torque_ff_nm: 0.0 }), 0)
        };
        drive(&mut axes[1], 0.0);
        assert!(s.apply(&mut axes, 1200 * MS).is_empty(), "a zero set-point is not driving");
        drive(&mut axes[1], 1.0);
        assert!(s.apply(&mut axes, 1400 * MS).is_empty(), "driven from 1.4 s");
        drive(&mut axes[1], 0.0);
        assert!(s.apply(&mut axes, 1899 * MS).is_empty(), "the clock runs on once started");
        assert_eq!(s.apply(&mut axes, 1900 * MS), vec![FaultEvent::Injected { node: 1, fault: Fault::DropFrames }]);
        assert!(s.apply(&mut axes, 2000 * MS).is_empty(), "injected once");
        assert_eq!(s.apply(&mut axes, 2150 * MS), vec![FaultEvent::Over { node: 1 }]);
        assert!(s.apply(&mut axes, 5000 * MS).is_empty());
    }
}
