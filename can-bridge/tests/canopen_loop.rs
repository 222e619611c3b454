//! The bridge core against emulated CANopen CiA 402 drives on a simulated bus, in
//! virtual time (1 ms steps): two servo drives (deploy/can/bench-cia402.toml) and the
//! ZLAC8015D's two motors on one node (bench-zlac8015d.toml). The bring-up's order on
//! the bus (read by this test's own decoder, not the bridge's codec), driving with the
//! profile's units, the safety rules, and drives that refuse.

use can_bridge::bridge::{Bridge, Mode, Outputs, StopReason};
use can_bridge::canopen::device::{DeviceParams, VirtualCia402};
use can_bridge::canopen::{NodeId, Object};
use can_bridge::config::BridgeConfig;
use can_bridge::drives;
use can_bridge::Frame;
use proto::{AxisFault, ClockKind, Header, RobotState, Role, SenderId, WheelCommand, WheelSpeeds};
use std::f64::consts::TAU;
use std::path::Path;

const MS: u64 = 1_000_000;
const CONTROLLER: SenderId = SenderId { role: Role::Controller, instance: 7 };

struct Bench {
    bridge: Bridge,
    devices: Vec<VirtualCia402>,
    /// Devices that are not polled (their heartbeats stop).
    silent: Vec<bool>,
    now: u64,
    /// Every frame the bridge sent, with its time.
    sent: Vec<(u64, Frame)>,
    states: Vec<RobotState>,
    cmd_seq: u64,
}

fn config(file: &str, edit: impl FnOnce(&mut BridgeConfig)) -> BridgeConfig {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/can").join(file);
    let mut cfg = BridgeConfig::from_text(&file, &std::fs::read_to_string(&file).unwrap()).unwrap();
    // A robot's timing, not the lockstep guest's.
    cfg.cmd_timeout_ns = 100 * MS;
    cfg.max_command_age_ns = 100 * MS;
    cfg.heartbeat_period_ns = 100 * MS;
    cfg.startup_timeout_ns = 3000 * MS;
    cfg.canopen.sdo_timeout_ns = 50 * MS;
    edit(&mut cfg);
    cfg
}

impl Bench {
    /// The bridge of `file` (timing of a robot, changed by `edit`) and its emulated
    /// drives, each changed by `bad` (a bad drive) before the start.
    fn new(file: &str, edit: impl FnOnce(&mut BridgeConfig), bad: impl Fn(&mut VirtualCia402)) -> Self {
        Self::with_drives(file, edit, bad, true)
    }

    fn with_drives(
        file: &str,
        edit: impl FnOnce(&mut BridgeConfig),
        bad: impl Fn(&mut VirtualCia402),
        drives_there: bool,
    ) -> Self {
        let cfg = config(file, edit);
        let zlac = cfg.right.node_id == cfg.left.node_id;
        let w = &cfg.right;
        let p = DeviceParams {
            channels: if zlac { 2 } else { 1 },
            heartbeat_ms: 0,
            velocity_time_constant_s: 0.0,
            accel_limit_counts_s2: f64::INFINITY,
            counts_s_per_unit: w.velocity_unit.turns_s(w.counts_per_turn) * w.counts_per_turn,
            actual_counts_s_per_unit: w.actual_velocity_unit.turns_s(w.counts_per_turn) * w.counts_per_turn,
        };
        let nodes: Vec<u8> = if zlac { vec![cfg.right.node_id] } else { vec![cfg.right.node_id, cfg.left.node_id] };
        let mut devices: Vec<VirtualCia402> =
            nodes.iter().map(|&n| VirtualCia402::new(NodeId::new(n).unwrap(), p)).collect();
        devices.iter_mut().for_each(&bad);
        if !drives_there {
            devices.clear();
        }
        let (drivers, seats) = drives::drivers(&cfg);
        let bridge = Bridge::with_drivers(cfg, drivers, seats, SenderId { role: Role::CanBridge, instance: 0 });
        let silent = vec![false; devices.len()];
        let mut b = Bench { bridge, devices, silent, now: 0, sent: vec![], states: vec![], cmd_seq: 0 };
        // The drives boot first, then the bridge starts.
        b.run_ms(1);
        let out = b.bridge.start(b.now);
        b.deliver(out);
        b
    }

    fn deliver(&mut self, out: Outputs) {
        self.states.extend(out.state);
        let mut replies = vec![];
        for f in out.frames {
            self.sent.push((self.now, f));
            for d in &mut self.devices {
                replies.extend(d.handle_frame(&f, self.now));
            }
        }
        self.deliver_to_bridge(replies);
    }

    fn deliver_to_bridge(&mut self, frames: Vec<Frame>) {
        for f in frames {
            // Every node sees every frame (the other drive ignores it).
            let mut replies = vec![];
            for d in &mut self.devices {
                replies.extend(d.handle_frame(&f, self.now));
            }
            let out = self.bridge.handle_frame(&f, self.now);
            self.deliver(out);
            self.deliver_to_bridge(replies);
        }
    }

    fn run_ms(&mut self, ms: u64) {
        for _ in 0..ms {
            self.now += MS;
            let mut frames = vec![];
            for (d, silent) in self.devices.iter_mut().zip(&self.silent) {
                // A silent drive's heartbeats are lost; its PDOs still come.
                frames.extend(d.poll(self.now).into_iter().filter(|f| !silent || f.id & 0x780 != 0x700));
            }
            self.deliver_to_bridge(frames);
            let out = self.bridge.poll(self.now);
            self.deliver(out);
        }
    }

    /// The bridge is dead (killed, hung, unplugged): only the drives' time passes.
    /// Returns what they sent.
    fn run_without_bridge_ms(&mut self, ms: u64) -> Vec<(u64, Frame)> {
        let mut sent = vec![];
        for _ in 0..ms {
            self.now += MS;
            for d in &mut self.devices {
                sent.extend(d.poll(self.now).into_iter().map(|f| (self.now, f)));
            }
        }
        sent
    }

    fn command(&mut self, right: f64, left: f64) {
        let state_seq = self.states.last().expect("a state to answer").header.seq;
        self.cmd_seq += 1;
        let cmd = WheelCommand {
            header: Header { seq: self.cmd_seq, stamp_ns: 0, clock: ClockKind::Monotonic, sender: CONTROLLER },
            state_seq,
            wheels: WheelSpeeds { right_rad_s: right, left_rad_s: left },
        };
        let out = self.bridge.handle_command(&cmd, self.now);
        self.deliver(out);
    }

    fn drive_ms(&mut self, ms: u64, right: f64, left: f64) {
        for _ in 0..ms / 10 {
            self.command(right, left);
            self.run_ms(10);
        }
    }

    fn until(&mut self, what: &str, done: impl Fn(&Bench) -> bool, within_ms: u64) {
        for _ in 0..within_ms {
            if done(self) {
                return;
            }
            self.run_ms(1);
        }
        panic!("not {what} within {within_ms} ms: {:?} {:?}", self.bridge.mode(), self.bridge.fault_details());
    }

    fn until_driving(&mut self) {
        self.until("driving", |b| b.bridge.mode() == Mode::Driving && !b.states.is_empty(), 3000);
    }

    /// The bus log from `t` on, decoded by [`decode`].
    fn log_since(&self, t: u64) -> Vec<Decoded> {
        self.sent.iter().filter(|(at, _)| *at >= t).map(|(_, f)| decode(f)).collect()
    }
}

/// A frame as CiA 301 reads: this test's own decoder.
#[derive(Debug, Clone, PartialEq)]
enum Decoded {
    Nmt {
        cs: u8,
        node: u8,
    },
    /// An expedited SDO download (client to server).
    SdoWrite {
        node: u8,
        index: u16,
        sub: u8,
        value: u32,
    },
    SdoRead {
        node: u8,
        index: u16,
        sub: u8,
    },
    Rpdo {
        node: u8,
        data: Vec<u8>,
    },
    Other(u16),
}

fn decode(f: &Frame) -> Decoded {
    let d = f.payload();
    let node = (f.id & 0x7F) as u8;
    match f.id & 0x780 {
        0x000 if f.id == 0 => Decoded::Nmt { cs: d[0], node: d[1] },
        0x600 if d[0] & 0xE3 == 0x23 => Decoded::SdoWrite {
            node,
            index: u16::from_le_bytes([d[1], d[2]]),
            sub: d[3],
            value: u32::from_le_bytes([d[4], d[5], d[6], d[7]]),
        },
        0x600 if d[0] == 0x40 => Decoded::SdoRead { node, index: u16::from_le_bytes([d[1], d[2]]), sub: d[3] },
        0x200 => Decoded::Rpdo { node, data: d.to_vec() },
        _ => Decoded::Other(f.id),
    }
}

/// The first position in `log` where `pred` holds, after `from`.
fn find(log: &[Decoded], from: usize, what: &str, pred: impl Fn(&Decoded) -> bool) -> usize {
    from + log[from..].iter().position(pred).unwrap_or_else(|| panic!("no {what} after {from} in {log:#?}"))
}

fn assert_bring_up_in_order(log: &[Decoded], node: u8) {
    let pre_op = find(log, 0, "NMT pre-operational", |d| *d == Decoded::Nmt { cs: 0x80, node });
    let pdo = find(
        log,
        pre_op,
        "a PDO mapping write",
        |d| matches!(d, Decoded::SdoWrite { node: n, index: 0x1600..=0x1BFF, .. } if *n == node),
    );
    // The drive's watch of the bridge, each write read back: 0x1016:01 = the bridge's
    // node id (127) << 16 | its consumer time (ms); 0x6007 = 3, quick stop.
    let consumer = find(
        log,
        pre_op,
        "the heartbeat consumer",
        |d| matches!(d, Decoded::SdoWrite { node: n, index: 0x1016, sub: 1, value } if *n == node && value >> 16 == 127 && value & 0xFFFF > 0),
    );
    find(log, consumer, "0x1016:01 read back", |d| *d == Decoded::SdoRead { node, index: 0x1016, sub: 1 });
    let abort = find(
        log,
        pre_op,
        "the abort connection option",
        |d| matches!(d, Decoded::SdoWrite { node: n, index: 0x6007, sub: 0, value: 3 } if *n == node),
    );
    find(log, abort, "0x6007 read back", |d| *d == Decoded::SdoRead { node, index: 0x6007, sub: 0 });
    let start = find(log, pdo, "NMT start", |d| *d == Decoded::Nmt { cs: 0x01, node });
    assert!(consumer < start && abort < start, "the watch is set up before NMT start");
    assert!(
        !log[start..]
            .iter()
            .any(|d| matches!(d, Decoded::SdoWrite { node: n, index: 0x1400..=0x1BFF, .. } if *n == node)),
        "PDO configuration after NMT start"
    );
    let mode = find(
        log,
        start,
        "the mode",
        |d| matches!(d, Decoded::SdoWrite { node: n, index: 0x6060, sub: 0, value: 3 } if *n == node),
    );
    let cw = |v: u32| move |d: &Decoded| matches!(d, Decoded::SdoWrite { node: n, index: 0x6040, sub: 0, value } if *n == node && *value == v);
    let six = find(log, mode, "controlword 6", cw(6));
    let seven = find(log, six, "controlword 7", cw(7));
    let f = find(log, seven, "controlword 0xF", cw(0xF));
    let first_rpdo =
        log.iter().position(|d| matches!(d, Decoded::Rpdo { node: n, .. } if *n == node)).expect("an RPDO");
    assert!(first_rpdo > f, "an RPDO at {first_rpdo} before enable operation at {f}");
}

fn motor_units(wheel_rad_s: f64, gear: f64, dir: f64, per_turn_s: f64) -> f64 {
    (dir * gear * wheel_rad_s / TAU / per_turn_s).round()
}

#[test]
fn cia402_drives_come_up_in_cia_301s_order_then_rpdos_drive_them_in_counts() {
    let mut b = Bench::new("bench-cia402.toml", |_| {}, |_| {});
    b.until_driving();
    for node in [1, 2] {
        assert_bring_up_in_order(&b.log_since(0), node);
        assert!(b.devices[usize::from(node - 1)].enabled());
    }
    b.drive_ms(500, 2.0, 1.0);
    // bench-cia402.toml: 9 motor turns per wheel turn, 4096 counts, the left mirrored.
    let per_count = 1.0 / 4096.0;
    let right = motor_units(2.0, 9.0, 1.0, per_count);
    let left = motor_units(1.0, 9.0, -1.0, per_count);
    assert_eq!(b.devices[0].target_counts_s(0), right);
    assert_eq!(b.devices[1].target_counts_s(0), left);
    let s = b.states.last().unwrap();
    // The speeds come back quantised to a count/s: within one count's wheel speed.
    let quantum = TAU / (9.0 * 4096.0);
    assert!((s.wheels.right_rad_s - 2.0).abs() <= quantum, "{:?}", s.wheels);
    assert!((s.wheels.left_rad_s - 1.0).abs() <= quantum, "{:?}", s.wheels);
    // States at the TPDO event timer (10 ms): about 50 in the half second.
    let n = b.states.len();
    assert!((40..=60).contains(&n), "{n} states");
    // The pose advanced as the wheels say: forward (heading +y in the paper's start).
    assert!(s.pose.y_m > -1.0 + 0.1, "{:?}", s.pose);
}

#[test]
fn a_zlac8015d_drives_both_motors_on_one_node_by_sub_index_in_rpm() {
    let mut b = Bench::new("bench-zlac8015d.toml", |_| {}, |_| {});
    b.until_driving();
    assert_bring_up_in_order(&b.log_since(0), 1);
    let log = b.log_since(0);
    assert!(log.contains(&Decoded::SdoWrite { node: 1, index: 0x200F, sub: 0, value: 1 }), "synchronous update");
    b.drive_ms(300, 3.0, 1.0);
    // Channel 1 (sub-index 1, the low half of 0x60FF:03) is the left motor, mirrored.
    let rpm = 1.0 / 60.0;
    let left = motor_units(1.0, 1.0, -1.0, rpm);
    let right = motor_units(3.0, 1.0, 1.0, rpm);
    let d = &b.devices[0];
    assert_eq!((d.target_counts_s(0), d.target_counts_s(1)), (left * 4096.0 / 60.0, right * 4096.0 / 60.0));
    let last_rpdo = log.iter().rev().find_map(|d| match d {
        Decoded::Rpdo { data, .. } => Some(data.clone()),
        _ => None,
    });
    assert_eq!(last_rpdo.unwrap().len(), 6, "controlword and 0x60FF:03");
    let s = b.states.last().unwrap();
    let quantum = TAU / 60.0;
    assert!((s.wheels.right_rad_s - 3.0).abs() <= quantum / 2.0 + 1e-9, "{:?}", s.wheels);
    assert!((s.wheels.left_rad_s - 1.0).abs() <= quantum / 2.0 + 1e-9, "{:?}", s.wheels);
}

/// A ZLAC8015D's actual velocity (0x606C) in 0.1 rpm while its targets are in rpm, as
/// public drivers of it read it: with `actual_velocity_unit = "0.1rpm"` the bridge
/// reads the speeds right (a bridge or an emulation that took 0x606C in the target's
/// unit would be off by ten).
#[test]
fn a_zlac8015d_reporting_its_speed_in_tenths_of_an_rpm_is_read_in_them() {
    use can_bridge::cia402_driver::VelocityUnit;
    let tenths = |c: &mut BridgeConfig| {
        c.right.actual_velocity_unit = VelocityUnit::DeciRpm;
        c.left.actual_velocity_unit = VelocityUnit::DeciRpm;
    };
    let mut b = Bench::new("bench-zlac8015d.toml", tenths, |_| {});
    b.until_driving();
    b.drive_ms(300, 3.0, 1.0);
    let s = b.states.last().unwrap();
    let quantum = TAU / 60.0;
    assert!((s.wheels.right_rad_s - 3.0).abs() <= quantum / 2.0 + 1e-9, "{:?}", s.wheels);
    assert!((s.wheels.left_rad_s - 1.0).abs() <= quantum / 2.0 + 1e-9, "{:?}", s.wheels);
    // The config key is read, and refused when it names no unit.
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/can/robot-zlac8015d.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    let cfg = BridgeConfig::from_text(&file, &text).unwrap();
    assert_eq!((cfg.right.velocity_unit, cfg.right.actual_velocity_unit), (VelocityUnit::Rpm, VelocityUnit::DeciRpm));
    let bad = text.replace("actual_velocity_unit = \"0.1rpm\"", "actual_velocity_unit = \"rps\"");
    let err = BridgeConfig::from_text(&file, &bad).unwrap_err().to_string();
    assert!(err.contains("actual_velocity_unit") && err.contains("0x606C"), "{err}");
}

/// After a stop, the RPDOs to `node` end in disable operation (controlword 7, zero).
fn ends_disabled(b: &Bench, since: u64, node: u8) -> bool {
    let last = b.log_since(since).into_iter().rev().find_map(|d| match d {
        Decoded::Rpdo { node: n, data } if n == node => Some(data),
        _ => None,
    });
    last.is_some_and(|d| d[0..2] == [7, 0] && d[2..].iter().all(|&x| x == 0))
}

#[test]
fn an_emcy_a_lost_heartbeat_and_a_command_timeout_stop_every_wheel() {
    // EMCY from node 2: both wheels stopped, the fault named.
    let mut b = Bench::new("bench-cia402.toml", |_| {}, |_| {});
    b.until_driving();
    b.drive_ms(100, 1.0, 1.0);
    let t = b.now;
    let emcy = b.devices[1].inject_fault(0);
    b.deliver_to_bridge(vec![emcy]);
    b.run_ms(1);
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::Fault));
    assert!(ends_disabled(&b, t, 1) && ends_disabled(&b, t, 2));
    let details = b.bridge.fault_details().join("; ");
    assert!(details.contains("node 2 EMCY 0xFF00"), "{details}");
    assert_eq!(b.bridge.status(b.now).left.fault, AxisFault::DriveError);
    assert_eq!(b.bridge.status(b.now).left.axis_error, 0xFF00);

    // Node 1 falls silent: lost after three heartbeat periods.
    let mut b = Bench::new("bench-cia402.toml", |_| {}, |_| {});
    b.until_driving();
    b.silent[0] = true;
    let t = b.now;
    for _ in 0..40 {
        b.drive_ms(10, 1.0, 1.0);
        if b.bridge.mode() != Mode::Driving {
            break;
        }
    }
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::Fault));
    assert_eq!(b.bridge.status(b.now).right.fault, AxisFault::HeartbeatLost);
    let after = b.now - t;
    assert!((300 * MS..=400 * MS).contains(&after), "lost after {} ms", after / MS);
    assert!(ends_disabled(&b, t, 2));

    // No command for the command timeout: zero, then disable operation.
    let mut b = Bench::new("bench-cia402.toml", |_| {}, |_| {});
    b.until_driving();
    b.drive_ms(100, 1.0, -1.0);
    let t = b.now;
    b.run_ms(120);
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::CommandTimeout));
    assert!(ends_disabled(&b, t, 1) && ends_disabled(&b, t, 2));
    assert_eq!(b.devices[0].target_counts_s(0), 0.0);
    // A fresh command brings them up again and drives.
    b.command(1.0, 1.0);
    b.until_driving();
    b.drive_ms(100, 1.0, 1.0);
    assert!(b.devices[0].target_counts_s(0) > 0.0);
}

#[test]
fn the_estop_is_a_quick_stop_on_the_bus_then_disable_voltage() {
    let mut b = Bench::new("bench-zlac8015d.toml", |_| {}, |_| {});
    b.until_driving();
    b.drive_ms(100, 2.0, 2.0);
    let t = b.now;
    let out = b.bridge.handle_estop(true, b.now);
    // A TPDO the drive sent before it took the quick stop (statusword OPERATION ENABLED,
    // TPDO3 of bench-zlac8015d.toml's mapping): no disable voltage, the ramp goes on.
    let stale = b.bridge.handle_frame(&Frame::data(0x381, &0x0027u16.to_le_bytes()), b.now);
    assert!(stale.frames.is_empty(), "a stale statusword cut the quick stop short: {:?}", stale.frames);
    b.deliver(out);
    let log = b.log_since(t);
    assert!(
        matches!(&log[0], Decoded::Rpdo { node: 1, data } if data[0..2] == [2, 0]),
        "first the quick stop by RPDO: {log:?}"
    );
    assert!(log.contains(&Decoded::SdoWrite { node: 1, index: 0x6040, sub: 0, value: 2 }), "and by SDO");
    b.run_ms(50);
    assert_eq!(b.devices[0].state(0), can_bridge::canopen::cia402::State::SwitchOnDisabled);
    let cw0 = b.log_since(t).iter().any(|d| matches!(d, Decoded::Rpdo { data, .. } if data[0..2] == [0, 0]));
    assert!(cw0, "disable voltage once the quick stop ended");
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::EStop));
}

/// The bridge dies mid-run (no frame of its own ever again): each drive's heartbeat
/// consumer misses the bridge's heartbeat within the consumer time, sends its EMCY
/// (0x8130) and quick-stops (0x6007 = 3): at rest, SWITCH ON DISABLED. Without the
/// consumer (`heartbeat_consumer = false`), the wheels keep their last target.
fn a_dead_bridge_is_stopped_by_the_drives_themselves(file: &str, consumer_ms: u64) {
    use can_bridge::canopen::cia402::State;
    let mut b = Bench::new(
        file,
        |c| {
            // A robot's: the bench files' are for a loaded VM.
            c.canopen.master_heartbeat_period_ns = 50 * MS;
            c.canopen.consumer_time_ms = consumer_ms as u16;
        },
        |_| {},
    );
    b.until_driving();
    b.drive_ms(200, 1.0, 1.0);
    let last_heartbeat = b.sent.iter().rev().find(|(_, f)| f.id == 0x77F).map(|(t, _)| *t).expect("the bridge beats");
    assert!(b.now - last_heartbeat <= 50 * MS, "a heartbeat every 50 ms");
    assert!(b.devices.iter().all(|d| d.velocity_counts_s(0) != 0.0), "driving before the death");
    let sent = b.run_without_bridge_ms(consumer_ms + 100);
    for d in &b.devices {
        let node = u16::from(d.node().get());
        let emcy = sent.iter().find(|(_, f)| f.id == 0x80 + node && f.data[..2] == 0x8130u16.to_le_bytes());
        let (at, _) = emcy.unwrap_or_else(|| panic!("node {node}: no heartbeat error EMCY in {sent:?}"));
        let after_ms = (at - last_heartbeat) / MS;
        assert!(
            after_ms > consumer_ms && after_ms <= consumer_ms + 2,
            "node {node}: {after_ms} ms after the last heartbeat"
        );
        for axis in 0..d.channels() {
            assert_eq!(
                (d.state(axis), d.velocity_counts_s(axis)),
                (State::SwitchOnDisabled, 0.0),
                "node {node} axis {axis}"
            );
        }
    }

    // The same death with drives the config says have no consumer: nothing stops them.
    let mut b = Bench::new(
        file,
        |c| {
            c.right.heartbeat_consumer = false;
            c.left.heartbeat_consumer = false;
        },
        |_| {},
    );
    b.until_driving();
    b.drive_ms(200, 1.0, 1.0);
    b.run_without_bridge_ms(consumer_ms + 1000);
    assert!(b.devices.iter().all(|d| d.state(0) == State::OperationEnabled && d.velocity_counts_s(0) != 0.0));
    assert!(b.log_since(0).iter().all(|d| !matches!(d, Decoded::SdoWrite { index: 0x1016 | 0x6007, .. })));
}

#[test]
fn cia402_drives_stop_themselves_when_the_bridge_dies() {
    a_dead_bridge_is_stopped_by_the_drives_themselves("bench-cia402.toml", 200);
}

#[test]
fn a_zlac8015d_stops_both_motors_itself_when_the_bridge_dies() {
    a_dead_bridge_is_stopped_by_the_drives_themselves("bench-zlac8015d.toml", 300);
}

#[test]
fn the_rpdo_deadline_is_written_and_read_back_where_the_config_sets_one() {
    let mut b = Bench::new("bench-cia402.toml", |c| c.canopen.rpdo_deadline_ms = 250, |_| {});
    b.until_driving();
    let log = b.log_since(0);
    for node in [1, 2] {
        let w = find(&log, 0, "0x1400:05", |d| *d == Decoded::SdoWrite { node, index: 0x1400, sub: 5, value: 250 });
        find(&log, w, "0x1400:05 read back", |d| *d == Decoded::SdoRead { node, index: 0x1400, sub: 5 });
    }
    // Driven through the deadline's watch without a trip: RPDOs come every 10 ms.
    b.drive_ms(500, 1.0, 1.0);
    assert_eq!(b.bridge.mode(), Mode::Driving);
    assert!(b.devices.iter().all(|d| d.communication_errors() == 0));
}

/// A bad drive: nothing is driven, the bridge stops on a fault that names the node and
/// the object.
fn refuses(file: &str, bad: impl Fn(&mut VirtualCia402), want: &[&str]) {
    let mut b = Bench::new(file, |_| {}, bad);
    b.until("faulted", |b| b.bridge.mode() == Mode::Stopped(StopReason::Fault), 4000);
    let details = b.bridge.fault_details().join("; ");
    for w in want {
        assert!(details.contains(w), "{w:?} not in {details:?}");
    }
    // Only stops went out: no RPDO enabling operation or with a target.
    let drove = |f: &Frame| matches!(decode(f), Decoded::Rpdo { data, .. } if data[0] & 0x0F == 0x0F || data[2..].iter().any(|&x| x != 0));
    assert!(!b.sent.iter().any(|(_, f)| drove(f)), "an RPDO drove");
    assert!(b.states.is_empty(), "a state was published");
}

#[test]
fn drives_that_never_boot_abort_refuse_the_mode_or_the_mapping_or_stick_get_a_clear_error() {
    // No drive answers: the first SDO times out.
    let mut b = Bench::with_drives("bench-cia402.toml", |_| {}, |_| {}, false);
    b.until("faulted", |b| b.bridge.mode() == Mode::Stopped(StopReason::Fault), 4000);
    let d = b.bridge.fault_details().join("; ");
    assert!(d.contains("node 1 did not answer the SDO transfer of 0x1017:00") && d.contains("does it boot"), "{d}");
    assert_eq!(b.bridge.status(b.now).right.fault, AxisFault::StartupTimeout);

    refuses(
        "bench-cia402.toml",
        |d| d.refuse_writes(Object::new(0x6060, 0), 0x0609_0030),
        &["aborted the SDO transfer of 0x6060:00: 0x06090030 (invalid value for parameter"],
    );
    refuses(
        "bench-cia402.toml",
        |d| d.refuse_writes(Object::new(0x1A00, 1), 0x0604_0041),
        &["0x1A00:01", "0x06040041", "the PDO mapping is refused"],
    );
    // A drive without a heartbeat consumer or abort connection option: named, with
    // the way to run it anyway.
    for object in [Object::new(0x1016, 1), Object::new(0x6007, 0)] {
        refuses(
            "bench-cia402.toml",
            |d| d.refuse_writes(object, 0x0602_0000),
            &[&format!("{object}"), "0x06020000", "cannot watch the bridge", "heartbeat_consumer = false"],
        );
    }
    refuses(
        "bench-zlac8015d.toml",
        |d| d.ignore_controlword(),
        &["node 1: statusword 0x0250 stuck in SwitchOnDisabled (0x6041:00) after controlword 0x0006"],
    );
}

/// The bridge and emulated ZLAC8015D in lockstep (`virtual-drive --lockstep-period-s`):
/// the bring-up by SDO is answered at once, the zero the armed bridge holds sends step
/// 0's TPDOs, and every RPDO after is one step of exactly one period.
#[test]
fn in_lockstep_each_rpdo_is_one_step_and_the_tpdos_of_the_step_answer_it() {
    use can_bridge::lockstep_drive::{LockstepDrives, LockstepParams, SteppedCia402};
    let cfg = config("bench-zlac8015d.toml", |_| {});
    let p = DeviceParams {
        channels: 2,
        heartbeat_ms: 100,
        velocity_time_constant_s: 0.0,
        accel_limit_counts_s2: f64::INFINITY,
        counts_s_per_unit: 4096.0 / 60.0,
        actual_counts_s_per_unit: 4096.0 / 60.0,
    };
    let node = VirtualCia402::new(NodeId::new(1).unwrap(), p);
    let lp = LockstepParams { period_ns: 20 * MS, retransmit_ns: 2000 * MS, latency: None };
    let mut drives = LockstepDrives::of(vec![SteppedCia402::new(node)], lp);
    let (drivers, seats) = drives::drivers(&cfg);
    let mut bridge = Bridge::with_drivers(cfg, drivers, seats, SenderId { role: Role::CanBridge, instance: 0 });
    let mut now = 0;
    let mut states = vec![];
    // Frames to the drives, answers back to the bridge, until nothing is left.
    fn exchange(
        bridge: &mut Bridge,
        drives: &mut LockstepDrives<SteppedCia402>,
        mut to_drives: Vec<Frame>,
        now: u64,
        states: &mut Vec<RobotState>,
    ) {
        while !to_drives.is_empty() {
            let answers: Vec<Frame> = to_drives.iter().flat_map(|f| drives.handle_frame(f, now)).collect();
            to_drives.clear();
            for a in answers {
                let out = bridge.handle_frame(&a, now);
                states.extend(out.state);
                to_drives.extend(out.frames);
            }
        }
    }
    let boot = drives.poll(0);
    for f in boot {
        bridge.handle_frame(&f, 0);
    }
    let out = bridge.start(0);
    exchange(&mut bridge, &mut drives, out.frames, now, &mut states);
    while states.is_empty() {
        now += MS;
        assert!(now < 1000 * MS, "no state: {:?} {:?}", bridge.mode(), bridge.fault_details());
        let f = drives.poll(now);
        for f in f {
            let out = bridge.handle_frame(&f, now);
            exchange(&mut bridge, &mut drives, out.frames, now, &mut states);
        }
        let out = bridge.poll(now);
        exchange(&mut bridge, &mut drives, out.frames, now, &mut states);
    }
    assert_eq!((drives.stats().steps, drives.time_ns()), (0, 0), "step 0 is the armed bridge's");
    // 60 rpm on the right motor (channel 2): one motor turn per second, 4096 counts per
    // 20 ms step ... × 0.02 s.
    for k in 1..=5u64 {
        let cmd = WheelCommand {
            header: Header { seq: k, stamp_ns: 0, clock: ClockKind::Monotonic, sender: CONTROLLER },
            state_seq: states.last().unwrap().header.seq,
            wheels: WheelSpeeds { right_rad_s: TAU, left_rad_s: 0.0 },
        };
        let out = bridge.handle_command(&cmd, now);
        exchange(&mut bridge, &mut drives, out.frames, now, &mut states);
        assert_eq!(drives.stats().steps, k);
        assert_eq!(states.len() as u64, k + 1, "one state per step");
    }
    let s = states.last().unwrap();
    assert!((s.wheels.right_rad_s - TAU).abs() < 1e-9, "{:?}", s.wheels);
    assert_eq!(drives.axes()[0].node.velocity_counts_s(1), 4096.0);
}
