//! Golden byte vectors pin the wire format of every message. The expected bytes are
//! written out here from the postcard wire spec (varint integers, little-endian f64,
//! enum variants as varint index), independently of the serde derive under test.
//! Each message's golden payload is also kept in tests/golden/<Message>.json (bytes
//! and values), which python/test_rig_wire.py decodes and re-encodes: a reader in
//! another language is held to the same bytes. `RIG_BLESS_WIRE=1` rewrites those files
//! from the hand-built bytes here after a deliberate protocol change.

use proptest::prelude::*;
use proto::*;

/// LEB128 varint, as postcard writes every integer wider than a byte.
fn varint(mut v: u64) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let byte = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(byte);
            return out;
        }
        out.push(byte | 0x80);
    }
}

fn f64le(v: f64) -> Vec<u8> {
    v.to_le_bytes().to_vec()
}

const SENDER: SenderId = SenderId { role: Role::PlantSim, instance: 300 };

fn header() -> Header {
    Header { seq: 129, stamp_ns: 1_000_000, clock: ClockKind::Sim, sender: SENDER }
}

/// Header bytes: seq 129 → 0x81 0x01; 1 000 000 ns → 0xC0 0x84 0x3D; Sim = variant 0;
/// PlantSim = variant 1; instance 300 → 0xAC 0x02.
const HEADER_BYTES: [u8; 9] = [0x81, 0x01, 0xC0, 0x84, 0x3D, 0x00, 0x01, 0xAC, 0x02];

fn expect<M: Message + PartialEq + std::fmt::Debug>(msg: &M, body: &[Vec<u8>]) {
    let mut expected = vec![PROTOCOL_MAJOR];
    expected.extend_from_slice(&HEADER_BYTES);
    for part in body {
        expected.extend_from_slice(part);
    }
    assert_eq!(encode(msg), expected, "{} wire bytes changed", M::NAME);
    assert_eq!(&decode::<M>(&expected).unwrap(), msg);
    check_golden_file(M::NAME, serde_json::to_value(msg).unwrap(), &expected);
}

fn golden_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// tests/golden/<name>.json holds these bytes and the message's values.
fn check_golden_file(name: &str, value: serde_json::Value, bytes: &[u8]) {
    let path = golden_dir().join(format!("{name}.json"));
    let want = serde_json::json!({ "message": name, "hex": hex(bytes), "value": value });
    if std::env::var_os("RIG_BLESS_WIRE").is_some() {
        std::fs::create_dir_all(golden_dir()).unwrap();
        std::fs::write(&path, serde_json::to_string_pretty(&want).unwrap() + "\n").unwrap();
        return;
    }
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let have: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(have, want, "{} differs from the golden payload built here", path.display());
}

#[test]
fn the_golden_files_are_one_per_message_type() {
    let mut files: Vec<String> = std::fs::read_dir(golden_dir())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    let mut want: Vec<String> = Topic::ALL.iter().map(|t| format!("{}.json", t.message_name())).collect();
    want.sort();
    want.dedup();
    assert_eq!(files, want);
}

#[test]
fn header_varints_match_hand_encoding() {
    assert_eq!(varint(129), vec![0x81, 0x01]);
    assert_eq!(varint(1_000_000), vec![0xC0, 0x84, 0x3D]);
    assert_eq!(varint(300), vec![0xAC, 0x02]);
}

#[test]
fn wheel_command_golden() {
    let msg =
        WheelCommand { header: header(), state_seq: 7, wheels: WheelSpeeds { right_rad_s: 1.5, left_rad_s: -2.25 } };
    expect(&msg, &[varint(7), f64le(1.5), f64le(-2.25)]);
    // And the literal bytes once, for a reader of the spec.
    let bytes = encode(&msg);
    assert_eq!(&bytes[10..11], &[0x07]);
    assert_eq!(&bytes[11..19], &[0, 0, 0, 0, 0, 0, 0xF8, 0x3F]);
}

#[test]
fn robot_state_golden() {
    let msg = RobotState {
        header: header(),
        pose: Pose { x_m: 2.0, y_m: -1.0, theta_rad: 0.5 },
        wheels: WheelSpeeds { right_rad_s: 3.0, left_rad_s: 4.0 },
    };
    expect(&msg, &[f64le(2.0), f64le(-1.0), f64le(0.5), f64le(3.0), f64le(4.0)]);
}

#[test]
fn reference_golden() {
    let msg = Reference {
        header: header(),
        state_seq: 200,
        t_s: 0.25,
        pose: Pose { x_m: 1.0, y_m: 2.0, theta_rad: 3.0 },
        v_m_s: 2.0,
        omega_rad_s: 1.0,
        v_dot_m_s2: 0.0,
    };
    expect(&msg, &[varint(200), f64le(0.25), f64le(1.0), f64le(2.0), f64le(3.0), f64le(2.0), f64le(1.0), f64le(0.0)]);
}

#[test]
fn controller_telemetry_golden() {
    let msg = ControllerTelemetry {
        header: header(),
        state_seq: 1,
        kind: ControllerKind::Fuzzy,
        t_s: 0.001,
        x_e_m: 1.0,
        y_e_m: 0.0,
        theta_e_rad: -0.0,
        s1: 1.0,
        s2: 0.0,
        k11: 25.0,
        k12: 25.0,
        k21: 8.0,
        k22: 8.0,
        beta1_hat: 0.0,
        beta2_hat: 0.0,
        v_m_s: 50.0,
        omega_rad_s: 1.0,
        wheels: WheelSpeeds { right_rad_s: 0.0, left_rad_s: 0.0 },
        guards: guard::PROJECTION_ACTIVE | guard::DENOMINATOR_CLAMPED,
        horizon_s: 0.02,
        predicted_pose: Pose { x_m: 2.5, y_m: -1.0, theta_rad: 0.25 },
        limits_on: true,
        limit_factor: 0.5,
        unlimited: WheelSpeeds { right_rad_s: 60.0, left_rad_s: -30.0 },
    };
    let floats = [0.001, 1.0, 0.0, -0.0, 1.0, 0.0, 25.0, 25.0, 8.0, 8.0, 0.0, 0.0, 50.0, 1.0, 0.0, 0.0];
    let mut body = vec![varint(1), varint(1)]; // state_seq, Fuzzy = variant 1
    body.extend(floats.iter().map(|&v| f64le(v)));
    body.push(vec![0b11]); // u8 is one raw byte
    body.extend([0.02, 2.5, -1.0, 0.25].iter().map(|&v| f64le(v))); // horizon, predicted pose
    body.push(vec![1]); // a bool is one byte, 0 or 1
    body.extend([0.5, 60.0, -30.0].iter().map(|&v| f64le(v))); // limit factor, unlimited wheels
    expect(&msg, &body);
}

#[test]
fn sim_status_golden() {
    let msg = SimStatus {
        header: header(),
        phase: SimPhase::Finished,
        steps_done: 5000,
        steps_total: 5000,
        late_commands: 0,
        missing_commands: 2,
        rejected_commands: 1,
        malformed_messages: 3,
        latency: LatencySummary { samples: 5000, p50_ns: 150_000, p90_ns: 200_000, p99_ns: 300_000, max_ns: 1 },
    };
    let body = [1, 5000, 5000, 0, 2, 1, 3, 5000, 150_000, 200_000, 300_000, 1].map(varint);
    expect(&msg, &body);
}

#[test]
fn sim_control_golden() {
    let msg = SimControl { header: header(), command: RunCommand::Stop };
    expect(&msg, &[varint(1)]);
}

#[test]
fn estop_golden() {
    expect(&EStop { header: header(), engaged: true }, &[vec![1]]);
}

#[test]
fn drive_status_golden() {
    let axis = |node_id| AxisStatus {
        node_id,
        phase: AxisPhase::Fault,
        fault: AxisFault::HeartbeatLost,
        axis_error: 0x800,
        drive_state: 8,
        heartbeat_age_ns: 300_000_000,
        wheel_speed_rad_s: -1.0,
    };
    let msg = DriveStatus {
        header: header(),
        right: axis(0),
        left: axis(1),
        driving: false,
        estop_engaged: true,
        commands_applied: 5,
        commands_stale: 1,
        commands_non_finite: 2,
        commands_foreign: 3,
        command_timeouts: 4,
        bus_errors: 6,
        malformed_frames: 7,
    };
    // AxisPhase::Fault = 4, AxisFault::HeartbeatLost = 1, 0x800 → 0x80 0x10,
    // 300 000 000 → 0x80 0xC6 0x86 0x8F 0x01.
    let axis_bytes = |node: u8| [vec![node, 4, 1, 0x80, 0x10, 8, 0x80, 0xC6, 0x86, 0x8F, 0x01], f64le(-1.0)].concat();
    assert_eq!(varint(300_000_000), vec![0x80, 0xC6, 0x86, 0x8F, 0x01]);
    expect(&msg, &[axis_bytes(0), axis_bytes(1), vec![0, 1, 5, 1, 2, 3, 4, 6, 7]]);
}

#[test]
fn bus_status_golden() {
    let msg = BusStatus {
        header: header(),
        state: BusState::ErrorPassive,
        error_frames: 300,
        error_warnings: 2,
        error_passive: 1,
        bus_off: 0,
        restarts: 0,
        tx_failures: 5,
        tx_timeouts: 0,
        overflows: 1,
        tx_error_counter: 128,
        rx_error_counter: 7,
    };
    // ErrorPassive = variant 2; 300 → 0xAC 0x02; the error counters are raw bytes.
    let counts = [300, 2, 1, 0, 0, 5, 0, 1].map(varint);
    expect(&msg, &[vec![vec![2]], counts.to_vec(), vec![vec![128, 7]]].concat());
}

#[test]
fn wrong_version_is_reported_not_decoded() {
    let mut bytes = encode(&WheelCommand { header: header(), state_seq: 0, wheels: WheelSpeeds::default() });
    bytes[0] = 1;
    assert_eq!(decode::<WheelCommand>(&bytes), Err(DecodeError::VersionMismatch { got: 1 }));
    assert_eq!(decode::<WheelCommand>(&[]), Err(DecodeError::Empty));
}

#[test]
fn truncated_and_padded_payloads_are_errors() {
    let bytes = encode(&RobotState { header: header(), pose: Pose::default(), wheels: WheelSpeeds::default() });
    for cut in 1..bytes.len() {
        assert!(matches!(decode::<RobotState>(&bytes[..cut]), Err(DecodeError::Malformed { .. })), "cut {cut}");
    }
    let mut padded = bytes.clone();
    padded.push(0);
    assert_eq!(decode::<RobotState>(&padded), Err(DecodeError::TrailingBytes { message: "RobotState", count: 1 }));
}

fn arb_header() -> impl Strategy<Value = Header> {
    (any::<u64>(), any::<u64>(), any::<bool>(), 0u8..6, any::<u32>()).prop_map(
        |(seq, stamp_ns, sim, role, instance)| {
            let roles = [Role::Controller, Role::PlantSim, Role::CanBridge, Role::Rig, Role::Tool, Role::Teleop];
            let role = roles[role as usize];
            Header {
                seq,
                stamp_ns,
                clock: if sim { ClockKind::Sim } else { ClockKind::Monotonic },
                sender: SenderId { role, instance },
            }
        },
    )
}

proptest! {
    #[test]
    fn random_bytes_never_panic_any_decoder(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let mut with_version = bytes.clone();
        with_version.insert(0, PROTOCOL_MAJOR);
        for b in [&bytes, &with_version] {
            let _ = decode::<WheelCommand>(b);
            let _ = decode::<RobotState>(b);
            let _ = decode::<Reference>(b);
            let _ = decode::<ControllerTelemetry>(b);
            let _ = decode::<SimStatus>(b);
            let _ = decode::<SimControl>(b);
            let _ = decode::<DriveStatus>(b);
            let _ = decode::<EStop>(b);
            let _ = decode::<LoopDelay>(b);
            let _ = decode::<BusStatus>(b);
        }
    }

    #[test]
    fn commands_and_states_round_trip(
        h in arb_header(),
        seq in any::<u64>(),
        a in any::<f64>(),
        b in any::<f64>(),
        c in any::<f64>(),
    ) {
        let cmd = WheelCommand { header: h, state_seq: seq, wheels: WheelSpeeds { right_rad_s: a, left_rad_s: b } };
        let back = decode::<WheelCommand>(&encode(&cmd)).unwrap();
        prop_assert_eq!(encode(&back), encode(&cmd)); // bytes, so NaN payloads compare too
        let st = RobotState { header: h, pose: Pose { x_m: a, y_m: b, theta_rad: c }, wheels: WheelSpeeds::default() };
        let back = decode::<RobotState>(&encode(&st)).unwrap();
        prop_assert_eq!(encode(&back), encode(&st));
    }
}

#[test]
fn loop_delay_golden() {
    let mut counts = vec![0u64; delay::BINS];
    (counts[3], counts[200]) = (2, 300);
    let window = LatencySummary { samples: 302, p50_ns: 150_000, p90_ns: 2, p99_ns: 3, max_ns: 4 };
    let histogram = DelayHistogram { counts: counts.clone() };
    let msg = LoopDelay { header: header(), samples: 302, latest_ns: 1_000, window, max_ns: 5, histogram };
    let mut body = [302, 1_000, 302, 150_000, 2, 3, 4, 5].map(varint).to_vec();
    body.push(varint(delay::BINS as u64)); // the histogram's length, then its counts
    body.extend(counts.iter().map(|&c| varint(c)));
    expect(&msg, &body);
}
