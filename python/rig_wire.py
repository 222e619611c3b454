"""Decoder and encoder of the rig's wire format (proto/WIRE.md), in plain Python.

A payload is the protocol major version byte, then the message in postcard. Messages
are dicts shaped like the Rust types: nested structs are dicts, enums their variant
names, floats Python floats, integers ints.

    import rig_wire
    msg = rig_wire.decode("RobotState", payload)
    msg["pose"]["x_m"]
    payload = rig_wire.encode("WheelCommand", cmd)
    name, msg = rig_wire.decode_sample(str(sample.encoding), payload)

Everything malformed raises WireError (a ValueError); nothing else is raised for bad
bytes. No dependency beyond the standard library.
"""

import struct

PROTOCOL_MAJOR = 3
ENCODING_MIME = "application/octet-stream"

# Unit-only enums: variant names in index order (WIRE.md, "Enums").
ENUMS = {
    "ClockKind": ["Sim", "Monotonic"],
    "Role": ["Controller", "PlantSim", "CanBridge", "Rig", "Tool", "Teleop"],
    "ControllerKind": ["Conventional", "Fuzzy", "Kanayama"],
    "SimPhase": ["Running", "Finished", "Failed", "Stopped"],
    "RunCommand": ["Start", "Stop"],
    "AxisPhase": ["Offline", "Starting", "Ready", "Idle", "Fault"],
    "AxisFault": ["None", "HeartbeatLost", "DriveError", "LeftClosedLoop", "StartupTimeout", "BusOff"],
    "BusState": ["ErrorActive", "ErrorWarning", "ErrorPassive", "BusOff"],
}

# Structs: (field, type) in wire order. A type is a primitive (u8, u32, u64, f64,
# bool), an enum or struct name, or "Vec<T>".
STRUCTS = {
    "SenderId": [("role", "Role"), ("instance", "u32")],
    "Header": [("seq", "u64"), ("stamp_ns", "u64"), ("clock", "ClockKind"), ("sender", "SenderId")],
    "Pose": [("x_m", "f64"), ("y_m", "f64"), ("theta_rad", "f64")],
    "WheelSpeeds": [("right_rad_s", "f64"), ("left_rad_s", "f64")],
    "LatencySummary": [
        ("samples", "u64"),
        ("p50_ns", "u64"),
        ("p90_ns", "u64"),
        ("p99_ns", "u64"),
        ("max_ns", "u64"),
    ],
    "DelayHistogram": [("counts", "Vec<u64>")],
    "AxisStatus": [
        ("node_id", "u8"),
        ("phase", "AxisPhase"),
        ("fault", "AxisFault"),
        ("axis_error", "u32"),
        ("drive_state", "u8"),
        ("heartbeat_age_ns", "u64"),
        ("wheel_speed_rad_s", "f64"),
    ],
    # Messages.
    "RobotState": [("header", "Header"), ("pose", "Pose"), ("wheels", "WheelSpeeds")],
    "WheelCommand": [("header", "Header"), ("state_seq", "u64"), ("wheels", "WheelSpeeds")],
    "Reference": [
        ("header", "Header"),
        ("state_seq", "u64"),
        ("t_s", "f64"),
        ("pose", "Pose"),
        ("v_m_s", "f64"),
        ("omega_rad_s", "f64"),
        ("v_dot_m_s2", "f64"),
    ],
    "ControllerTelemetry": [
        ("header", "Header"),
        ("state_seq", "u64"),
        ("kind", "ControllerKind"),
        ("t_s", "f64"),
        ("x_e_m", "f64"),
        ("y_e_m", "f64"),
        ("theta_e_rad", "f64"),
        ("s1", "f64"),
        ("s2", "f64"),
        ("k11", "f64"),
        ("k12", "f64"),
        ("k21", "f64"),
        ("k22", "f64"),
        ("beta1_hat", "f64"),
        ("beta2_hat", "f64"),
        ("v_m_s", "f64"),
        ("omega_rad_s", "f64"),
        ("wheels", "WheelSpeeds"),
        ("guards", "u8"),
        ("horizon_s", "f64"),
        ("predicted_pose", "Pose"),
        ("limits_on", "bool"),
        ("limit_factor", "f64"),
        ("unlimited", "WheelSpeeds"),
    ],
    "SimStatus": [
        ("header", "Header"),
        ("phase", "SimPhase"),
        ("steps_done", "u64"),
        ("steps_total", "u64"),
        ("late_commands", "u64"),
        ("missing_commands", "u64"),
        ("rejected_commands", "u64"),
        ("malformed_messages", "u64"),
        ("latency", "LatencySummary"),
    ],
    "SimControl": [("header", "Header"), ("command", "RunCommand")],
    "DriveStatus": [
        ("header", "Header"),
        ("right", "AxisStatus"),
        ("left", "AxisStatus"),
        ("driving", "bool"),
        ("estop_engaged", "bool"),
        ("commands_applied", "u64"),
        ("commands_stale", "u64"),
        ("commands_non_finite", "u64"),
        ("commands_foreign", "u64"),
        ("command_timeouts", "u64"),
        ("bus_errors", "u64"),
        ("malformed_frames", "u64"),
    ],
    "EStop": [("header", "Header"), ("engaged", "bool")],
    "LoopDelay": [
        ("header", "Header"),
        ("samples", "u64"),
        ("latest_ns", "u64"),
        ("window", "LatencySummary"),
        ("max_ns", "u64"),
        ("histogram", "DelayHistogram"),
    ],
    "BusStatus": [
        ("header", "Header"),
        ("state", "BusState"),
        ("error_frames", "u64"),
        ("error_warnings", "u64"),
        ("error_passive", "u64"),
        ("bus_off", "u64"),
        ("restarts", "u64"),
        ("tx_failures", "u64"),
        ("tx_timeouts", "u64"),
        ("overflows", "u64"),
        ("tx_error_counter", "u8"),
        ("rx_error_counter", "u8"),
    ],
}

# Topic path (after rig/v3/<robot>/) -> message carried there (WIRE.md, "Keys").
TOPICS = {
    "state": "RobotState",
    "cmd/wheels": "WheelCommand",
    "reference": "Reference",
    "telemetry/controller": "ControllerTelemetry",
    "sim/status": "SimStatus",
    "sim/control": "SimControl",
    "drive/status": "DriveStatus",
    "estop": "EStop",
    "loop_delay": "LoopDelay",
    "drive/bus": "BusStatus",
    "cmd/teleop": "WheelCommand",
    "estop/release": "EStop",
    "estop/heartbeat": "EStop",
}
MESSAGES = list(dict.fromkeys(TOPICS.values()))

_VARINT_BITS = {"u32": 32, "u64": 64}


class WireError(ValueError):
    """Bytes that are not a valid payload of the message asked for."""


def encoding(message):
    """The Zenoh encoding a publication of `message` carries."""
    return f"{ENCODING_MIME};rig.v{PROTOCOL_MAJOR}.{message}"


def key(robot, topic):
    """The key of `topic` (a TOPICS path) for `robot`."""
    return f"rig/v{PROTOCOL_MAJOR}/{robot}/{topic}"


def message_of_key(k):
    """The message carried on key `k`, or None if it is no data key of this version."""
    parts = k.split("/", 3)
    if len(parts) != 4 or parts[0] != "rig" or parts[1] != f"v{PROTOCOL_MAJOR}":
        return None
    return TOPICS.get(parts[3])


def message_of_encoding(enc):
    """The message an encoding string (`application/octet-stream;rig.v3.X`) names, or None."""
    mime, _, schema = str(enc).partition(";")
    prefix = f"rig.v{PROTOCOL_MAJOR}."
    if mime != ENCODING_MIME or not schema.startswith(prefix):
        return None
    name = schema[len(prefix):]
    return name if name in STRUCTS and name in MESSAGES else None


class _Reader:
    def __init__(self, data, message):
        self.data = memoryview(bytes(data))
        self.pos = 0
        self.message = message

    def fail(self, what):
        raise WireError(f"malformed {self.message} payload at byte {self.pos}: {what}")

    def take(self, n):
        if self.pos + n > len(self.data):
            self.fail(f"needs {n} more bytes, {len(self.data) - self.pos} left")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def varint(self, bits):
        value, shift = 0, 0
        max_bytes = (bits + 6) // 7
        for i in range(max_bytes):
            (byte,) = self.take(1)
            value |= (byte & 0x7F) << shift
            if byte & 0x80 == 0:
                if value >> bits:
                    self.fail(f"varint overflows u{bits}")
                return value
            shift += 7
        self.fail(f"varint longer than {max_bytes} bytes")

    def value(self, ty):
        if ty in _VARINT_BITS:
            return self.varint(_VARINT_BITS[ty])
        if ty == "u8":
            return self.take(1)[0]
        if ty == "f64":
            return struct.unpack("<d", self.take(8))[0]
        if ty == "bool":
            b = self.take(1)[0]
            if b > 1:
                self.fail(f"bool byte {b}")
            return b == 1
        if ty.startswith("Vec<"):
            n = self.varint(64)
            if n > len(self.data) - self.pos:
                self.fail(f"{n} elements cannot fit in {len(self.data) - self.pos} bytes")
            return [self.value(ty[4:-1]) for _ in range(n)]
        if ty in ENUMS:
            i = self.varint(32)
            if i >= len(ENUMS[ty]):
                self.fail(f"{ty} has no variant {i}")
            return ENUMS[ty][i]
        return {name: self.value(t) for name, t in STRUCTS[ty]}


def decode(message, data):
    """Decodes a payload (version byte + postcard) of `message` into a dict."""
    if message not in MESSAGES:
        raise KeyError(f"unknown message {message!r}")
    if len(data) == 0:
        raise WireError("empty payload")
    if data[0] != PROTOCOL_MAJOR:
        raise WireError(f"payload speaks protocol v{data[0]}, this reader speaks v{PROTOCOL_MAJOR}")
    r = _Reader(data[1:], message)
    out = r.value(message)
    if r.pos != len(r.data):
        raise WireError(f"{len(r.data) - r.pos} trailing bytes after a {message} payload")
    return out


def decode_sample(enc, data, key_expr=None):
    """(message name, dict) of a Zenoh sample, chosen by its encoding (or its key)."""
    name = message_of_encoding(enc) or (message_of_key(key_expr) if key_expr else None)
    if name is None:
        raise WireError(f"neither encoding {enc!r} nor key {key_expr!r} names a rig v{PROTOCOL_MAJOR} message")
    return name, decode(name, data)


def _varint(v, bits):
    if not isinstance(v, int) or isinstance(v, bool) or v < 0 or v >> bits:
        raise WireError(f"{v!r} is not a u{bits}")
    out = bytearray()
    while True:
        byte = v & 0x7F
        v >>= 7
        if v == 0:
            out.append(byte)
            return bytes(out)
        out.append(byte | 0x80)


def _encode(ty, v, out):
    if ty in _VARINT_BITS:
        out += _varint(v, _VARINT_BITS[ty])
    elif ty == "u8":
        if not isinstance(v, int) or not 0 <= v <= 255:
            raise WireError(f"{v!r} is not a u8")
        out.append(v)
    elif ty == "f64":
        out += struct.pack("<d", float(v))
    elif ty == "bool":
        if not isinstance(v, bool):
            raise WireError(f"{v!r} is not a bool")
        out.append(1 if v else 0)
    elif ty.startswith("Vec<"):
        out += _varint(len(v), 64)
        for e in v:
            _encode(ty[4:-1], e, out)
    elif ty in ENUMS:
        if v not in ENUMS[ty]:
            raise WireError(f"{v!r} is no {ty} (one of {ENUMS[ty]})")
        out += _varint(ENUMS[ty].index(v), 32)
    else:
        fields = STRUCTS[ty]
        missing = [name for name, _ in fields if name not in v]
        extra = sorted(set(v) - {name for name, _ in fields})
        if missing or extra:
            raise WireError(f"{ty}: missing fields {missing}, unknown fields {extra}")
        for name, t in fields:
            _encode(t, v[name], out)


def encode(message, value):
    """Encodes a dict shaped like `message` into a payload (version byte + postcard)."""
    if message not in MESSAGES:
        raise KeyError(f"unknown message {message!r}")
    out = bytearray([PROTOCOL_MAJOR])
    _encode(message, value, out)
    return bytes(out)


def flat_fields(message):
    """[(dotted field, type)] in wire order, as WIRE.md's layout tables list them."""
    out = []

    def walk(prefix, ty):
        if ty in STRUCTS:
            for name, t in STRUCTS[ty]:
                walk(f"{prefix}.{name}" if prefix else name, t)
        else:
            out.append((prefix, ty))

    walk("", message)
    return out
