//! The bridge core against two emulated ODrive axes on a simulated bus, in virtual
//! time (1 ms steps): start-up, driving, and every safety rule of the bridge.

use can_bridge::bridge::{Bridge, Mode, Outputs, State, StopReason};
use can_bridge::config::BridgeConfig;
use can_bridge::driver::{OdriveAxis, OdriveTiming};
use can_bridge::odrive::{self, Message};
use can_bridge::virtual_drive::{Fault, VirtualAxis, VirtualAxisParams};
use can_bridge::Frame;
use proto::{AxisFault, ClockKind, Header, RobotState, Role, SenderId, WheelCommand, WheelSpeeds};
use std::path::Path;

const MS: u64 = 1_000_000;
const CONTROLLER: SenderId = SenderId { role: Role::Controller, instance: 7 };

struct Bench {
    bridge: Bridge,
    axes: [VirtualAxis; 2],
    now: u64,
    /// Every frame the bridge sent, with its time.
    sent: Vec<(u64, Frame)>,
    states: Vec<RobotState>,
    cmd_seq: u64,
}

impl Bench {
    fn new() -> Self {
        Self::with(|_| {})
    }

    /// A bench whose bridge config (deploy/can/bench.toml) is changed by `edit`.
    fn with(edit: impl FnOnce(&mut BridgeConfig)) -> Self {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/can/bench.toml");
        let mut cfg = BridgeConfig::from_text(&file, &std::fs::read_to_string(&file).unwrap()).unwrap();
        edit(&mut cfg);
        let t =
            OdriveTiming { heartbeat_period_ns: cfg.heartbeat_period_ns, startup_timeout_ns: cfg.startup_timeout_ns };
        let (r, l) = (cfg.right.node_id, cfg.left.node_id);
        let bridge = Bridge::new(
            cfg,
            Box::new(OdriveAxis::new(r, t)),
            Box::new(OdriveAxis::new(l, t)),
            SenderId { role: Role::CanBridge, instance: 0 },
        );
        let p = VirtualAxisParams {
            heartbeat_period_ns: 100 * MS,
            encoder_period_ns: 10 * MS,
            velocity_time_constant_s: 0.0,
            accel_limit_turns_s2: 1e6,
            watchdog_ns: 500 * MS,
        };
        let mut b = Bench {
            bridge,
            axes: [VirtualAxis::new(r, p), VirtualAxis::new(l, p)],
            now: 0,
            sent: vec![],
            states: vec![],
            cmd_seq: 0,
        };
        let out = b.bridge.start(0);
        b.deliver(out);
        b
    }

    fn deliver(&mut self, out: Outputs) {
        self.states.extend(out.state);
        let mut replies = vec![];
        for f in out.frames {
            self.sent.push((self.now, f));
            for a in &mut self.axes {
                replies.extend(a.handle_frame(&f, self.now));
            }
        }
        self.deliver_to_bridge(replies);
    }

    fn deliver_to_bridge(&mut self, frames: Vec<Frame>) {
        for f in frames {
            let out = self.bridge.handle_frame(&f, self.now);
            self.deliver(out);
        }
    }

    fn run_ms(&mut self, ms: u64) {
        for _ in 0..ms {
            self.now += MS;
            let frames: Vec<Frame> = self.axes.iter_mut().flat_map(|a| a.poll(self.now)).collect();
            self.deliver_to_bridge(frames);
            let out = self.bridge.poll(self.now);
            self.deliver(out);
        }
    }

    fn command(&mut self, sender: SenderId, right: f64, left: f64) -> Outputs {
        let state_seq = self.states.last().expect("a state to answer").header.seq;
        self.cmd_seq += 1;
        let cmd = WheelCommand {
            header: Header { seq: self.cmd_seq, stamp_ns: 0, clock: ClockKind::Monotonic, sender },
            state_seq,
            wheels: WheelSpeeds { right_rad_s: right, left_rad_s: left },
        };
        let out = self.bridge.handle_command(&cmd, self.now);
        let copy = out.clone();
        self.deliver(out);
        copy
    }

    /// Drives for `ms` with a command every 10 ms.
    fn drive_ms(&mut self, ms: u64, right: f64, left: f64) {
        for _ in 0..ms / 10 {
            self.command(CONTROLLER, right, left);
            self.run_ms(10);
        }
    }

    /// Runs until both axes are in closed loop (the bridge is driving).
    fn until_driving(&mut self) {
        for _ in 0..1000 {
            if self.bridge.mode() == Mode::Driving {
                return;
            }
            self.run_ms(1);
        }
        panic!("never reached Driving: {:?}", self.bridge.mode());
    }

    fn messages_since(&self, t: u64) -> Vec<(u64, u8, Message)> {
        self.sent
            .iter()
            .filter(|(at, _)| *at >= t)
            .map(|(at, f)| {
                let (n, m) = odrive::decode(f).unwrap();
                (*at, n, m)
            })
            .collect()
    }
}

#[test]
fn starts_up_then_drives_with_gear_and_sign_and_publishes_odometry() {
    let mut b = Bench::new();
    assert!(b.states.is_empty(), "no state before both axes are in closed loop");
    b.until_driving();
    b.run_ms(10);
    assert!(!b.states.is_empty(), "odometry flows once ready");
    b.drive_ms(500, 10.0, 10.0);
    // bench.toml: gear 1, right +1, left −1: 10 rad/s at the wheel is ±10/2π turns/s.
    let turns = 10.0 / std::f64::consts::TAU;
    assert!((b.axes[0].velocity_turns_s() - turns).abs() < 1e-4);
    assert!((b.axes[1].velocity_turns_s() + turns).abs() < 1e-4);
    // Straight ahead at v = rω = 1.5 m/s from (2, −1) heading +y.
    let s = b.states.last().unwrap();
    assert!((s.wheels.right_rad_s - 10.0).abs() < 1e-3 && (s.wheels.left_rad_s - 10.0).abs() < 1e-3, "{:?}", s.wheels);
    assert!((s.pose.x_m - 2.0).abs() < 1e-6 && s.pose.y_m > -1.0 + 1.5 * 0.4, "{:?}", s.pose);
    assert!(b
        .states
        .windows(2)
        .all(|w| w[1].header.seq == w[0].header.seq + 1 && w[1].header.stamp_ns > w[0].header.stamp_ns));
}

#[test]
fn command_timeout_sends_zero_then_idle_and_a_fresh_command_restarts() {
    let mut b = Bench::new();
    b.until_driving();
    b.run_ms(10);
    b.drive_ms(200, 20.0, 20.0);
    let last_cmd = b.now - 10 * MS;
    b.run_ms(200);
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::CommandTimeout));
    let msgs = b.messages_since(last_cmd + MS);
    let zero = msgs
        .iter()
        .position(|(_, _, m)| *m == Message::SetInputVel { vel_turns_s: 0.0, torque_ff_nm: 0.0 })
        .expect("zero velocity sent");
    let idle = msgs
        .iter()
        .position(|(_, _, m)| *m == Message::SetAxisState { requested_state: odrive::AXIS_STATE_IDLE })
        .expect("idle sent");
    assert!(zero < idle, "zero first, then idle");
    let (t_idle, _, _) = msgs[idle];
    let after_ms = (t_idle - last_cmd) / MS;
    assert!((100..=110).contains(&after_ms), "idle {after_ms} ms after the last command");
    assert!(!b.axes[0].is_closed_loop() && !b.axes[1].is_closed_loop());
    assert_eq!(b.bridge.counters().timeouts, 1);
    // Nothing more is addressed to the drives while no command comes.
    b.run_ms(300);
    assert!(b.messages_since(t_idle + MS).is_empty(), "the bridge keeps quiet: a dead controller is not hidden");
    // A fresh command restarts; driving resumes once both are back in closed loop.
    b.drive_ms(300, 5.0, 5.0);
    assert_eq!(b.bridge.mode(), Mode::Driving);
    assert!(b.axes[0].velocity_turns_s() > 0.5);
}

#[test]
fn after_start_up_the_axes_wait_for_the_first_command_then_the_timeout_runs() {
    let mut b = Bench::new();
    b.until_driving();
    // No controller yet: holding zero in closed loop, within the start-up timeout (3 s).
    b.run_ms(1000);
    assert_eq!(b.bridge.mode(), Mode::Driving);
    b.drive_ms(100, 4.0, 4.0);
    b.run_ms(150);
    assert_eq!(
        b.bridge.mode(),
        Mode::Stopped(StopReason::CommandTimeout),
        "the command timeout runs once commands came"
    );
    // And an armed bridge that never hears a controller idles at the start-up timeout.
    let mut b = Bench::new();
    b.until_driving();
    b.run_ms(3100);
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::CommandTimeout));
}

#[test]
fn stale_non_finite_and_foreign_commands_are_dropped() {
    let mut b = Bench::new();
    b.until_driving();
    b.run_ms(10);
    b.drive_ms(300, 3.0, 3.0);
    let before = b.sent.len();
    assert!(
        b.command(SenderId { role: Role::Controller, instance: 99 }, 50.0, 50.0).frames.is_empty(),
        "a second controller is foreign"
    );
    assert!(b.command(SenderId { role: Role::Tool, instance: 7 }, 50.0, 50.0).frames.is_empty(), "not a controller");
    assert!(b.command(CONTROLLER, f64::NAN, 1.0).frames.is_empty());
    assert!(b.command(CONTROLLER, f64::INFINITY, 1.0).frames.is_empty());
    // Stale: answers a state published 150 ms ago (> max_command_age 100 ms).
    let old = b.states.last().unwrap().header.seq.saturating_sub(15);
    let cmd = WheelCommand {
        header: Header { seq: 1000, stamp_ns: 0, clock: ClockKind::Monotonic, sender: CONTROLLER },
        state_seq: old,
        wheels: WheelSpeeds { right_rad_s: 50.0, left_rad_s: 50.0 },
    };
    assert!(b.bridge.handle_command(&cmd, b.now).frames.is_empty());
    let c = b.bridge.counters();
    assert_eq!((c.foreign, c.non_finite, c.stale), (2, 2, 1));
    assert_eq!(b.sent.len(), before, "nothing was sent for them");
}

#[test]
fn teleop_commands_drive_only_when_accepted_and_no_controller_drives() {
    const TELEOP: SenderId = SenderId { role: Role::Teleop, instance: 5 };
    let mut b = Bench::new();
    b.until_driving();
    b.run_ms(10);
    assert!(b.command(TELEOP, 3.0, 3.0).frames.is_empty(), "teleop without accept_teleop");
    assert_eq!(b.bridge.counters().foreign, 1);

    let mut b = Bench::with(|c| c.accept_teleop = true);
    b.until_driving();
    b.run_ms(10);
    assert!(!b.command(TELEOP, 3.0, 3.0).frames.is_empty(), "an accepted teleop command drives");
    // The teleop sender is latched: a controller is now foreign, as a second one would be.
    assert!(b.command(CONTROLLER, 50.0, 50.0).frames.is_empty());
    assert_eq!(b.bridge.counters().foreign, 1);

    // A controller that drove first keeps the wheels; teleop is then foreign.
    let mut b = Bench::with(|c| c.accept_teleop = true);
    b.until_driving();
    b.run_ms(10);
    b.drive_ms(50, 3.0, 3.0);
    assert!(b.command(TELEOP, 9.0, 9.0).frames.is_empty());
    assert_eq!(b.bridge.counters().foreign, 1);
}

#[test]
fn heartbeat_loss_and_drive_error_stop_every_wheel() {
    for fault in [Fault::HeartbeatStop, Fault::AxisError(0x40)] {
        let mut b = Bench::new();
        b.until_driving();
        b.run_ms(10);
        b.drive_ms(100, 8.0, 8.0);
        let t = b.now;
        b.axes[1].inject(fault);
        // Commands keep coming: the bridge must stop anyway.
        b.drive_ms(400, 8.0, 8.0);
        assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::Fault), "{fault:?}");
        let st = b.bridge.status(b.now);
        let want = if fault == Fault::HeartbeatStop { AxisFault::HeartbeatLost } else { AxisFault::DriveError };
        assert_eq!(st.left.fault, want);
        assert!(!b.axes[0].is_closed_loop(), "{fault:?}: the healthy wheel is stopped too");
        let idle_right = b
            .messages_since(t)
            .into_iter()
            .find(|(_, n, m)| *n == 0 && *m == Message::SetAxisState { requested_state: 1 })
            .map(|(at, _, _)| at)
            .expect("right wheel idled");
        let ms = (idle_right - t) / MS;
        let bound = if fault == Fault::HeartbeatStop { 410 } else { 110 };
        assert!(ms <= bound, "{fault:?}: stopped after {ms} ms");
        // Driving does not resume while the fault lasts…
        assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::Fault));
        // …and does once it is gone and fresh commands come: heartbeats back, and a
        // latched drive error cleared by the operator's reset (an e-stop release).
        b.axes[1].clear_fault();
        if let Fault::AxisError(_) = fault {
            b.drive_ms(300, 8.0, 8.0);
            assert_eq!(
                b.bridge.mode(),
                Mode::Stopped(StopReason::Fault),
                "a latched drive error is not cleared by commands"
            );
            let out = b.bridge.handle_estop(false, b.now);
            b.deliver(out);
        }
        b.drive_ms(600, 8.0, 8.0);
        assert_eq!(b.bridge.mode(), Mode::Driving, "{fault:?}: resumed after the fault");
    }
}

/// Bus-off (an error frame of the kernel's) stops every wheel at once; commands move
/// nothing until the controller restarted, and then only fresh ones, once every drive
/// is heard, restart the axes. Warnings and error passive are counted, and stop nothing.
#[test]
fn bus_off_stops_every_wheel_and_only_fresh_commands_after_the_restart_drive_again() {
    use can_bridge::bus::{class, controller};
    use proto::BusState;
    let mut b = Bench::new();
    b.until_driving();
    b.run_ms(10);
    b.drive_ms(100, 8.0, 8.0);
    let (out, _) = b.bridge.handle_bus_error(0, class::CONTROLLER, &[0, controller::TX_PASSIVE], b.now);
    assert!(out.frames.is_empty(), "error passive stops nothing");
    b.deliver(out);
    b.drive_ms(50, 8.0, 8.0);
    assert_eq!(b.bridge.mode(), Mode::Driving);
    let t = b.now;
    let (out, events) = b.bridge.handle_bus_error(0, class::BUS_OFF, &[], b.now);
    assert!(!events.is_empty());
    let status = out.status.expect("a status at once");
    assert_eq!((status.right.fault, status.left.fault), (AxisFault::BusOff, AxisFault::BusOff));
    assert!(!status.driving);
    // The stop goes out at once (if the controller can still send it): both wheels.
    let stopped: Vec<u8> = out
        .frames
        .iter()
        .filter_map(|f| odrive::decode(f).ok())
        .filter(|(_, m)| *m == Message::SetAxisState { requested_state: odrive::AXIS_STATE_IDLE })
        .map(|(n, _)| n)
        .collect();
    assert_eq!(stopped, [b.axes[0].node(), b.axes[1].node()]);
    b.deliver(out);
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::Fault));
    // Commands keep coming (the drives are still heard here): nothing moves.
    b.drive_ms(500, 8.0, 8.0);
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::Fault));
    let moved = b
        .messages_since(t)
        .iter()
        .filter(|(_, _, m)| matches!(m, Message::SetInputVel { vel_turns_s, .. } if *vel_turns_s != 0.0))
        .count();
    assert_eq!(moved, 0, "set-points during bus-off");
    assert!(!b.axes[0].is_closed_loop() && !b.axes[1].is_closed_loop());
    // The restart: the next fresh command starts the axes, and driving resumes.
    let (out, _) = b.bridge.handle_bus_error(0, class::RESTARTED, &[], b.now);
    b.deliver(out);
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::Fault), "a restart alone starts nothing");
    b.drive_ms(600, 8.0, 8.0);
    assert_eq!(b.bridge.mode(), Mode::Driving, "resumed on fresh commands after the restart");
    let bus = b.bridge.bus_status(b.now);
    assert_eq!(
        (bus.state, bus.error_passive, bus.bus_off, bus.restarts, bus.error_frames),
        (BusState::ErrorActive, 1, 1, 1, 3)
    );
    assert_eq!(b.bridge.status(b.now).bus_errors, 3);
}

#[test]
fn estop_stops_at_once_and_release_needs_fresh_commands() {
    let mut b = Bench::new();
    b.until_driving();
    b.run_ms(10);
    b.drive_ms(100, 8.0, 8.0);
    let out = b.bridge.handle_estop(true, b.now);
    let estops = out.frames.iter().filter(|f| matches!(odrive::decode(f), Ok((_, Message::Estop)))).count();
    assert_eq!(estops, 2, "both axes at once");
    for node in [b.axes[0].node(), b.axes[1].node()] {
        let sent: Vec<Message> = out
            .frames
            .iter()
            .filter_map(|f| odrive::decode(f).ok())
            .filter(|(n, _)| *n == node)
            .map(|(_, m)| m)
            .collect();
        let idle = Message::SetAxisState { requested_state: odrive::AXIS_STATE_IDLE };
        let zero = Message::SetInputVel { vel_turns_s: 0.0, torque_ff_nm: 0.0 };
        assert_eq!(sent, [zero, idle, Message::Estop], "node {node}: zero, then idle, then the e-stop");
    }
    b.deliver(out);
    assert!(!b.axes[0].is_closed_loop() && !b.axes[1].is_closed_loop());
    b.drive_ms(200, 8.0, 8.0);
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::EStop), "commands do not override an engaged e-stop");
    assert!(!b.axes[0].is_closed_loop());
    let out = b.bridge.handle_estop(false, b.now);
    b.deliver(out);
    b.drive_ms(400, 8.0, 8.0);
    assert_eq!(b.bridge.mode(), Mode::Driving);
}

#[test]
fn a_start_up_that_faults_is_retried_once_every_drive_is_heard_again_five_times_at_most() {
    let mut b = Bench::new();
    // The left axis is silent from the start: start-up faults before both axes were
    // ever ready.
    b.axes[1].inject(Fault::HeartbeatStop);
    b.run_ms(3100);
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::Fault));
    assert_ne!(b.bridge.status(b.now).left.fault, AxisFault::None);
    assert!(b.states.is_empty(), "no state before both axes were ready");
    // No controller can answer (there is no state): the bridge tries again by itself…
    b.axes[1].clear_fault();
    b.run_ms(1500);
    assert_eq!(b.bridge.mode(), Mode::Driving, "start-up retried");
    assert!(!b.states.is_empty());
    // A drive whose error comes back at every start is tried five times, then left
    // stopped.
    let mut b = Bench::new();
    let mut starts = 0;
    for _ in 0..10_000 {
        b.axes[1].inject(Fault::AxisError(0x40));
        let before = b.sent.len();
        b.run_ms(1);
        starts += b.sent[before..].iter().filter(|(_, f)| odrive::decode(f).unwrap().1 == Message::ClearErrors).count();
    }
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::Fault));
    assert!(b.states.is_empty());
    assert_eq!(starts, 2 * 5, "five retries of both axes' start-up");
}

#[test]
fn every_situation_is_its_own_state() {
    let mut b = Bench::new();
    assert_eq!(b.bridge.state(), State::Starting);
    b.until_driving();
    assert!(matches!(b.bridge.state(), State::Armed { .. }), "ready, no command yet: {:?}", b.bridge.state());
    b.run_ms(10);
    b.drive_ms(50, 5.0, 5.0);
    assert!(matches!(b.bridge.state(), State::Driving { .. }), "{:?}", b.bridge.state());
    b.run_ms(200);
    assert_eq!(b.bridge.state(), State::TimedOut);
    let out = b.bridge.handle_estop(true, b.now);
    b.deliver(out);
    assert_eq!(b.bridge.state(), State::EStopped);
    let out = b.bridge.handle_estop(false, b.now);
    b.deliver(out);
    assert_eq!(b.bridge.state(), State::Released, "released: cleared, nothing started");
    b.run_ms(500);
    assert_eq!(b.bridge.state(), State::Released, "a release starts nothing by itself");
}

#[test]
fn nothing_is_due_before_poll_timeout_and_the_command_timeout_falls_on_it() {
    let mut b = Bench::new();
    b.until_driving();
    b.run_ms(10);
    b.command(CONTROLLER, 5.0, 5.0);
    let State::Driving { last_fresh_ns } = b.bridge.state() else { panic!("{:?}", b.bridge.state()) };
    // Let the status fall due well before the command timeout, so it is not the deadline.
    let out = b.bridge.poll(b.now);
    b.deliver(out);
    let due = b.bridge.poll_timeout(b.now);
    assert!(due > b.now, "something due now: {due} at {}", b.now);
    // bench.toml: command timeout 0.1 s, status every 0.1 s from the poll above.
    assert!(due <= last_fresh_ns + 100 * MS + 1, "{due}");
    // Without inputs, polls before the deadline change nothing; one at it times out.
    let deadline = last_fresh_ns + 100 * MS + 1;
    let mut at = b.bridge.poll_timeout(b.now);
    while at < deadline {
        let out = b.bridge.poll(at);
        assert!(out.frames.is_empty(), "frames before the timeout at {at}: {:?}", out.frames);
        assert!(matches!(b.bridge.state(), State::Driving { .. }));
        let next = b.bridge.poll_timeout(at);
        assert!(next > at, "deadline did not advance from {at}");
        at = next;
    }
    assert_eq!(at, deadline, "the command timeout is a deadline of its own");
    let out = b.bridge.poll(at);
    assert_eq!(b.bridge.state(), State::TimedOut);
    assert!(!out.frames.is_empty(), "the wheels are stopped at the deadline");
}

#[test]
fn with_the_operators_dead_man_nothing_drives_without_its_heartbeat_and_a_lapse_engages_the_estop() {
    let mut b = Bench::with(|c| c.operator_heartbeat_ns = Some(300 * MS));
    b.until_driving();
    b.run_ms(10);
    // No heartbeat yet: every command is dropped, and the axes hold zero.
    b.drive_ms(100, 8.0, 8.0);
    assert_eq!(b.bridge.counters().no_operator, 10);
    assert_eq!(b.bridge.counters().applied, 0);
    assert!(matches!(b.bridge.state(), State::Armed { .. }), "{:?}", b.bridge.state());
    // The operator holds (a heartbeat each 100 ms): the commands drive.
    for _ in 0..5 {
        let out = b.bridge.handle_operator_heartbeat(false, b.now);
        b.deliver(out);
        b.drive_ms(100, 8.0, 8.0);
    }
    assert!(matches!(b.bridge.state(), State::Driving { .. }), "{:?}", b.bridge.state());
    assert!(b.bridge.counters().applied >= 40, "{:?}", b.bridge.counters());
    assert!(b.axes[0].is_closed_loop() && b.axes[1].is_closed_loop());
    // The last heartbeat; commands go on. At 300 ms it is still in time…
    let out = b.bridge.handle_operator_heartbeat(false, b.now);
    b.deliver(out);
    b.drive_ms(300, 8.0, 8.0);
    assert!(matches!(b.bridge.state(), State::Driving { .. }), "{:?}", b.bridge.state());
    // …and past it the e-stop is engaged, however fresh the commands.
    b.drive_ms(10, 8.0, 8.0);
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::EStop));
    assert_eq!(b.bridge.counters().operator_lapses, 1);
    assert!(!b.axes[0].is_closed_loop() && !b.axes[1].is_closed_loop());
    // Latched: the heartbeat back does not release it; the operator's release does.
    for _ in 0..3 {
        let out = b.bridge.handle_operator_heartbeat(false, b.now);
        b.deliver(out);
        b.drive_ms(100, 8.0, 8.0);
    }
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::EStop));
    let out = b.bridge.handle_estop(false, b.now);
    b.deliver(out);
    for _ in 0..4 {
        let out = b.bridge.handle_operator_heartbeat(false, b.now);
        b.deliver(out);
        b.drive_ms(100, 8.0, 8.0);
    }
    assert!(matches!(b.bridge.state(), State::Driving { .. }), "{:?}", b.bridge.state());
    // A heartbeat that says engaged is the operator's e-stop.
    let out = b.bridge.handle_operator_heartbeat(true, b.now);
    b.deliver(out);
    assert_eq!(b.bridge.mode(), Mode::Stopped(StopReason::EStop));
}

#[test]
fn without_a_dead_man_configured_no_heartbeat_is_needed() {
    let mut b = Bench::new();
    assert_eq!(b.bridge.counters().no_operator, 0);
    b.until_driving();
    b.run_ms(10);
    b.drive_ms(2000, 8.0, 8.0);
    assert!(matches!(b.bridge.state(), State::Driving { .. }), "{:?}", b.bridge.state());
    assert_eq!((b.bridge.counters().no_operator, b.bridge.counters().operator_lapses), (0, 0));
}
