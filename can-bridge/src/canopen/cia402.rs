//! The CiA 402 drive profile's state machine as a master sees it: the statusword's
//! states (CiA 402 table 30), the controlword's commands (table 32), the step towards
//! OPERATION ENABLED from any state, a fault reset that checks the fault cleared, and
//! the objects the bridge uses.

use super::Object;

pub const CONTROLWORD: Object = Object::new(0x6040, 0);
pub const STATUSWORD: Object = Object::new(0x6041, 0);
pub const QUICK_STOP_OPTION: Object = Object::new(0x605A, 0);
pub const MODES_OF_OPERATION: Object = Object::new(0x6060, 0);
pub const MODES_OF_OPERATION_DISPLAY: Object = Object::new(0x6061, 0);
pub const POSITION_ACTUAL: Object = Object::new(0x6064, 0);
pub const VELOCITY_ACTUAL: Object = Object::new(0x606C, 0);
pub const TARGET_VELOCITY: Object = Object::new(0x60FF, 0);
pub const DEVICE_TYPE: Object = Object::new(0x1000, 0);
pub const ERROR_REGISTER: Object = Object::new(0x1001, 0);
pub const HEARTBEAT_PRODUCER_TIME: Object = Object::new(0x1017, 0);
/// 0x1016:01, the first consumer heartbeat time (CiA 301 7.5.2.33): the producer's
/// node id in bits 16–23, the consumer time in ms in bits 0–15.
pub const CONSUMER_HEARTBEAT_TIME: Object = Object::new(0x1016, 1);
/// 0x6007, the abort connection option code (CiA 402 6.2): what the drive does on a
/// communication error (a lost heartbeat of its master, an RPDO past its deadline).
pub const ABORT_CONNECTION_OPTION: Object = Object::new(0x6007, 0);
/// 0x6007's codes of CiA 402: 0 no action, 1 fault signal, 2 disable voltage, 3 quick stop.
pub const ABORT_NO_ACTION: i16 = 0;
pub const ABORT_FAULT: i16 = 1;
pub const ABORT_DISABLE_VOLTAGE: i16 = 2;
pub const ABORT_QUICK_STOP: i16 = 3;

/// The word of 0x1016:nn: `producer`'s heartbeat expected at least every `time_ms`.
pub const fn consumer_entry(producer: u8, time_ms: u16) -> u32 {
    ((producer as u32) << 16) | time_ms as u32
}

/// `0x6060` modes the bridge drives in.
pub const MODE_PROFILE_VELOCITY: i8 = 3;
pub const MODE_CYCLIC_SYNC_VELOCITY: i8 = 9;

/// A drive's state, from its statusword.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

impl State {
    /// The state a statusword shows (bits 0–3, 5 and 6); `None` for a combination
    /// CiA 402 gives no state.
    pub fn of_statusword(sw: u16) -> Option<Self> {
        Some(match (sw & 0x4F, sw & 0x6F) {
            (0x00, _) => State::NotReadyToSwitchOn,
            (0x40, _) => State::SwitchOnDisabled,
            (_, 0x21) => State::ReadyToSwitchOn,
            (_, 0x23) => State::SwitchedOn,
            (_, 0x27) => State::OperationEnabled,
            (_, 0x07) => State::QuickStopActive,
            (0x0F, _) => State::FaultReactionActive,
            (0x08, _) => State::Fault,
            _ => return None,
        })
    }

    /// A statusword in this state (voltage enabled, remote), as a drive would send it.
    pub fn statusword(self) -> u16 {
        let base = match self {
            State::NotReadyToSwitchOn => 0x00,
            State::SwitchOnDisabled => 0x40,
            State::ReadyToSwitchOn => 0x21,
            State::SwitchedOn => 0x23,
            State::OperationEnabled => 0x27,
            State::QuickStopActive => 0x07,
            State::FaultReactionActive => 0x0F,
            State::Fault => 0x08,
        };
        base | 0x0210 // voltage enabled (bit 4), remote (bit 9)
    }

    pub fn is_fault(self) -> bool {
        matches!(self, State::Fault | State::FaultReactionActive)
    }
}

/// Statusword bits besides the state.
pub mod sw {
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    pub const WARNING: u16 = 1 << 7;
    pub const REMOTE: u16 = 1 << 9;
    pub const TARGET_REACHED: u16 = 1 << 10;
}

/// Controlword commands (CiA 402 table 32).
pub mod cw {
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    pub const QUICK_STOP: u16 = 0x0002;
    pub const SHUTDOWN: u16 = 0x0006;
    pub const SWITCH_ON: u16 = 0x0007;
    pub const DISABLE_OPERATION: u16 = 0x0007;
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Bit 7: a fault reset on its rising edge.
    pub const FAULT_RESET: u16 = 0x0080;
}

/// The command a drive in `state` is given to move towards OPERATION ENABLED
/// (shutdown, switch on, enable operation); `None` where only waiting helps (not
/// ready, a fault reaction) or a fault must be reset first ([`FaultReset`]).
pub fn towards_operation_enabled(state: State) -> Option<u16> {
    match state {
        State::SwitchOnDisabled => Some(cw::SHUTDOWN),
        State::ReadyToSwitchOn => Some(cw::SWITCH_ON),
        State::SwitchedOn | State::OperationEnabled => Some(cw::ENABLE_OPERATION),
        State::QuickStopActive => Some(cw::DISABLE_VOLTAGE),
        State::NotReadyToSwitchOn | State::FaultReactionActive | State::Fault => None,
    }
}

/// A fault reset: bit 7 low, then high (the rising edge resets), then a check that the
/// drive left FAULT within `timeout_ns` (a reset the drive refused is reported, not
/// assumed).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FaultReset {
    timeout_ns: u64,
    phase: ResetPhase,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ResetPhase {
    Low,
    Rise,
    Waiting { since_ns: u64 },
    Done,
}

/// What a fault reset needs now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResetStep {
    /// Send this controlword.
    Send(u16),
    /// Wait for the next statusword.
    Wait,
    /// The fault cleared.
    Cleared,
    /// Still in FAULT this long after the rising edge.
    Stuck { after_ns: u64 },
}

impl FaultReset {
    pub fn new(timeout_ns: u64) -> Self {
        Self { timeout_ns, phase: ResetPhase::Low }
    }

    /// The next step, for the drive's latest state at `now_ns`.
    pub fn step(&mut self, state: State, now_ns: u64) -> ResetStep {
        match self.phase {
            ResetPhase::Low => {
                self.phase = ResetPhase::Rise;
                ResetStep::Send(cw::DISABLE_VOLTAGE)
            }
            ResetPhase::Rise => {
                self.phase = ResetPhase::Waiting { since_ns: now_ns };
                ResetStep::Send(cw::FAULT_RESET)
            }
            ResetPhase::Waiting { .. } if !state.is_fault() => {
                self.phase = ResetPhase::Done;
                ResetStep::Cleared
            }
            ResetPhase::Waiting { since_ns } if now_ns.saturating_sub(since_ns) > self.timeout_ns => {
                ResetStep::Stuck { after_ns: now_ns - since_ns }
            }
            ResetPhase::Waiting { .. } => ResetStep::Wait,
            ResetPhase::Done => ResetStep::Cleared,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statuswords_decode_into_cia_402s_states() {
        // Values as drives send them (voltage enabled, remote, target reached set or not).
        for (sw, state) in [
            (0x0000, State::NotReadyToSwitchOn),
            (0x0250, State::SwitchOnDisabled),
            (0x0231, State::ReadyToSwitchOn),
            (0x0233, State::SwitchedOn),
            (0x0637, State::OperationEnabled),
            (0x0217, State::QuickStopActive),
            (0x021F, State::FaultReactionActive),
            (0x0218, State::Fault),
            (0x0238, State::Fault),
        ] {
            assert_eq!(State::of_statusword(sw), Some(state), "statusword 0x{sw:04X}");
            assert_eq!(State::of_statusword(state.statusword()), Some(state));
        }
        assert_eq!(State::of_statusword(0x0001), None, "bit 0 without bit 5 and no fault bit");
    }

    #[test]
    fn bring_up_is_shutdown_switch_on_enable_operation() {
        let mut s = State::SwitchOnDisabled;
        let mut sent = vec![];
        for _ in 0..4 {
            let c = towards_operation_enabled(s).unwrap();
            sent.push(c);
            s = match (s, c) {
                (State::SwitchOnDisabled, cw::SHUTDOWN) => State::ReadyToSwitchOn,
                (State::ReadyToSwitchOn, cw::SWITCH_ON) => State::SwitchedOn,
                (State::SwitchedOn, cw::ENABLE_OPERATION) => State::OperationEnabled,
                (s, _) => s,
            };
        }
        assert_eq!(sent, [0x06, 0x07, 0x0F, 0x0F]);
        assert_eq!(towards_operation_enabled(State::Fault), None);
        assert_eq!(towards_operation_enabled(State::QuickStopActive), Some(0));
    }

    #[test]
    fn a_fault_reset_is_a_rising_edge_and_a_drive_stuck_in_fault_is_reported() {
        let mut r = FaultReset::new(500);
        assert_eq!(r.step(State::Fault, 0), ResetStep::Send(0x0000));
        assert_eq!(r.step(State::Fault, 0), ResetStep::Send(0x0080));
        assert_eq!(r.step(State::Fault, 100), ResetStep::Wait);
        assert_eq!(r.step(State::SwitchOnDisabled, 200), ResetStep::Cleared);
        let mut stuck = FaultReset::new(500);
        assert_eq!(stuck.step(State::Fault, 0), ResetStep::Send(0x0000));
        assert_eq!(stuck.step(State::Fault, 7), ResetStep::Send(0x0080), "the edge, whenever it is asked for");
        assert_eq!(stuck.step(State::Fault, 507), ResetStep::Wait);
        assert_eq!(stuck.step(State::Fault, 508), ResetStep::Stuck { after_ns: 501 });
    }
}
