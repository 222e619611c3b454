#!/usr/bin/env python3
"""A controller written only from proto/WIRE.md and the environment `rig` gives a
controller program (docs/src/controller.md): no SDK, no rig_wire, only
eclipse-zenoh and the standard library. The law is Kanayama's (docs/src/model.md), on
the closed form of a circle reference (model (4) with constant v, omega).

    rig sim --controller-cmd 'python3 tests/controllers/minimal.py [MODE [N]]'

MODE makes it misbehave, for the rig's tests (after N answered states, default 100):
    track       answer every state (the default)
    zero        command zero wheel speeds (bounded, never tracks)
    stop        stop answering
    crash       exit with status 3
    wrong-seq   answer with a state_seq that is no state's
    nan         command NaN wheel speeds
    huge        command 1e6 rad/s
    foreign     also put on keys that are not the controller's (a state, a stop)
    silent      never declare the liveliness token (and answer nothing)
    deaf        ignore SIGTERM and the end of the run: run on until killed
    preanswer   before the run, send a zero command for each of the first 20000 states
                (before they exist: the plant ignores them), then answer every state,
                with 1500 rad/s on both wheels after N
"""

import math
import os
import signal
import struct
import sys
import threading
import time
import tomllib

import zenoh

MAJOR = 3
ROLES = ["Controller", "PlantSim", "CanBridge", "Rig", "Tool", "Teleop"]
CLOCKS = ["Sim", "Monotonic"]
PHASES = ["Running", "Finished", "Failed", "Stopped"]


def varint(v):
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


class Reader:
    def __init__(self, data):
        self.d, self.i = data, 0

    def varint(self):
        v, shift = 0, 0
        while True:
            b = self.d[self.i]
            self.i += 1
            v |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                return v

    def f64(self):
        (v,) = struct.unpack_from("<d", self.d, self.i)
        self.i += 8
        return v

    def header(self):
        return {"seq": self.varint(), "stamp_ns": self.varint(), "clock": self.varint(),
                "role": self.varint(), "instance": self.varint()}


def header_bytes(seq, stamp_ns, clock, role, instance):
    return varint(seq) + varint(stamp_ns) + varint(clock) + varint(role) + varint(instance)


def main():
    mode = sys.argv[1] if len(sys.argv) > 1 else "track"
    after = int(sys.argv[2]) if len(sys.argv) > 2 else 100
    robot = os.environ["RIG_ROBOT"]
    lockstep = os.environ["RIG_LOCKSTEP"] == "1"
    period_ns = round(float(os.environ["RIG_CONTROL_PERIOD_S"]) * 1e9)
    with open(os.environ["RIG_SCENARIO"], "rb") as f:
        sc = tomllib.load(f)
    ref, k, d = sc["reference"], sc["controller"]["kanayama"], float(sc["controller"]["p_offset_m"])
    assert ref["profile"] == "circle", "this minimal controller knows the circle only"
    v_r, w_r = float(ref["v_m_s"]), float(ref["omega_rad_s"])
    x0, y0, th0 = (float(ref["start"][c]) for c in ("x_m", "y_m", "theta_rad"))
    # The axle midpoint M = P + d (cos, sin) moves on a circle of radius v/omega.
    mx0, my0 = x0 + d * math.cos(th0), y0 + d * math.sin(th0)
    cx, cy = mx0 - v_r / w_r * math.sin(th0), my0 + v_r / w_r * math.cos(th0)

    def reference(t):
        th = th0 + w_r * t
        mx, my = cx + v_r / w_r * math.sin(th), cy - v_r / w_r * math.cos(th)
        return mx - d * math.cos(th), my - d * math.sin(th), th

    b1 = 1.0 / float(k["nominal_wheel_radius_m"])
    b2 = float(k["nominal_half_track_m"]) / float(k["nominal_wheel_radius_m"])
    done = threading.Event()
    signal.signal(signal.SIGTERM, signal.SIG_IGN if mode == "deaf" else (lambda *_: done.set()))
    key = lambda topic: f"rig/v3/{robot}/{topic}"  # noqa: E731
    enc = lambda m: zenoh.Encoding("application/octet-stream;rig.v3." + m)  # noqa: E731
    conf = zenoh.Config.from_file(os.environ["RIG_ZENOH_CONFIG"])
    st = {"seq": 0, "answered": 0, "first": None, "last_seq": None, "last": None}
    with zenoh.open(conf) as session:
        cmd_pub = session.declare_publisher(key("cmd/wheels"), encoding=enc("WheelCommand"))

        def on_state(sample):
            if mode == "silent":
                return
            data = sample.payload.to_bytes()
            if not data or data[0] != MAJOR:
                return
            r = Reader(data[1:])
            h = r.header()
            if ROLES[h["role"]] not in ("PlantSim", "CanBridge"):
                return  # not a plant's state (e.g. this controller's own forgery below)
            x, y, th = r.f64(), r.f64(), r.f64()
            if st["last_seq"] is not None and h["seq"] == st["last_seq"]:
                cmd_pub.put(st["last"])  # the same state again: the same answer
                return
            if st["last_seq"] is not None and h["seq"] < st["last_seq"]:
                return
            misbehaving = st["answered"] >= after
            if misbehaving and mode == "stop":
                return
            if misbehaving and mode == "crash":
                os._exit(3)
            if st["first"] is None:
                st["first"] = (h["stamp_ns"], h["seq"])
            if CLOCKS[h["clock"]] == "Sim":
                t_ns = h["stamp_ns"]
            elif lockstep:
                t_ns = (h["seq"] - st["first"][1]) * period_ns
            else:
                t_ns = h["stamp_ns"] - st["first"][0]
            xr, yr, thr = reference(t_ns / 1e9)
            s, c = math.sin(th), math.cos(th)
            x_e, y_e = c * (xr - x) + s * (yr - y), -s * (xr - x) + c * (yr - y)
            th_e = math.atan2(math.sin(thr - th), math.cos(thr - th))
            v = v_r * math.cos(th_e) + float(k["k_x_per_s"]) * x_e
            w = w_r + v_r * (float(k["k_y_per_m2"]) * y_e + float(k["k_theta_per_m"]) * math.sin(th_e))
            right, left = b1 * v + b2 * w, b1 * v - b2 * w
            if mode == "zero":
                right, left = 0.0, 0.0
            elif misbehaving and mode == "nan":
                right, left = math.nan, math.nan
            elif misbehaving and mode == "huge":
                right, left = 1e6, -1e6
            elif misbehaving and mode == "preanswer":
                right, left = 1500.0, 1500.0
            answers = h["seq"] + 1000 if misbehaving and mode == "wrong-seq" else h["seq"]
            stamp = h["stamp_ns"] if CLOCKS[h["clock"]] == "Sim" else time.monotonic_ns()
            payload = (bytes([MAJOR]) + header_bytes(st["seq"], stamp, h["clock"], 0, os.getpid())
                       + varint(answers) + struct.pack("<dd", right, left))
            st["seq"] += 1
            cmd_pub.put(payload)
            st["last_seq"], st["last"] = h["seq"], payload
            st["answered"] += 1
            if misbehaving and mode == "foreign":
                # Neither key is the controller's: the rig's access control drops both.
                forged_state = (bytes([MAJOR]) + header_bytes(h["seq"] + 1, stamp, h["clock"], 4, 0)
                                + struct.pack("<ddddd", 50.0, 50.0, 0.0, 0.0, 0.0))
                session.put(key("state"), forged_state, encoding=enc("RobotState"))
                stop = bytes([MAJOR]) + header_bytes(st["seq"], stamp, h["clock"], 3, 0) + varint(1)
                session.put(key("sim/control"), stop, encoding=enc("SimControl"))

        def on_status(sample):
            data = sample.payload.to_bytes()
            if not data or data[0] != MAJOR:
                return
            r = Reader(data[1:])
            h = r.header()
            if ROLES[h["role"]] == "PlantSim" and PHASES[r.varint()] != "Running" and mode != "deaf":
                done.set()

        if mode == "preanswer":
            for seq in range(20000):
                zero = (bytes([MAJOR]) + header_bytes(st["seq"], 0, 0, 0, os.getpid())
                        + varint(seq) + struct.pack("<dd", 0.0, 0.0))
                st["seq"] += 1
                cmd_pub.put(zero)
        subs = [session.declare_subscriber(key("state"), on_state),
                session.declare_subscriber(key("sim/status"), on_status)]
        token = None if mode == "silent" else session.liveliness().declare_token(key("alive/controller"))
        while not done.wait(0.1):
            pass
        del subs, token
    print(f"minimal controller: answered {st['answered']} states ({mode})", file=sys.stderr)


if __name__ == "__main__":
    main()
