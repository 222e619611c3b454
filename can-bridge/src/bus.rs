//! The CAN bus's health, sans-IO: Linux CAN error frames (`linux/can/error.h`) and the
//! bridge's own failed writes in, the controller's error state and counts out
//! (docs/src/canopen.md, "The bus"). Used for every drive family.
//!
//! An error frame carries its classes in the id (`CAN_ERR_*`) and details in the data:
//! byte 1 the controller's state (warning, passive, back to active), bytes 6 and 7 the
//! TX and RX error counters. Bus-off (`CAN_ERR_BUSOFF`) ends when the kernel reports
//! the controller restarted (`CAN_ERR_RESTARTED`: the interface's `restart-ms`,
//! networkd's `RestartSec=`, or `ip link set … type can restart`).

use proto::{BusState, BusStatus, ClockKind, Header, SenderId};

/// Error classes, the id bits of an error frame (`CAN_ERR_*`).
pub mod class {
    pub const TX_TIMEOUT: u32 = 0x001;
    pub const LOST_ARBITRATION: u32 = 0x002;
    pub const CONTROLLER: u32 = 0x004;
    pub const PROTOCOL: u32 = 0x008;
    pub const TRANSCEIVER: u32 = 0x010;
    pub const NO_ACK: u32 = 0x020;
    pub const BUS_OFF: u32 = 0x040;
    pub const BUS_ERROR: u32 = 0x080;
    pub const RESTARTED: u32 = 0x100;
    pub const COUNTERS: u32 = 0x200;
}

/// The controller's state in byte 1 of a [`class::CONTROLLER`] error (`CAN_ERR_CRTL_*`).
pub mod controller {
    pub const RX_OVERFLOW: u8 = 0x01;
    pub const TX_OVERFLOW: u8 = 0x02;
    pub const RX_WARNING: u8 = 0x04;
    pub const TX_WARNING: u8 = 0x08;
    pub const RX_PASSIVE: u8 = 0x10;
    pub const TX_PASSIVE: u8 = 0x20;
    pub const ACTIVE: u8 = 0x40;
}

/// What an error frame changed, for the bridge to act on and log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusEvent {
    /// The controller's state changed (to bus-off: every wheel must stop).
    State { from: BusState, to: BusState },
    /// The controller restarted after bus-off (it is error active again).
    Restarted,
}

/// One interface's health.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Interface {
    state: BusState,
}

/// The health of the bridge's interfaces, and the counts [`BusStatus`] publishes.
#[derive(Debug, Clone, PartialEq)]
pub struct BusMonitor {
    interfaces: Vec<Interface>,
    status: BusStatus,
}

impl BusMonitor {
    /// For `interfaces` CAN interfaces (indices 0 to n − 1), all error active.
    pub fn new(interfaces: usize, sender: SenderId) -> Self {
        let header = Header { seq: 0, stamp_ns: 0, clock: ClockKind::Monotonic, sender };
        Self {
            interfaces: vec![Interface { state: BusState::ErrorActive }; interfaces.max(1)],
            status: BusStatus::clean(header),
        }
    }

    /// The worst state over the interfaces now.
    pub fn state(&self) -> BusState {
        self.status.state
    }

    /// Any interface bus-off.
    pub fn is_off(&self) -> bool {
        self.status.state == BusState::BusOff
    }

    /// An error frame on `interface`: its class bits (the id without the flags) and its
    /// data (shorter data reads as zeros). Returns what changed.
    pub fn on_error_frame(&mut self, interface: usize, class_bits: u32, data: &[u8]) -> Vec<BusEvent> {
        let mut d = [0u8; 8];
        let n = data.len().min(8);
        d[..n].copy_from_slice(&data[..n]);
        let s = &mut self.status;
        s.error_frames += 1;
        if class_bits & class::TX_TIMEOUT != 0 {
            s.tx_timeouts += 1;
        }
        if class_bits & class::CONTROLLER != 0 && d[1] & (controller::RX_OVERFLOW | controller::TX_OVERFLOW) != 0 {
            s.overflows += 1;
        }
        if class_bits & class::COUNTERS != 0 {
            (s.tx_error_counter, s.rx_error_counter) = (d[6], d[7]);
        }
        let i = interface.min(self.interfaces.len() - 1);
        let from = self.interfaces[i].state;
        let mut events = Vec::new();
        // A restart reports the controller back to error active (a frame may say both
        // restarted and, again, bus-off: the latter wins).
        let mut to = from;
        if class_bits & class::RESTARTED != 0 {
            self.status.restarts += 1;
            to = BusState::ErrorActive;
            events.push(BusEvent::Restarted);
        }
        if class_bits & class::CONTROLLER != 0 && to != BusState::BusOff {
            let c = d[1];
            if c & (controller::RX_PASSIVE | controller::TX_PASSIVE) != 0 {
                to = BusState::ErrorPassive;
            } else if c & (controller::RX_WARNING | controller::TX_WARNING) != 0 {
                to = BusState::ErrorWarning;
            } else if c & controller::ACTIVE != 0 {
                to = BusState::ErrorActive;
            }
        }
        if class_bits & class::BUS_OFF != 0 {
            to = BusState::BusOff;
        }
        if to != from {
            let s = &mut self.status;
            match to {
                BusState::ErrorWarning => s.error_warnings += 1,
                BusState::ErrorPassive => s.error_passive += 1,
                BusState::BusOff => s.bus_off += 1,
                BusState::ErrorActive => {}
            }
            self.interfaces[i].state = to;
            events.push(BusEvent::State { from, to });
        }
        self.status.state = self.interfaces.iter().map(|f| f.state).max_by_key(|s| severity(*s)).expect("≥ 1");
        events
    }

    /// A frame the bridge could not write.
    pub fn on_tx_failure(&mut self) {
        self.status.tx_failures += 1;
    }

    /// Error frames and failed writes, together (the drive status's `bus_errors`).
    pub fn errors(&self) -> u64 {
        self.status.error_frames + self.status.tx_failures
    }

    /// The counts and state now, as the next [`BusStatus`] at `now_ns`.
    pub fn status(&mut self, now_ns: u64) -> BusStatus {
        let mut s = self.status;
        s.header.stamp_ns = now_ns;
        self.status.header.seq += 1;
        s
    }
}

fn severity(s: BusState) -> u8 {
    match s {
        BusState::ErrorActive => 0,
        BusState::ErrorWarning => 1,
        BusState::ErrorPassive => 2,
        BusState::BusOff => 3,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::Role;

    const ME: SenderId = SenderId { role: Role::CanBridge, instance: 1 };

    #[test]
    fn warning_passive_bus_off_and_restart_are_followed_and_counted() {
        let mut m = BusMonitor::new(1, ME);
        assert_eq!(m.state(), BusState::ErrorActive);
        let warn = m.on_error_frame(0, class::CONTROLLER, &[0, controller::TX_WARNING]);
        assert_eq!(warn, vec![BusEvent::State { from: BusState::ErrorActive, to: BusState::ErrorWarning }]);
        // The counters ride along (CAN_ERR_CNT): TX 128, RX 3.
        let passive =
            m.on_error_frame(0, class::CONTROLLER | class::COUNTERS, &[0, controller::TX_PASSIVE, 0, 0, 0, 0, 128, 3]);
        assert_eq!(passive, vec![BusEvent::State { from: BusState::ErrorWarning, to: BusState::ErrorPassive }]);
        assert!(m.on_error_frame(0, class::PROTOCOL, &[0, 0, 0x08, 0]).is_empty(), "a protocol error: counted only");
        let off = m.on_error_frame(0, class::BUS_OFF, &[]);
        assert_eq!(off, vec![BusEvent::State { from: BusState::ErrorPassive, to: BusState::BusOff }]);
        assert!(m.is_off());
        // A controller state in bus-off does not bring it back; a restart does.
        assert!(m.on_error_frame(0, class::CONTROLLER, &[0, controller::ACTIVE]).is_empty());
        assert!(m.is_off());
        let back = m.on_error_frame(0, class::RESTARTED, &[]);
        assert_eq!(
            back,
            vec![BusEvent::Restarted, BusEvent::State { from: BusState::BusOff, to: BusState::ErrorActive }]
        );
        m.on_tx_failure();
        let s = m.status(5);
        assert_eq!(
            (s.state, s.error_frames, s.error_warnings, s.error_passive, s.bus_off, s.restarts, s.tx_failures),
            (BusState::ErrorActive, 6, 1, 1, 1, 1, 1)
        );
        assert_eq!((s.tx_error_counter, s.rx_error_counter, s.header.stamp_ns), (128, 3, 5));
        assert_eq!(m.errors(), 7);
        assert_eq!(m.status(6).header.seq, 1, "each status its own seq");
    }

    #[test]
    fn the_worst_interface_is_the_bridges_state_and_odd_frames_are_only_counted() {
        let mut m = BusMonitor::new(2, ME);
        m.on_error_frame(1, class::BUS_OFF, &[]);
        m.on_error_frame(0, class::CONTROLLER, &[0, controller::RX_WARNING]);
        assert_eq!(m.state(), BusState::BusOff, "one interface off is off");
        m.on_error_frame(1, class::RESTARTED, &[]);
        assert_eq!(m.state(), BusState::ErrorWarning);
        // An interface index past the last, empty or overlong data, overflows.
        m.on_error_frame(7, class::CONTROLLER | class::TX_TIMEOUT, &[0, controller::RX_OVERFLOW, 0, 0, 0, 0, 0, 0, 9]);
        let s = m.status(0);
        assert_eq!((s.overflows, s.tx_timeouts, s.error_frames), (1, 1, 4));
        // A frame saying restarted and bus-off again (the restart failed) is bus-off.
        let again = m.on_error_frame(1, class::RESTARTED | class::BUS_OFF, &[]);
        assert!(again.contains(&BusEvent::State { from: BusState::ErrorActive, to: BusState::BusOff }), "{again:?}");
        assert!(m.is_off());
    }
}
