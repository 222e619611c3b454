//! An emulated CiA 402 drive, sans-IO: one CANopen node with an object dictionary
//! and its SDO server (expedited transfers), the NMT slave with its boot-up and
//! heartbeat producer (0x1017), RPDOs and TPDOs mapped as the master writes them,
//! and per axis the CiA 402 state machine with fault and quick stop, and a velocity
//! loop with a first-order lag and an acceleration limit. `channels` is 1 for a servo
//! drive per wheel, 2 for a drive with two motors on one node (sub-indices 1 and 2 of
//! the per-axis objects, as the ZLAC8015D has).
//!
//! It watches its master as CiA 301 and CiA 402 say a drive does: the heartbeat of the
//! node 0x1016:01 names, within its consumer time (monitoring starts at the first
//! heartbeat heard), and each RPDO within its event timer (0x1400+n:05, the RPDO
//! deadline; watched while an axis is in OPERATION ENABLED, since a master stops
//! sending RPDOs once it has disabled the drive). Either miss is a communication
//! error: an EMCY (0x8130 heartbeat error, 0x8250 RPDO timeout), then what 0x6007 (the
//! abort connection option) says: nothing, a fault, disable voltage or a quick stop.
//! Its clock may be other than the axes' ([`VirtualCia402::watch_frame`],
//! [`VirtualCia402::watch`]): in lockstep the axes keep virtual time, the watch wall time.
//!
//! Positions (0x6064) are in counts of the motor's encoder; velocities in the drive's
//! velocity units: 0x60FF `counts_s_per_unit` counts/s each (1 for counts/s; counts
//! per turn / 60 for rpm), 0x606C `actual_counts_s_per_unit` (the same on most drives,
//! a tenth of it on a ZLAC8015D). TPDOs go out at their event timer
//! (0x1800+n:05, ms) in OPERATIONAL or, with no timer, in answer to each RPDO.

use super::cia402::{self, State};
use super::nmt::{NmtCommand, NmtState};
use super::pdo::{Entry, Mapping, Pdo};
use super::{cob, NodeId, Object};
use crate::Frame;
use std::collections::BTreeMap;

/// Device type (0x1000): profile 402, servo drive.
pub const DEVICE_TYPE_402: u32 = 0x0002_0192;
/// EMCY code of a fault injected into an emulated axis: "device specific".
pub const EMCY_INJECTED_FAULT: u16 = 0xFF00;
/// 0x6502, the drive modes supported: profile velocity (bit 2) and cyclic synchronous
/// velocity (bit 8).
pub const SUPPORTED_MODES: u32 = (1 << 2) | (1 << 8);
/// A test hook of the emulation (a manufacturer object): writing 1 injects a drive
/// fault into every axis (FAULT and an EMCY), 0 clears its cause (FAULT stays until a
/// fault reset).
pub const FAULT_TRIGGER: Object = Object::new(0x2FFF, 0);
/// EMCY codes of a communication error (CiA 301 table 21).
pub const EMCY_HEARTBEAT_ERROR: u16 = 0x8130;
pub const EMCY_RPDO_TIMEOUT: u16 = 0x8250;
/// 0x6007 at power-on: CiA 402's default, a fault signal.
pub const ABORT_OPTION_DEFAULT: i16 = cia402::ABORT_FAULT;

/// Parameters of an emulated drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceParams {
    /// 1 (one axis) or 2 (two axes on sub-indices 1 and 2).
    pub channels: u8,
    /// The heartbeat producer time at boot (0x1017), ms; 0 for none.
    pub heartbeat_ms: u16,
    pub velocity_time_constant_s: f64,
    pub accel_limit_counts_s2: f64,
    /// Counts/s of one unit of 0x60FF.
    pub counts_s_per_unit: f64,
    /// Counts/s of one unit of 0x606C (a ZLAC8015D's is a tenth of its 0x60FF unit).
    pub actual_counts_s_per_unit: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Axis {
    state: State,
    controlword: u16,
    mode: i8,
    target: i32,
    vel: f64,
    pos: f64,
    fault: bool,
}

impl Axis {
    fn new() -> Self {
        Self { state: State::SwitchOnDisabled, controlword: 0, mode: 0, target: 0, vel: 0.0, pos: 0.0, fault: false }
    }

    /// CiA 402's transitions on a new controlword (figure 15).
    fn on_controlword(&mut self, cw: u16) {
        let rising_reset = cw & 0x80 != 0 && self.controlword & 0x80 == 0;
        self.controlword = cw;
        use State::*;
        self.state = match self.state {
            Fault if rising_reset && !self.fault => SwitchOnDisabled,
            Fault | FaultReactionActive | NotReadyToSwitchOn => self.state,
            _ if cw & 0x02 == 0 => SwitchOnDisabled, // disable voltage
            OperationEnabled if cw & 0x04 == 0 => QuickStopActive,
            QuickStopActive => QuickStopActive,
            _ if cw & 0x04 == 0 => SwitchOnDisabled, // quick stop from a state without power
            _ if cw & 0x87 == 0x06 => ReadyToSwitchOn,
            SwitchOnDisabled => SwitchOnDisabled,
            ReadyToSwitchOn | SwitchedOn | OperationEnabled if cw & 0x8F == 0x0F => OperationEnabled,
            ReadyToSwitchOn | SwitchedOn | OperationEnabled if cw & 0x8F == 0x07 => SwitchedOn,
            s => s,
        };
    }

    fn statusword(&self) -> u16 {
        self.state.statusword()
    }
}

/// One emulated CiA 402 node.
#[derive(Debug, Clone)]
pub struct VirtualCia402 {
    node: NodeId,
    p: DeviceParams,
    nmt: NmtState,
    booted: bool,
    heartbeat_ms: u16,
    next_heartbeat_ns: u64,
    axes: Vec<Axis>,
    /// PDO communication and mapping parameters, as written (0x1400–0x1BFF).
    pdo_params: BTreeMap<Object, u32>,
    last_ns: Option<u64>,
    counts: BTreeMap<&'static str, u64>,
    quick_stop_option: i16,
    /// 0x200F: the ZLAC8015D's synchronous (1) or asynchronous (0) update.
    sync_update: u16,
    /// When each TPDO (1 to 4) with an event timer is next due.
    next_tpdo_ns: [u64; 4],
    /// A bad drive, for tests: writes to this object are refused with this abort code.
    refuse: Option<(Object, u32)>,
    /// A bad drive, for tests: the controlword is taken and ignored.
    stuck: bool,
    /// EMCYs to send after the current answer (a fault injected by SDO).
    emcy_out: Vec<Frame>,
    /// Injected faults: no heartbeats; every frame dropped, received and sent.
    heartbeat_stopped: bool,
    dropping: bool,
    /// The watch of the master (module docs), on the watch's own clock.
    watch: MasterWatch,
}

/// The drive's watch of its master: 0x1016:01, 0x6007 and the RPDOs' deadline.
#[derive(Debug, Clone)]
struct MasterWatch {
    /// 0x1016:01 as written.
    consumer_entry: u32,
    /// Its consumer, if the entry names a node and a time.
    consumer: Option<super::nmt::HeartbeatConsumer>,
    /// 0x6007.
    abort_option: i16,
    /// When an RPDO last came, while the deadline is watched.
    rpdo_heard_ns: Option<u64>,
    /// Communication errors so far (each one EMCY and one action).
    errors: u64,
}

impl MasterWatch {
    fn new() -> Self {
        Self { consumer_entry: 0, consumer: None, abort_option: ABORT_OPTION_DEFAULT, rpdo_heard_ns: None, errors: 0 }
    }

    fn set_consumer(&mut self, entry: u32) {
        self.consumer_entry = entry;
        let (node, ms) = ((entry >> 16) as u8, u64::from(entry as u16));
        self.consumer =
            NodeId::new(node).filter(|_| ms > 0).map(|n| super::nmt::HeartbeatConsumer::new(n, ms * 1_000_000));
    }
}

/// Why an SDO access is refused (the abort code sent).
const ABORT_NO_OBJECT: u32 = 0x0602_0000;
const ABORT_NO_SUB: u32 = 0x0609_0011;
const ABORT_READ_ONLY: u32 = 0x0601_0002;
const ABORT_RANGE: u32 = 0x0609_0030;
const ABORT_LENGTH: u32 = 0x0607_0010;
const ABORT_COMMAND: u32 = 0x0504_0001;
const ABORT_STATE: u32 = 0x0800_0022;

impl VirtualCia402 {
    pub fn new(node: NodeId, p: DeviceParams) -> Self {
        let axes = vec![Axis::new(); usize::from(p.channels.clamp(1, 2))];
        let mut d = Self {
            node,
            p,
            nmt: NmtState::PreOperational,
            booted: false,
            heartbeat_ms: p.heartbeat_ms,
            next_heartbeat_ns: 0,
            axes,
            pdo_params: BTreeMap::new(),
            last_ns: None,
            counts: BTreeMap::new(),
            quick_stop_option: 2,
            sync_update: 0,
            next_tpdo_ns: [0; 4],
            refuse: None,
            stuck: false,
            emcy_out: Vec::new(),
            heartbeat_stopped: false,
            dropping: false,
            watch: MasterWatch::new(),
        };
        d.default_pdos();
        d
    }

    pub fn node(&self) -> NodeId {
        self.node
    }

    pub fn nmt_state(&self) -> NmtState {
        self.nmt
    }

    pub fn state(&self, axis: usize) -> State {
        self.axes[axis].state
    }

    pub fn velocity_counts_s(&self, axis: usize) -> f64 {
        self.axes[axis].vel
    }

    /// The target of `axis`, in counts/s.
    pub fn target_counts_s(&self, axis: usize) -> f64 {
        f64::from(self.axes[axis].target) * self.p.counts_s_per_unit
    }

    /// An injected fault: heartbeats stop (or resume).
    pub fn stop_heartbeats(&mut self, stopped: bool) {
        self.heartbeat_stopped = stopped;
    }

    /// An injected fault: every frame is dropped, received and sent (or no longer).
    pub fn drop_frames(&mut self, dropping: bool) {
        self.dropping = dropping;
    }

    /// Makes this a bad drive: every write to `object` is refused with the abort `code`.
    pub fn refuse_writes(&mut self, object: Object, code: u32) {
        self.refuse = Some((object, code));
    }

    /// Makes this a bad drive: its statusword stays in its state, whatever the
    /// controlword says.
    pub fn ignore_controlword(&mut self) {
        self.stuck = true;
    }

    /// Every axis stands still with a zero target.
    pub fn at_rest(&self) -> bool {
        self.axes.iter().all(|a| a.target == 0 && a.vel == 0.0)
    }

    /// Every axis in OPERATION ENABLED in a velocity mode, the node OPERATIONAL.
    pub fn enabled(&self) -> bool {
        self.nmt == NmtState::Operational
            && self.axes.iter().all(|a| a.state == State::OperationEnabled && matches!(a.mode, 3 | 9))
    }

    /// The heartbeat producer time (0x1017) now, ms.
    pub fn heartbeat_ms(&self) -> u16 {
        self.heartbeat_ms
    }

    pub fn channels(&self) -> usize {
        self.axes.len()
    }

    /// If `f` is one of this node's RPDOs (as mapped now, OPERATIONAL): whether every
    /// target velocity it carries is zero.
    pub fn rpdo_is_zero(&self, f: &Frame) -> Option<bool> {
        if self.nmt != NmtState::Operational || f.rtr {
            return None;
        }
        let m = (1..=4).filter_map(|n| self.mapping(Pdo::Rpdo(n))).find(|m| m.cob_id == f.id)?;
        let values = m.unpack(f.payload(), |_| false).ok()?;
        Some(m.entries.iter().zip(values).all(|(e, v)| e.object.index != 0x60FF || v == 0))
    }

    /// Every enabled TPDO, now (the lockstep drives send them per step).
    pub fn tpdo_frames(&mut self) -> Vec<Frame> {
        self.tpdos(|_| true)
    }

    /// Counters: SDO aborts sent, frames not understood.
    pub fn count(&self, what: &str) -> u64 {
        self.counts.get(what).copied().unwrap_or(0)
    }

    fn bump(&mut self, what: &'static str) {
        *self.counts.entry(what).or_default() += 1;
    }

    /// The default mapping (deploy/can/eds/ says the same): one axis, RPDO1
    /// controlword + target velocity, TPDO1 statusword + velocity actual, TPDO2
    /// position actual; two axes, RPDO1 controlword + both targets (0x60FF:03), TPDO1
    /// both velocities, TPDO2 both positions, TPDO3 the statusword.
    fn default_pdos(&mut self) {
        let n = u32::from(self.node.get());
        // Every PDO of the predefined set exists, disabled (bit 31), with no mapping;
        // the defaults below enable some.
        let rx = [cob::RPDO1, cob::RPDO2, cob::RPDO3, cob::RPDO4].map(|c| (Pdo::Rpdo as fn(u16) -> Pdo, c));
        let tx = [cob::TPDO1, cob::TPDO2, cob::TPDO3, cob::TPDO4].map(|c| (Pdo::Tpdo as fn(u16) -> Pdo, c));
        for (i, (pdo, base)) in rx.into_iter().chain(tx).enumerate() {
            let (comm, map) = pdo(i as u16 % 4 + 1).parameter_indices();
            self.pdo_params.insert(Object::new(comm, 1), 0x8000_0000 | (u32::from(base) + n));
            self.pdo_params.insert(Object::new(comm, 2), 0xFF);
            self.pdo_params.insert(Object::new(map, 0), 0);
        }
        let sub = |i: u8| if self.p.channels == 2 { i + 1 } else { 0 };
        let mut set = |pdo: Pdo, cob_id: u32, tt: u32, entries: &[(u16, u8, u8)]| {
            let (comm, map) = pdo.parameter_indices();
            self.pdo_params.insert(Object::new(comm, 1), cob_id + n);
            self.pdo_params.insert(Object::new(comm, 2), tt);
            self.pdo_params.insert(Object::new(map, 0), entries.len() as u32);
            for (i, &(index, s, bits)) in entries.iter().enumerate() {
                let e = Entry { object: Object::new(index, s), bits };
                self.pdo_params.insert(Object::new(map, i as u8 + 1), e.word());
            }
        };
        if self.p.channels == 2 {
            // Both motors at once, as the ZLAC8015D's public drivers map it.
            set(Pdo::Rpdo(1), u32::from(cob::RPDO1), 0xFF, &[(0x6040, 0, 16), (0x60FF, 3, 32)]);
            set(Pdo::Tpdo(1), u32::from(cob::TPDO1), 0xFF, &[(0x606C, 1, 32), (0x606C, 2, 32)]);
            set(Pdo::Tpdo(2), u32::from(cob::TPDO2), 0xFF, &[(0x6064, 1, 32), (0x6064, 2, 32)]);
            set(Pdo::Tpdo(3), u32::from(cob::TPDO3), 0xFF, &[(0x6041, 0, 16)]);
            return;
        }
        set(Pdo::Rpdo(1), u32::from(cob::RPDO1), 0xFF, &[(0x6040, 0, 16), (0x60FF, sub(0), 32)]);
        set(Pdo::Tpdo(1), u32::from(cob::TPDO1), 0xFF, &[(0x6041, 0, 16), (0x606C, sub(0), 32)]);
        set(Pdo::Tpdo(2), u32::from(cob::TPDO2), 0xFF, &[(0x6064, sub(0), 32)]);
    }

    /// The mapping of `pdo` as the parameters now say, if it is enabled and valid.
    fn mapping(&self, pdo: Pdo) -> Option<Mapping> {
        let (comm, map) = pdo.parameter_indices();
        let cob_id = *self.pdo_params.get(&Object::new(comm, 1))?;
        if cob_id & 0x8000_0000 != 0 {
            return None;
        }
        let n = *self.pdo_params.get(&Object::new(map, 0))?;
        let entries = (1..=n as u8)
            .map(|i| self.pdo_params.get(&Object::new(map, i)).map(|w| Entry::from_word(*w)))
            .collect::<Option<Vec<_>>>()?;
        let tt = *self.pdo_params.get(&Object::new(comm, 2)).unwrap_or(&0xFF) as u8;
        Mapping::new(pdo, (cob_id & 0x7FF) as u16, tt, entries).ok()
    }

    /// The axis an object's sub-index addresses: 0 for one channel; 1 or 2 for two.
    fn axis_of(&self, sub: u8) -> Option<usize> {
        match (self.p.channels, sub) {
            (1, 0) => Some(0),
            (2, 1 | 2) => Some(usize::from(sub - 1)),
            _ => None,
        }
    }

    /// Reads an object: its bytes, or the abort code.
    fn read(&self, o: Object) -> Result<Vec<u8>, u32> {
        let axis = |sub: u8| self.axis_of(sub).ok_or(ABORT_NO_SUB);
        Ok(match (o.index, o.sub) {
            (0x1000, 0) => DEVICE_TYPE_402.to_le_bytes().to_vec(),
            (0x1001, 0) => vec![u8::from(self.axes.iter().any(|a| a.fault))],
            (0x1017, 0) => self.heartbeat_ms.to_le_bytes().to_vec(),
            (0x1016, 0) => vec![1],
            (0x1016, 1) => self.watch.consumer_entry.to_le_bytes().to_vec(),
            (0x6007, 0) => self.watch.abort_option.to_le_bytes().to_vec(),
            (0x1018, 0) => vec![4],
            (0x1018, 1..=4) => 0u32.to_le_bytes().to_vec(),
            (0x1400..=0x1BFF, _) => match self.pdo_params.get(&o) {
                Some(v) if o.sub == 0 => vec![*v as u8],
                Some(v) if (o.index & 0x0200) == 0 && o.sub == 2 => vec![*v as u8],
                Some(v) if (o.index & 0x0200) == 0 && matches!(o.sub, 3 | 5) => (*v as u16).to_le_bytes().to_vec(),
                None if (o.index & 0x0A00) == 0x0800 && matches!(o.sub, 3 | 5) && self.is_pdo_index(o.index) => {
                    vec![0, 0]
                }
                Some(v) => v.to_le_bytes().to_vec(),
                None if o.sub == 0 => vec![0],
                None => return Err(if self.is_pdo_index(o.index) { ABORT_NO_SUB } else { ABORT_NO_OBJECT }),
            },
            (0x6040, 0) => self.axes[0].controlword.to_le_bytes().to_vec(),
            (0x6041, 0) => self.statusword().to_le_bytes().to_vec(),
            (0x605A, 0) => self.quick_stop_option.to_le_bytes().to_vec(),
            (0x200F, 0) if self.p.channels == 2 => self.sync_update.to_le_bytes().to_vec(),
            (0x6060, 0) => vec![self.axes[0].mode as u8],
            (0x6061, 0) => vec![self.axes[0].mode as u8],
            (0x6064 | 0x606C, 0) if self.p.channels == 2 => vec![2],
            (0x60FF, 0) if self.p.channels == 2 => vec![3],
            (0x6502, 0) => SUPPORTED_MODES.to_le_bytes().to_vec(),
            (0x2FFF, 0) => vec![u8::from(self.axes.iter().any(|a| a.fault))],
            (0x6064, s) => (self.axes[axis(s)?].pos.round() as i64 as i32).to_le_bytes().to_vec(),
            (0x606C, s) => {
                ((self.axes[axis(s)?].vel / self.p.actual_counts_s_per_unit).round() as i32).to_le_bytes().to_vec()
            }
            (0x60FF, 3) if self.p.channels == 2 => {
                // The two motors' targets in one word: left low, right high (i16 each).
                let lo = (self.axes[0].target as i16).to_le_bytes();
                let hi = (self.axes[1].target as i16).to_le_bytes();
                vec![lo[0], lo[1], hi[0], hi[1]]
            }
            (0x60FF, s) => self.axes[axis(s)?].target.to_le_bytes().to_vec(),
            (0x6040 | 0x6041 | 0x605A | 0x6060 | 0x6061 | 0x1000 | 0x1001 | 0x1016 | 0x1017 | 0x6007, _) => {
                return Err(ABORT_NO_SUB)
            }
            _ => return Err(ABORT_NO_OBJECT),
        })
    }

    fn is_pdo_index(&self, index: u16) -> bool {
        [0x1400u16, 0x1600, 0x1800, 0x1A00].iter().any(|b| (*b..*b + 4).contains(&index))
    }

    /// The statusword: the first axis's state (with two axes, the lower of the two:
    /// a fault of either shows).
    fn statusword(&self) -> u16 {
        match self.axes.iter().find(|a| a.state.is_fault()) {
            Some(a) => a.statusword(),
            None => self.axes[0].statusword(),
        }
    }

    /// Writes an object, or the abort code.
    fn write(&mut self, o: Object, data: &[u8]) -> Result<(), u32> {
        let int = |n: usize| -> Result<i64, u32> {
            if data.len() != n {
                return Err(ABORT_LENGTH);
            }
            let mut b = [0u8; 8];
            b[..n].copy_from_slice(data);
            let shift = 64 - 8 * n as u32;
            Ok(((u64::from_le_bytes(b) << shift) as i64) >> shift)
        };
        if let Some((_, code)) = self.refuse.filter(|(r, _)| *r == o) {
            return Err(code);
        }
        match (o.index, o.sub) {
            (0x1017, 0) => self.heartbeat_ms = int(2)? as u16,
            (0x1016, 1) => self.watch.set_consumer(int(4)? as u32),
            (0x6007, 0) => {
                let q = int(2)? as i16;
                if !(cia402::ABORT_NO_ACTION..=cia402::ABORT_QUICK_STOP).contains(&q) {
                    return Err(ABORT_RANGE);
                }
                self.watch.abort_option = q;
            }
            (0x1400..=0x1BFF, _) if self.is_pdo_index(o.index) => {
                let comm_param = o.index & 0x0200 == 0;
                let n = match o.sub {
                    0 => 1,
                    2 if comm_param => 1,
                    3 | 5 if comm_param => 2,
                    _ => 4,
                };
                let v = int(n)? as u32
                    & if n == 1 {
                        0xFF
                    } else if n == 2 {
                        0xFFFF
                    } else {
                        0xFFFF_FFFF
                    };
                let is_map = o.index & 0x0200 != 0;
                let comm = if is_map { o.index - 0x0200 } else { o.index };
                let enabled = self.pdo_params.get(&Object::new(comm, 1)).is_some_and(|c| c & 0x8000_0000 == 0);
                if is_map && enabled {
                    return Err(ABORT_STATE); // a mapping is written only while its PDO is disabled
                }
                if is_map && o.sub > 0 {
                    let e = Entry::from_word(v);
                    if !matches!(e.bits, 8 | 16 | 32) || self.read(e.object).is_err() {
                        return Err(0x0604_0041); // object cannot be mapped
                    }
                }
                if is_map && o.sub == 0 {
                    let bits: u32 = (1..=v as u8)
                        .map(|i| self.pdo_params.get(&Object::new(o.index, i)).map_or(0, |w| w & 0xFF))
                        .sum();
                    if v > 8 || bits > 64 {
                        return Err(0x0604_0042);
                    }
                }
                self.pdo_params.insert(o, v);
            }
            (0x6040, 0) => {
                let cw = int(2)? as u16;
                if self.stuck {
                    return Ok(());
                }
                for a in &mut self.axes {
                    a.on_controlword(cw);
                }
            }
            (0x2FFF, 0) => match int(1)? {
                0 => (0..self.axes.len()).for_each(|a| self.clear_fault_cause(a)),
                1 => {
                    let frames: Vec<Frame> = (0..self.axes.len()).map(|a| self.inject_fault(a)).collect();
                    self.emcy_out.extend(frames.into_iter().take(1));
                }
                _ => return Err(ABORT_RANGE),
            },
            (0x605A, 0) => {
                let q = int(2)? as i16;
                if !(0..=7).contains(&q) {
                    return Err(ABORT_RANGE);
                }
                self.quick_stop_option = q;
            }
            (0x200F, 0) if self.p.channels == 2 => {
                let v = int(2)? as u16;
                if v > 1 {
                    return Err(ABORT_RANGE);
                }
                self.sync_update = v;
            }
            (0x6060, 0) => {
                let m = int(1)? as i8;
                if !matches!(m, cia402::MODE_PROFILE_VELOCITY | cia402::MODE_CYCLIC_SYNC_VELOCITY) {
                    return Err(ABORT_RANGE);
                }
                for a in &mut self.axes {
                    a.mode = m;
                }
            }
            (0x60FF, 3) if self.p.channels == 2 => {
                let v = int(4)? as u32;
                self.axes[0].target = i32::from(v as u16 as i16);
                self.axes[1].target = i32::from((v >> 16) as u16 as i16);
            }
            (0x60FF, s) => {
                let axis = self.axis_of(s).ok_or(ABORT_NO_SUB)?;
                self.axes[axis].target = int(4)? as i32;
            }
            _ => return Err(self.read(o).map_or_else(|code| code, |_| ABORT_READ_ONLY)),
        }
        Ok(())
    }

    fn sdo_answer(&self, data: [u8; 8]) -> Frame {
        Frame::data(cob::SDO_TX + u16::from(self.node.get()), &data)
    }

    fn abort(&mut self, o: Object, code: u32) -> Frame {
        self.bump("sdo_aborts");
        let [lo, hi] = o.index.to_le_bytes();
        let c = code.to_le_bytes();
        self.sdo_answer([0x80, lo, hi, o.sub, c[0], c[1], c[2], c[3]])
    }

    /// An SDO request: expedited download and upload (segmented ones are refused
    /// with 0x05040001, as is any other command); a master's abort gets no answer.
    fn on_sdo(&mut self, d: &[u8]) -> Option<Frame> {
        if d.len() != 8 {
            self.bump("malformed");
            return Some(self.abort(Object::new(0, 0), ABORT_COMMAND));
        }
        let o = Object::new(u16::from_le_bytes([d[1], d[2]]), d[3]);
        let [lo, hi] = o.index.to_le_bytes();
        Some(match d[0] & 0xE0 {
            0x20 if d[0] & 0x02 != 0 => {
                let n = if d[0] & 0x01 != 0 { 4 - usize::from((d[0] >> 2) & 0x03) } else { 4 };
                match self.write(o, &d[4..4 + n]) {
                    Ok(()) => self.sdo_answer([0x60, lo, hi, o.sub, 0, 0, 0, 0]),
                    Err(code) => self.abort(o, code),
                }
            }
            0x40 => match self.read(o) {
                Ok(v) if v.len() <= 4 => {
                    let mut a = [0x43 | (((4 - v.len()) as u8) << 2), lo, hi, o.sub, 0, 0, 0, 0];
                    a[4..4 + v.len()].copy_from_slice(&v);
                    self.sdo_answer(a)
                }
                Ok(_) => self.abort(o, ABORT_COMMAND),
                Err(code) => self.abort(o, code),
            },
            0x80 => return None,
            _ => self.abort(o, ABORT_COMMAND),
        })
    }

    /// A frame from the bus at `now_ns`: the frames the node answers with. The watch
    /// of the master takes it on the same clock ([`VirtualCia402::watch_frame`]).
    pub fn handle_frame(&mut self, f: &Frame, now_ns: u64) -> Vec<Frame> {
        self.watch_frame(f, now_ns);
        self.handle_frame_unwatched(f, now_ns)
    }

    /// What the watch of the master takes from a frame at `wall_ns` of its clock: the
    /// master's heartbeat, the RPDOs' arrival.
    pub fn watch_frame(&mut self, f: &Frame, wall_ns: u64) {
        if self.dropping || !self.booted || f.rtr {
            return;
        }
        if let Some(c) = &mut self.watch.consumer {
            if let Some(Ok((node, state))) = super::nmt::decode_heartbeat(f) {
                if node == c.node() {
                    c.on_heartbeat(state, wall_ns);
                }
            }
        }
        let rpdo = self.nmt == NmtState::Operational
            && (1..=4).filter_map(|n| self.mapping(Pdo::Rpdo(n))).any(|m| m.cob_id == f.id);
        if rpdo {
            self.watch.rpdo_heard_ns = Some(wall_ns);
        }
    }

    /// The RPDO deadline: the shortest event timer (0x1400+n:05) of the enabled RPDOs,
    /// if any has one.
    fn rpdo_deadline_ns(&self) -> Option<u64> {
        (1..=4u16)
            .filter(|&n| self.mapping(Pdo::Rpdo(n)).is_some())
            .filter_map(|n| self.pdo_params.get(&Object::new(Pdo::Rpdo(n).parameter_indices().0, 5)).copied())
            .filter(|&ms| ms > 0)
            .min()
            .map(|ms| u64::from(ms) * 1_000_000)
    }

    fn rpdo_watched(&self) -> bool {
        self.nmt == NmtState::Operational && self.axes.iter().any(|a| a.state == State::OperationEnabled)
    }

    /// At `wall_ns` of the watch's clock: a communication error, if the master fell
    /// silent or an RPDO is past its deadline: its EMCY, and 0x6007's action taken.
    pub fn watch(&mut self, wall_ns: u64) -> Vec<Frame> {
        if self.dropping || !self.booted {
            return Vec::new();
        }
        let mut out = Vec::new();
        let lost = self.watch.consumer.as_mut().and_then(|c| c.poll(wall_ns));
        if matches!(lost, Some(super::nmt::HeartbeatEvent::Lost { .. })) {
            out.push(self.communication_error(EMCY_HEARTBEAT_ERROR));
        }
        match (self.rpdo_deadline_ns(), self.watch.rpdo_heard_ns) {
            // Not watched now: the deadline counts again from now on.
            (Some(_), Some(_)) if !self.rpdo_watched() => self.watch.rpdo_heard_ns = Some(wall_ns),
            (Some(deadline), Some(t)) if wall_ns.saturating_sub(t) > deadline => {
                self.watch.rpdo_heard_ns = None;
                out.push(self.communication_error(EMCY_RPDO_TIMEOUT));
            }
            _ => {}
        }
        out
    }

    /// A communication error: the EMCY with `code`, and 0x6007's action on every axis.
    fn communication_error(&mut self, code: u16) -> Frame {
        self.watch.errors += 1;
        self.bump("communication_errors");
        for a in &mut self.axes {
            use State::*;
            a.state = match (self.watch.abort_option, a.state) {
                (cia402::ABORT_FAULT, _) => Fault,
                (cia402::ABORT_DISABLE_VOLTAGE, _) => SwitchOnDisabled,
                (cia402::ABORT_QUICK_STOP, OperationEnabled) => QuickStopActive,
                (cia402::ABORT_QUICK_STOP, ReadyToSwitchOn | SwitchedOn) => SwitchOnDisabled,
                (_, s) => s,
            };
        }
        // Error register: generic (bit 0) and communication (bit 4).
        super::emcy::Emcy { node: self.node, code, register: 0x11, manufacturer: [0; 5] }.frame()
    }

    /// Communication errors the watch has raised.
    pub fn communication_errors(&self) -> u64 {
        self.watch.errors
    }

    /// When [`VirtualCia402::watch`] next has something to check, on its clock.
    pub fn watch_due_ns(&self) -> Option<u64> {
        let hb = self.watch.consumer.as_ref().and_then(|c| c.deadline_ns());
        let rpdo = self.rpdo_deadline_ns().zip(self.watch.rpdo_heard_ns).map(|(d, t)| t + d + 1);
        hb.into_iter().chain(rpdo).min()
    }

    /// [`VirtualCia402::handle_frame`] without the watch (lockstep: the axes' time
    /// is virtual, the watch takes the frame on the wall clock).
    pub fn handle_frame_unwatched(&mut self, f: &Frame, now_ns: u64) -> Vec<Frame> {
        self.advance_to(now_ns);
        if self.dropping {
            return Vec::new();
        }
        let me = u16::from(self.node.get());
        if let Some((cmd, node)) = NmtCommand::decode(f) {
            if node == 0 || node == self.node.get() {
                return self.on_nmt(cmd, now_ns);
            }
            return Vec::new();
        }
        if !self.booted || f.rtr || self.nmt == NmtState::Stopped {
            return Vec::new();
        }
        if f.id == cob::SDO_RX + me {
            let mut out: Vec<Frame> = self.on_sdo(f.payload()).into_iter().collect();
            out.append(&mut self.emcy_out);
            return out;
        }
        if self.nmt == NmtState::Operational {
            for n in 1..=4 {
                let Some(m) = self.mapping(Pdo::Rpdo(n)) else { continue };
                if m.cob_id == f.id {
                    return self.on_rpdo(&m, f.payload(), now_ns);
                }
            }
        }
        Vec::new()
    }

    fn on_rpdo(&mut self, m: &Mapping, data: &[u8], now_ns: u64) -> Vec<Frame> {
        let Ok(values) = m.unpack(data, |o| o.index == 0x60FF) else {
            self.bump("malformed");
            return Vec::new();
        };
        for (e, v) in m.entries.iter().zip(values) {
            let bytes = v.to_le_bytes();
            let _ = self.write(e.object, &bytes[..usize::from(e.bits / 8)]);
        }
        // TPDOs without an event timer answer an RPDO (a master without SYNC sees its
        // effect); those with one keep their own time.
        let _ = now_ns;
        self.tpdos(|timer_ms| timer_ms == 0)
    }

    /// The event timer of TPDO `n`, ms.
    fn event_timer_ms(&self, n: u16) -> u32 {
        let comm = Pdo::Tpdo(n).parameter_indices().0;
        self.pdo_params.get(&Object::new(comm, 5)).copied().unwrap_or(0)
    }

    fn tpdos(&mut self, which: impl Fn(u32) -> bool) -> Vec<Frame> {
        (1..=4).filter(|&n| which(self.event_timer_ms(n))).filter_map(|n| self.tpdo_frame(n)).collect()
    }

    /// TPDO `n` with the values its mapping carries now, if it is enabled.
    fn tpdo_frame(&self, n: u16) -> Option<Frame> {
        let m = self.mapping(Pdo::Tpdo(n))?;
        let values: Vec<i64> = m
            .entries
            .iter()
            .map(|e| {
                let b = self.read(e.object).unwrap_or_default();
                let mut w = [0u8; 8];
                w[..b.len().min(8)].copy_from_slice(&b[..b.len().min(8)]);
                i64::from_le_bytes(w)
            })
            .collect();
        Some(Frame::data(m.cob_id, &m.pack(&values)))
    }

    fn on_nmt(&mut self, cmd: NmtCommand, now_ns: u64) -> Vec<Frame> {
        match cmd {
            NmtCommand::Start => self.nmt = NmtState::Operational,
            NmtCommand::Stop => self.nmt = NmtState::Stopped,
            NmtCommand::EnterPreOperational => self.nmt = NmtState::PreOperational,
            NmtCommand::ResetNode | NmtCommand::ResetCommunication => {
                if cmd == NmtCommand::ResetNode {
                    self.axes = vec![Axis::new(); self.axes.len()];
                    self.heartbeat_ms = self.p.heartbeat_ms;
                    self.watch.abort_option = ABORT_OPTION_DEFAULT;
                }
                let errors = self.watch.errors;
                self.watch = MasterWatch { abort_option: self.watch.abort_option, errors, ..MasterWatch::new() };
                self.pdo_params.clear();
                self.default_pdos();
                self.nmt = NmtState::PreOperational;
                self.next_heartbeat_ns = now_ns + u64::from(self.heartbeat_ms) * 1_000_000;
                return vec![NmtState::BootUp.heartbeat(self.node)];
            }
        }
        Vec::new()
    }

    /// Injects a drive fault into `axis`: FAULT, and an EMCY.
    pub fn inject_fault(&mut self, axis: usize) -> Frame {
        let a = &mut self.axes[axis];
        a.fault = true;
        a.state = State::Fault;
        super::emcy::Emcy {
            node: self.node,
            code: EMCY_INJECTED_FAULT,
            register: 0x01,
            manufacturer: [axis as u8, 0, 0, 0, 0],
        }
        .frame()
    }

    /// Clears an injected fault's cause (the drive stays in FAULT until reset).
    pub fn clear_fault_cause(&mut self, axis: usize) {
        self.axes[axis].fault = false;
    }

    /// Time passing: the velocity loops up to `now_ns`.
    pub fn advance_to(&mut self, now_ns: u64) {
        let Some(last) = self.last_ns.replace(now_ns) else { return };
        let dt = now_ns.saturating_sub(last) as f64 / 1e9;
        if dt <= 0.0 {
            return;
        }
        for a in &mut self.axes {
            let driving = a.state == State::OperationEnabled && matches!(a.mode, 3 | 9);
            let target = if driving { f64::from(a.target) * self.p.counts_s_per_unit } else { 0.0 };
            let (tau, accel) = (self.p.velocity_time_constant_s, self.p.accel_limit_counts_s2);
            if tau > 0.0 {
                // In sub-steps of at most 1 ms, as the emulated ODrive axis.
                let n = (dt / 1e-3).ceil().max(1.0);
                for _ in 0..n as u64 {
                    crate::virtual_drive::lagged_substep(&mut a.vel, &mut a.pos, target, tau, accel, dt / n);
                }
            } else {
                crate::virtual_drive::ramp_and_hold(&mut a.vel, &mut a.pos, target, accel, dt);
            }
            if a.state == State::QuickStopActive && a.vel == 0.0 {
                a.state = State::SwitchOnDisabled; // quick stop option 2: stop, then disabled
            }
        }
    }

    /// Boots the node (if it did not yet): its boot-up message.
    pub fn boot(&mut self, now_ns: u64) -> Frame {
        self.booted = true;
        self.next_heartbeat_ns = now_ns + u64::from(self.heartbeat_ms) * 1_000_000;
        NmtState::BootUp.heartbeat(self.node)
    }

    /// At `now_ns`: the boot-up message first, then heartbeats at the producer time,
    /// TPDOs at their event timers, and the watch of the master on the same clock.
    pub fn poll(&mut self, now_ns: u64) -> Vec<Frame> {
        self.advance_to(now_ns);
        let mut watched = self.watch(now_ns);
        let mut out = self.poll_unwatched(now_ns);
        out.append(&mut watched);
        out
    }

    fn poll_unwatched(&mut self, now_ns: u64) -> Vec<Frame> {
        if !self.booted {
            self.booted = true;
            self.next_heartbeat_ns = now_ns + u64::from(self.heartbeat_ms) * 1_000_000;
            return vec![NmtState::BootUp.heartbeat(self.node)];
        }
        let mut out = Vec::new();
        if self.heartbeat_ms > 0 && now_ns >= self.next_heartbeat_ns {
            self.next_heartbeat_ns = now_ns + u64::from(self.heartbeat_ms) * 1_000_000;
            if !self.heartbeat_stopped {
                out.push(self.nmt.heartbeat(self.node));
            }
        }
        if self.nmt == NmtState::Operational {
            for n in 1..=4u16 {
                let timer_ns = u64::from(self.event_timer_ms(n)) * 1_000_000;
                let due = &mut self.next_tpdo_ns[usize::from(n - 1)];
                if timer_ns == 0 || now_ns < *due {
                    continue;
                }
                *due = if now_ns - *due < timer_ns { *due + timer_ns } else { now_ns + timer_ns };
                out.extend(self.tpdo_frame(n));
            }
        }
        if self.dropping {
            out.clear();
        }
        out
    }

    /// When [`VirtualCia402::poll`] next has something to send.
    pub fn next_due_ns(&self) -> Option<u64> {
        if !self.booted {
            return Some(0);
        }
        let hb = (self.heartbeat_ms > 0).then_some(self.next_heartbeat_ns);
        let operational = self.nmt == NmtState::Operational;
        let tpdos = (1..=4u16)
            .filter(|&n| operational && self.event_timer_ms(n) > 0)
            .map(|n| self.next_tpdo_ns[usize::from(n - 1)]);
        hb.into_iter().chain(tpdos).chain(self.watch_due_ns()).min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopen::sdo::{SdoClient, SdoError, SdoRequest};

    fn drive(channels: u8) -> VirtualCia402 {
        let p = DeviceParams {
            channels,
            heartbeat_ms: 100,
            velocity_time_constant_s: 0.0,
            accel_limit_counts_s2: f64::INFINITY,
            counts_s_per_unit: 1.0,
            actual_counts_s_per_unit: 1.0,
        };
        VirtualCia402::new(NodeId::new(1).unwrap(), p)
    }

    /// An SDO transfer between this crate's client and the emulated drive.
    fn sdo(d: &mut VirtualCia402, req: SdoRequest) -> Result<Vec<u8>, SdoError> {
        let now = d.last_ns.unwrap_or(0);
        let mut c = SdoClient::new(d.node(), 1_000_000, 1);
        let mut f = c.start(req, now).unwrap();
        loop {
            let answers = d.handle_frame(&f, now);
            let step = c.on_frame(answers.first().expect("an answer"), now);
            if let Some(done) = step.done {
                return done;
            }
            f = step.send.expect("a next request");
        }
    }

    fn write(d: &mut VirtualCia402, o: Object, data: &[u8]) -> Result<Vec<u8>, SdoError> {
        sdo(d, SdoRequest::Download { object: o, data: data.to_vec() })
    }

    fn read(d: &mut VirtualCia402, o: Object) -> Vec<u8> {
        sdo(d, SdoRequest::Upload { object: o }).unwrap()
    }

    #[test]
    fn it_boots_up_beats_and_follows_nmt() {
        let mut d = drive(1);
        assert_eq!(d.poll(0), [Frame::data(0x701, &[0x00])], "boot-up first");
        assert_eq!(d.poll(50_000_000), []);
        assert_eq!(d.poll(100_000_000), [Frame::data(0x701, &[0x7F])], "pre-operational heartbeat");
        d.handle_frame(&NmtCommand::Start.frame(None), 150_000_000);
        assert_eq!(d.poll(200_000_000), [Frame::data(0x701, &[0x05])]);
        assert_eq!(
            d.handle_frame(&NmtCommand::ResetCommunication.frame(Some(d.node())), 210_000_000),
            [Frame::data(0x701, &[0])]
        );
        assert_eq!(d.nmt_state(), NmtState::PreOperational);
        write(&mut d, cia402::HEARTBEAT_PRODUCER_TIME, &[50, 0]).unwrap();
        assert_eq!(read(&mut d, cia402::HEARTBEAT_PRODUCER_TIME), [50, 0]);
    }

    #[test]
    fn its_object_dictionary_answers_by_sdo_and_aborts_what_it_has_not() {
        let mut d = drive(1);
        d.poll(0);
        assert_eq!(read(&mut d, cia402::DEVICE_TYPE), DEVICE_TYPE_402.to_le_bytes());
        let code = |e: SdoError| match e {
            SdoError::Aborted { code, .. } => code,
            other => panic!("{other:?}"),
        };
        assert_eq!(code(sdo(&mut d, SdoRequest::Upload { object: Object::new(0x2000, 0) }).unwrap_err()), 0x0602_0000);
        assert_eq!(code(write(&mut d, cia402::STATUSWORD, &[0, 0]).unwrap_err()), 0x0601_0002);
        assert_eq!(
            code(write(&mut d, cia402::MODES_OF_OPERATION, &[1]).unwrap_err()),
            0x0609_0030,
            "profile position refused"
        );
        assert_eq!(code(write(&mut d, Object::new(0x60FF, 1), &[0; 4]).unwrap_err()), 0x0609_0011);
        assert_eq!(d.count("sdo_aborts"), 4);
    }

    #[test]
    fn the_state_machine_by_sdo_drives_the_velocity_and_a_fault_needs_a_reset() {
        let mut d = drive(1);
        d.poll(0);
        write(&mut d, cia402::MODES_OF_OPERATION, &[3]).unwrap();
        assert_eq!(read(&mut d, cia402::MODES_OF_OPERATION_DISPLAY), [3]);
        let state = |d: &mut VirtualCia402| {
            State::of_statusword(u16::from_le_bytes(read(d, cia402::STATUSWORD).try_into().unwrap()))
        };
        assert_eq!(state(&mut d), Some(State::SwitchOnDisabled));
        for (cw, want) in
            [(0x06u16, State::ReadyToSwitchOn), (0x07, State::SwitchedOn), (0x0F, State::OperationEnabled)]
        {
            write(&mut d, cia402::CONTROLWORD, &cw.to_le_bytes()).unwrap();
            assert_eq!(state(&mut d), Some(want), "after 0x{cw:02X}");
        }
        write(&mut d, cia402::TARGET_VELOCITY, &1000i32.to_le_bytes()).unwrap();
        d.advance_to(1_000_000_000);
        assert_eq!(read(&mut d, cia402::VELOCITY_ACTUAL), 1000i32.to_le_bytes(), "same unit as 0x60FF");
        d.advance_to(2_000_000_000);
        let pos = i32::from_le_bytes(read(&mut d, cia402::POSITION_ACTUAL).try_into().unwrap());
        assert_eq!(pos, 2000, "two seconds at 1000 counts/s, position increasing with the velocity");
        d.inject_fault(0);
        assert_eq!(state(&mut d), Some(State::Fault));
        write(&mut d, cia402::CONTROLWORD, &0x80u16.to_le_bytes()).unwrap();
        assert_eq!(state(&mut d), Some(State::Fault), "the cause is still there");
        d.clear_fault_cause(0);
        write(&mut d, cia402::CONTROLWORD, &0u16.to_le_bytes()).unwrap();
        write(&mut d, cia402::CONTROLWORD, &0x80u16.to_le_bytes()).unwrap();
        assert_eq!(state(&mut d), Some(State::SwitchOnDisabled), "reset on the rising edge");
    }

    #[test]
    fn a_mapping_the_master_writes_is_the_one_used_and_two_channels_share_a_node() {
        let mut d = drive(2);
        d.poll(0);
        for req in Mapping::new(
            Pdo::Rpdo(1),
            0x201,
            0xFF,
            vec![Entry { object: cia402::CONTROLWORD, bits: 16 }, Entry { object: Object::new(0x60FF, 3), bits: 32 }],
        )
        .unwrap()
        .configuration()
        {
            sdo(&mut d, req).unwrap();
        }
        write(&mut d, cia402::MODES_OF_OPERATION, &[3]).unwrap();
        d.handle_frame(&NmtCommand::Start.frame(None), 0);
        // Shutdown, switch on, enable, each with both targets: left 100, right -200.
        let word = ((-200i16 as u16 as u32) << 16) | 100;
        for cw in [0x06u16, 0x07, 0x0F] {
            let [a, b] = cw.to_le_bytes();
            let w = word.to_le_bytes();
            d.handle_frame(&Frame::data(0x201, &[a, b, w[0], w[1], w[2], w[3]]), 0);
        }
        assert_eq!((d.state(0), d.state(1)), (State::OperationEnabled, State::OperationEnabled));
        d.advance_to(1_000_000_000);
        assert_eq!((d.velocity_counts_s(0), d.velocity_counts_s(1)), (100.0, -200.0));
        assert_eq!(read(&mut d, Object::new(0x606C, 2)), (-200i32).to_le_bytes());
        // A mapping written while its PDO is enabled is refused.
        let e = write(&mut d, Object::new(0x1600, 0), &[0]).unwrap_err();
        assert!(matches!(e, SdoError::Aborted { code: 0x0800_0022, .. }), "{e}");
    }

    /// A drive enabled by RPDO1 (controlword 0x0F, target 500) with its master's
    /// heartbeat (node 127) expected within 200 ms and 0x6007 = `option`.
    fn watched_drive(option: i16, rpdo_deadline_ms: Option<u16>) -> VirtualCia402 {
        let mut d = drive(1);
        d.poll(0);
        write(&mut d, cia402::CONSUMER_HEARTBEAT_TIME, &cia402::consumer_entry(127, 200).to_le_bytes()).unwrap();
        write(&mut d, cia402::ABORT_CONNECTION_OPTION, &option.to_le_bytes()).unwrap();
        if let Some(ms) = rpdo_deadline_ms {
            write(&mut d, Object::new(0x1400, 5), &ms.to_le_bytes()).unwrap();
        }
        write(&mut d, cia402::MODES_OF_OPERATION, &[3]).unwrap();
        d.handle_frame(&NmtCommand::Start.frame(None), 0);
        for cw in [0x06u16, 0x07, 0x0F] {
            let [a, b] = cw.to_le_bytes();
            let t = 500i32.to_le_bytes();
            d.handle_frame(&Frame::data(0x201, &[a, b, t[0], t[1], t[2], t[3]]), 0);
        }
        assert_eq!(d.state(0), State::OperationEnabled);
        d
    }

    fn master_heartbeat() -> Frame {
        NmtState::Operational.heartbeat(NodeId::new(127).unwrap())
    }

    fn emcy_codes(frames: &[Frame]) -> Vec<u16> {
        frames.iter().filter(|f| f.id == 0x81).map(|f| u16::from_le_bytes([f.data[0], f.data[1]])).collect()
    }

    #[test]
    fn the_consumer_and_the_abort_option_read_back_as_written_and_bad_values_are_refused() {
        let mut d = drive(1);
        d.poll(0);
        assert_eq!(read(&mut d, cia402::ABORT_CONNECTION_OPTION), 1i16.to_le_bytes(), "CiA 402's default");
        assert_eq!(read(&mut d, Object::new(0x1016, 0)), [1]);
        let entry = cia402::consumer_entry(127, 150);
        assert_eq!(entry, 0x007F_0096, "CiA 301: node id in bits 16-23, ms in bits 0-15");
        write(&mut d, cia402::CONSUMER_HEARTBEAT_TIME, &entry.to_le_bytes()).unwrap();
        assert_eq!(read(&mut d, cia402::CONSUMER_HEARTBEAT_TIME), entry.to_le_bytes());
        let e = write(&mut d, cia402::ABORT_CONNECTION_OPTION, &7i16.to_le_bytes()).unwrap_err();
        assert!(matches!(e, SdoError::Aborted { code: 0x0609_0030, .. }), "{e}");
        write(&mut d, cia402::ABORT_CONNECTION_OPTION, &3i16.to_le_bytes()).unwrap();
        assert_eq!(read(&mut d, cia402::ABORT_CONNECTION_OPTION), [3, 0]);
    }

    #[test]
    fn a_silent_master_is_a_communication_error_and_the_quick_stop_brings_the_axis_to_rest() {
        let ms = 1_000_000;
        let mut d = watched_drive(cia402::ABORT_QUICK_STOP, None);
        // Not monitored before the first heartbeat (CiA 301): no error however long.
        assert!(emcy_codes(&d.poll(1000 * ms)).is_empty());
        assert_eq!(d.state(0), State::OperationEnabled);
        d.handle_frame(&master_heartbeat(), 1000 * ms);
        for t in [1100, 1200, 1300] {
            assert!(emcy_codes(&d.poll(t * ms)).is_empty(), "heard at {t} ms");
            d.handle_frame(&master_heartbeat(), t * ms);
        }
        assert_eq!(d.watch_due_ns(), Some(1500 * ms + 1), "the consumer time after the last");
        assert!(emcy_codes(&d.poll(1500 * ms)).is_empty(), "exactly 200 ms is no loss");
        assert_eq!(emcy_codes(&d.poll(1500 * ms + 1)), [EMCY_HEARTBEAT_ERROR]);
        assert_eq!(d.state(0), State::QuickStopActive);
        assert_eq!(d.communication_errors(), 1);
        // The emulation's ramp is instant here: at rest, then SWITCH ON DISABLED (0x605A = 2).
        d.advance_to(1600 * ms);
        assert_eq!((d.state(0), d.velocity_counts_s(0)), (State::SwitchOnDisabled, 0.0));
        assert!(emcy_codes(&d.poll(3000 * ms)).is_empty(), "one error per loss");
        // The master again: watched again.
        d.handle_frame(&master_heartbeat(), 3000 * ms);
        assert_eq!(emcy_codes(&d.poll(3201 * ms)), [EMCY_HEARTBEAT_ERROR]);
        assert_eq!(d.communication_errors(), 2);
    }

    #[test]
    fn the_abort_option_decides_what_a_communication_error_does() {
        let ms = 1_000_000;
        for (option, want) in [
            (cia402::ABORT_NO_ACTION, State::OperationEnabled),
            (cia402::ABORT_FAULT, State::Fault),
            (cia402::ABORT_DISABLE_VOLTAGE, State::SwitchOnDisabled),
            (cia402::ABORT_QUICK_STOP, State::QuickStopActive),
        ] {
            let mut d = watched_drive(option, None);
            d.handle_frame(&master_heartbeat(), 0);
            assert_eq!(emcy_codes(&d.poll(201 * ms)), [EMCY_HEARTBEAT_ERROR], "0x6007 = {option}");
            assert_eq!(d.state(0), want, "0x6007 = {option}");
        }
    }

    #[test]
    fn an_rpdo_past_its_deadline_is_a_communication_error_while_the_axis_is_enabled() {
        let ms = 1_000_000;
        let mut d = watched_drive(cia402::ABORT_QUICK_STOP, Some(50));
        let rpdo = |cw: u16, v: i32| {
            let ([a, b], t) = (cw.to_le_bytes(), v.to_le_bytes());
            Frame::data(0x201, &[a, b, t[0], t[1], t[2], t[3]])
        };
        d.handle_frame(&master_heartbeat(), 0);
        for t in (10..=150).step_by(10) {
            d.handle_frame(&rpdo(0x0F, 500), t * ms);
            assert!(emcy_codes(&d.poll(t * ms)).is_empty(), "RPDOs every 10 ms at {t} ms");
            d.handle_frame(&master_heartbeat(), t * ms);
        }
        assert!(emcy_codes(&d.poll(200 * ms)).is_empty(), "50 ms after the last RPDO");
        assert_eq!(emcy_codes(&d.poll(200 * ms + 1)), [EMCY_RPDO_TIMEOUT]);
        assert_eq!(d.state(0), State::QuickStopActive);
        // A master that disabled the drive and went quiet on RPDOs trips nothing.
        let mut d = watched_drive(cia402::ABORT_QUICK_STOP, Some(50));
        d.handle_frame(&rpdo(0x07, 0), 10 * ms);
        assert_eq!(d.state(0), State::SwitchedOn);
        for t in (20..=1000).step_by(100) {
            assert!(emcy_codes(&d.poll(t * ms)).is_empty(), "disabled, at {t} ms");
            d.handle_frame(&master_heartbeat(), t * ms);
        }
    }
}
