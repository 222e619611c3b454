//! The motor-driver seam: [`MotorDriver`] is what the bridge loop needs from one drive
//! on the bus, whatever protocol it speaks: one axis (an ODrive axis, a CiA 402 servo
//! drive per wheel) or two on one node (the ZLAC8015D's two motors). [`OdriveAxis`]
//! implements it for ODrive CANSimple, [`crate::cia402_driver::Cia402Driver`] for
//! CANopen CiA 402 drives.
//!
//! Sans-IO: frames and time in, frames and status out. A driver may answer what it
//! receives and what time brings (a CANopen bring-up is a chain of SDO round trips):
//! [`MotorDriver::handle_frame`] and [`MotorDriver::handle_timeout`] push the frames
//! to send onto `out`.

use crate::frame::Frame;
use crate::odrive::{self, Message};
use proto::{AxisFault, AxisPhase, AxisStatus};

/// What the last encoder estimate said, in motor units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderSample {
    pub pos_turns: f64,
    pub vel_turns_s: f64,
    pub at_ns: u64,
    /// Increments with every estimate.
    pub count: u64,
}

/// What a received frame was to an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameOutcome {
    /// Not addressed to this axis.
    NotMine,
    /// A heartbeat or other status.
    Status,
    /// A new encoder estimate.
    Encoder,
    /// Addressed to this axis but not decodable.
    Malformed,
}

/// One drive on the bus, as the bridge drives it: [`MotorDriver::axes`] axes on one
/// node (or, for ODrive, one axis of a board), started, stopped and faulted together.
pub trait MotorDriver: Send {
    fn node_id(&self) -> u8;
    /// How many axes it drives: 1, or 2 for two motors on one node.
    fn axes(&self) -> usize {
        1
    }
    /// Frames that bring the axes into closed-loop velocity control.
    fn start(&mut self, now_ns: u64) -> Vec<Frame>;
    /// Velocity set-points in motor turns/s, one per axis (limits already applied).
    fn velocity(&mut self, motor_turns_s: &[f64]) -> Vec<Frame>;
    /// Zero velocity, then idle.
    fn stop(&mut self) -> Vec<Frame>;
    /// Emergency stop.
    fn estop(&mut self) -> Vec<Frame>;
    /// Clears the errors latched in the drive.
    fn clear_errors(&mut self) -> Vec<Frame>;
    /// A frame from the bus; frames the driver answers with go to `out`.
    fn handle_frame(&mut self, frame: &Frame, now_ns: u64, out: &mut Vec<Frame>) -> FrameOutcome;
    /// Lets time pass: heartbeat loss and start-up timeout are detected here; frames
    /// it calls for (a retried request, the next step of a start-up) go to `out`.
    fn handle_timeout(&mut self, now_ns: u64, out: &mut Vec<Frame>);
    /// When [`MotorDriver::handle_timeout`] may next change something, if ever.
    fn poll_timeout(&self) -> Option<u64>;
    fn phase(&self) -> AxisPhase;
    /// True while the drive is heard: its last heartbeat is no older than three periods.
    fn heard(&self, now_ns: u64) -> bool;
    /// True while the drive is heard and reports no error: a fault it had is gone, and
    /// a start may succeed. A drive error stays until cleared.
    fn healthy(&self, now_ns: u64) -> bool;
    /// The latest encoder estimate of `axis`.
    fn encoder(&self, axis: usize) -> Option<EncoderSample>;
    fn status(&self, axis: usize, now_ns: u64, wheel_speed_rad_s: f64) -> AxisStatus;
    /// Why the drive faulted, in words naming its node and the object, if it says more
    /// than [`AxisStatus::fault`].
    fn fault_detail(&self) -> Option<String> {
        None
    }
}

/// Timing of an ODrive axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdriveTiming {
    /// The drive's heartbeat period; three missed periods are a fault.
    pub heartbeat_period_ns: u64,
    /// How long the start-up sequence may take to reach closed loop.
    pub startup_timeout_ns: u64,
}

/// An ODrive axis over CANSimple.
#[derive(Debug, Clone)]
pub struct OdriveAxis {
    node: u8,
    timing: OdriveTiming,
    phase: AxisPhase,
    fault: AxisFault,
    started_at_ns: u64,
    last_heartbeat_ns: Option<u64>,
    axis_error: u32,
    drive_state: u8,
    encoder: Option<EncoderSample>,
}

impl OdriveAxis {
    pub fn new(node: u8, timing: OdriveTiming) -> Self {
        Self {
            node,
            timing,
            phase: AxisPhase::Offline,
            fault: AxisFault::None,
            started_at_ns: 0,
            last_heartbeat_ns: None,
            axis_error: 0,
            drive_state: 0,
            encoder: None,
        }
    }

    fn fault(&mut self, why: AxisFault) {
        self.phase = AxisPhase::Fault;
        self.fault = why;
    }
}

impl MotorDriver for OdriveAxis {
    fn node_id(&self) -> u8 {
        self.node
    }

    fn start(&mut self, now_ns: u64) -> Vec<Frame> {
        self.phase = AxisPhase::Starting;
        self.fault = AxisFault::None;
        self.started_at_ns = now_ns;
        [
            Message::ClearErrors,
            Message::SetControllerMode {
                control_mode: odrive::CONTROL_MODE_VELOCITY,
                input_mode: odrive::INPUT_MODE_PASSTHROUGH,
            },
            Message::SetInputVel { vel_turns_s: 0.0, torque_ff_nm: 0.0 },
            Message::SetAxisState { requested_state: odrive::AXIS_STATE_CLOSED_LOOP },
        ]
        .iter()
        .map(|m| odrive::encode(self.node, m))
        .collect()
    }

    fn velocity(&mut self, motor_turns_s: &[f64]) -> Vec<Frame> {
        if self.phase != AxisPhase::Ready {
            return Vec::new();
        }
        let v = motor_turns_s.first().copied().unwrap_or(0.0);
        vec![odrive::encode(self.node, &Message::SetInputVel { vel_turns_s: v as f32, torque_ff_nm: 0.0 })]
    }

    fn stop(&mut self) -> Vec<Frame> {
        if self.phase != AxisPhase::Fault {
            self.phase = AxisPhase::Idle;
        }
        vec![
            odrive::encode(self.node, &Message::SetInputVel { vel_turns_s: 0.0, torque_ff_nm: 0.0 }),
            odrive::encode(self.node, &Message::SetAxisState { requested_state: odrive::AXIS_STATE_IDLE }),
        ]
    }

    fn estop(&mut self) -> Vec<Frame> {
        if self.phase != AxisPhase::Fault {
            self.phase = AxisPhase::Idle;
        }
        // Zero and idle first, as a stop does, so a drive that ignores the e-stop
        // message still stops; then the e-stop, which latches until cleared.
        vec![
            odrive::encode(self.node, &Message::SetInputVel { vel_turns_s: 0.0, torque_ff_nm: 0.0 }),
            odrive::encode(self.node, &Message::SetAxisState { requested_state: odrive::AXIS_STATE_IDLE }),
            odrive::encode(self.node, &Message::Estop),
        ]
    }

    fn clear_errors(&mut self) -> Vec<Frame> {
        vec![odrive::encode(self.node, &Message::ClearErrors)]
    }

    fn handle_frame(&mut self, frame: &Frame, now_ns: u64, _out: &mut Vec<Frame>) -> FrameOutcome {
        if odrive::split_id(frame.id).0 != self.node {
            return FrameOutcome::NotMine;
        }
        match odrive::decode(frame) {
            Ok((_, Message::Heartbeat { axis_error, axis_state, .. })) => {
                self.last_heartbeat_ns = Some(now_ns);
                self.axis_error = axis_error;
                self.drive_state = axis_state;
                let closed = u32::from(axis_state) == odrive::AXIS_STATE_CLOSED_LOOP;
                match self.phase {
                    AxisPhase::Starting if axis_error != 0 => self.fault(AxisFault::DriveError),
                    AxisPhase::Starting if closed => self.phase = AxisPhase::Ready,
                    AxisPhase::Ready if axis_error != 0 => self.fault(AxisFault::DriveError),
                    AxisPhase::Ready if !closed => self.fault(AxisFault::LeftClosedLoop),
                    _ => {}
                }
                FrameOutcome::Status
            }
            Ok((_, Message::EncoderEstimates { pos_turns, vel_turns_s })) => {
                let count = self.encoder.map_or(0, |e| e.count + 1);
                self.encoder = Some(EncoderSample {
                    pos_turns: f64::from(pos_turns),
                    vel_turns_s: f64::from(vel_turns_s),
                    at_ns: now_ns,
                    count,
                });
                FrameOutcome::Encoder
            }
            // Our own commands echoed by other bridges or tools: not for us to act on.
            Ok(_) => FrameOutcome::Status,
            Err(_) => FrameOutcome::Malformed,
        }
    }

    fn handle_timeout(&mut self, now_ns: u64, _out: &mut Vec<Frame>) {
        let heard = self.heard(now_ns);
        match self.phase {
            AxisPhase::Starting if now_ns.saturating_sub(self.started_at_ns) > self.timing.startup_timeout_ns => {
                self.fault(AxisFault::StartupTimeout)
            }
            AxisPhase::Ready | AxisPhase::Idle if !heard => self.fault(AxisFault::HeartbeatLost),
            _ => {}
        }
    }

    fn poll_timeout(&self) -> Option<u64> {
        match self.phase {
            AxisPhase::Starting => Some(self.started_at_ns + self.timing.startup_timeout_ns + 1),
            AxisPhase::Ready | AxisPhase::Idle => {
                Some(self.last_heartbeat_ns.map_or(0, |t| t + 3 * self.timing.heartbeat_period_ns + 1))
            }
            _ => None,
        }
    }

    fn phase(&self) -> AxisPhase {
        self.phase
    }

    fn heard(&self, now_ns: u64) -> bool {
        let lost = 3 * self.timing.heartbeat_period_ns;
        self.last_heartbeat_ns.is_some_and(|t| now_ns.saturating_sub(t) <= lost)
    }

    fn healthy(&self, now_ns: u64) -> bool {
        self.axis_error == 0 && self.heard(now_ns)
    }

    fn encoder(&self, _axis: usize) -> Option<EncoderSample> {
        self.encoder
    }

    fn status(&self, _axis: usize, now_ns: u64, wheel_speed_rad_s: f64) -> AxisStatus {
        AxisStatus {
            node_id: self.node,
            phase: self.phase,
            fault: self.fault,
            axis_error: self.axis_error,
            drive_state: self.drive_state,
            heartbeat_age_ns: self.last_heartbeat_ns.map_or(u64::MAX, |t| now_ns.saturating_sub(t)),
            wheel_speed_rad_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const TIMING: OdriveTiming = OdriveTiming { heartbeat_period_ns: 100 * MS, startup_timeout_ns: 1000 * MS };

    fn hb(node: u8, err: u32, state: u8) -> Frame {
        odrive::encode(
            node,
            &Message::Heartbeat { axis_error: err, axis_state: state, procedure_result: 0, trajectory_done: false },
        )
    }

    #[test]
    fn start_up_sequence_then_ready_on_closed_loop_heartbeat() {
        let mut a = OdriveAxis::new(1, TIMING);
        let frames = a.start(0);
        let msgs: Vec<Message> = frames.iter().map(|f| odrive::decode(f).unwrap().1).collect();
        assert_eq!(msgs[0], Message::ClearErrors);
        assert_eq!(msgs[1], Message::SetControllerMode { control_mode: 2, input_mode: 1 });
        assert_eq!(msgs[3], Message::SetAxisState { requested_state: 8 });
        assert!(a.velocity(&[1.0]).is_empty(), "no driving before closed loop");
        assert_eq!(a.handle_frame(&hb(2, 0, 8), 10 * MS, &mut vec![]), FrameOutcome::NotMine);
        a.handle_frame(&hb(1, 0, 1), 20 * MS, &mut vec![]);
        assert_eq!(a.phase(), AxisPhase::Starting);
        a.handle_frame(&hb(1, 0, 8), 120 * MS, &mut vec![]);
        assert_eq!(a.phase(), AxisPhase::Ready);
        assert_eq!(a.velocity(&[1.5]).len(), 1);
    }

    #[test]
    fn refuses_to_drive_when_closed_loop_never_comes() {
        let mut a = OdriveAxis::new(0, TIMING);
        a.start(0);
        a.handle_frame(&hb(0, 0, 1), 500 * MS, &mut vec![]);
        a.handle_timeout(1001 * MS, &mut vec![]);
        assert_eq!(a.status(0, 1001 * MS, 0.0).fault, AxisFault::StartupTimeout);
        assert!(a.velocity(&[1.0]).is_empty());
    }

    #[test]
    fn heartbeat_loss_and_drive_errors_are_faults() {
        let mut a = OdriveAxis::new(0, TIMING);
        a.start(0);
        a.handle_frame(&hb(0, 0, 8), 0, &mut vec![]);
        a.handle_timeout(300 * MS, &mut vec![]);
        assert_eq!(a.phase(), AxisPhase::Ready, "three periods are allowed");
        a.handle_timeout(301 * MS, &mut vec![]);
        assert_eq!((a.phase(), a.status(0, 301 * MS, 0.0).fault), (AxisPhase::Fault, AxisFault::HeartbeatLost));
        assert!(!a.healthy(301 * MS));
        a.handle_frame(&hb(0, 0, 8), 400 * MS, &mut vec![]);
        assert!(a.healthy(400 * MS), "the fault is gone once heartbeats are back");
        a.start(400 * MS);
        a.handle_frame(&hb(0, 0, 8), 450 * MS, &mut vec![]);
        a.handle_frame(&hb(0, 0x40, 1), 550 * MS, &mut vec![]);
        assert_eq!(a.status(0, 550 * MS, 0.0).fault, AxisFault::DriveError);
        assert_eq!(a.status(0, 550 * MS, 0.0).axis_error, 0x40);
    }

    #[test]
    fn stop_sends_zero_then_idle() {
        let mut a = OdriveAxis::new(4, TIMING);
        let msgs: Vec<Message> = a.stop().iter().map(|f| odrive::decode(f).unwrap().1).collect();
        assert_eq!(
            msgs,
            [
                Message::SetInputVel { vel_turns_s: 0.0, torque_ff_nm: 0.0 },
                Message::SetAxisState { requested_state: 1 }
            ]
        );
    }
}
