#!/usr/bin/env python3
"""A plant written only from proto/WIRE.md ("A plant of your own") and the environment
`rig` gives a plant program: no SDK, no rig_wire, only eclipse-zenoh and the standard
library. The model is the kinematic differential drive of docs/src/model.md, eq. (2),
integrated with classical RK4 while each command is held for the step, in the same
order of operations as plant-sim's (so with the scenario's lag, limits, delay and noise
off, as in the paper scenario, its states are plant-sim's bit for bit).

    rig sim --controller fuzzy --plant-cmd 'python3 tests/plants/minimal_plant.py [MODE [N]]'

MODE makes it misbehave, for the rig's tests (after N steps, default 100):
    track       run the scenario (the default)
    silent      never declare the liveliness token (and publish nothing)
    stop        stop publishing states
    crash       exit with status 3
    nan         publish NaN poses
    deaf        ignore SIGTERM and the end of the run: run on until killed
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
ROLE_CONTROLLER, ROLE_PLANT_SIM, ROLE_RIG = 0, 1, 3
CLOCK_SIM, CLOCK_MONOTONIC = 0, 1
RUNNING, FINISHED, FAILED, STOPPED = 0, 1, 2, 3
START, STOP = 0, 1
# A state not answered within this is put again, the same bytes (a lost sample).
RETRANSMIT_S = 0.2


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


class Unicycle:
    """Model (2) at point P, RK4 with the command held (plant-sim's Plant::step)."""

    def __init__(self, plant):
        self.r, self.big_r, self.d = (float(plant[k]) for k in ("wheel_radius_m", "half_track_m", "p_offset_m"))
        s = plant["start"]
        self.pose = [float(s["x_m"]), float(s["y_m"]), float(s["theta_rad"])]
        self.held = (0.0, 0.0)

    def rate(self, p, w1, w2):
        s, c = math.sin(p[2]), math.cos(p[2])
        r, k, d = self.r, self.r / (2.0 * self.big_r), self.d
        return [(r / 2.0 * c + k * d * s) * w1 + (r / 2.0 * c - k * d * s) * w2,
                (r / 2.0 * s - k * d * c) * w1 + (r / 2.0 * s + k * d * c) * w2,
                k * w1 + -k * w2]

    def step(self, dt):
        w1, w2 = self.held
        x, half = self.pose, dt / 2.0
        k1 = self.rate(x, w1, w2)
        k2 = self.rate([a + b * half for a, b in zip(x, k1)], w1, w2)
        k3 = self.rate([a + b * half for a, b in zip(x, k2)], w1, w2)
        k4 = self.rate([a + b * dt for a, b in zip(x, k3)], w1, w2)
        self.pose = [a + (b1 + b2 * 2.0 + b3 * 2.0 + b4) * (dt / 6.0)
                     for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]


def main():
    mode = sys.argv[1] if len(sys.argv) > 1 else "track"
    after = int(sys.argv[2]) if len(sys.argv) > 2 else 100
    robot = os.environ["RIG_ROBOT"]
    lockstep = os.environ["RIG_LOCKSTEP"] == "1"
    period_ns = round(float(os.environ["RIG_CONTROL_PERIOD_S"]) * 1e9)
    with open(os.environ["RIG_SCENARIO"], "rb") as f:
        sc = tomllib.load(f)
    steps = round(float(sc["timing"]["duration_s"]) * 1e9 / period_ns)
    plant = Unicycle(sc["plant"])
    done = threading.Event()
    signal.signal(signal.SIGTERM, signal.SIG_IGN if mode == "deaf" else (lambda *_: done.set()))
    key = lambda topic: f"rig/v3/{robot}/{topic}"  # noqa: E731
    enc = lambda m: zenoh.Encoding("application/octet-stream;rig.v3." + m)  # noqa: E731
    conf = zenoh.Config.from_file(os.environ["RIG_ZENOH_CONFIG"])
    me = os.getpid()
    lock = threading.Lock()
    st = {"k": 0, "state": None, "sent": 0.0, "started": threading.Event(), "status_seq": 0,
          "rejected": 0, "ignored": 0}

    def state_bytes(k, stamp_ns, clock):
        x, y, th = plant.pose
        if mode == "nan" and k >= after:
            x, y, th = math.nan, math.nan, math.nan
        w1, w2 = plant.held
        return bytes([MAJOR]) + header_bytes(k, stamp_ns, clock, ROLE_PLANT_SIM, me) + struct.pack(
            "<ddddd", x, y, th, w1, w2)

    def status_bytes(phase, clock, stamp_ns):
        st["status_seq"] += 1
        counts = varint(st["k"]) + varint(steps) + varint(0) + varint(0) + varint(st["rejected"]) + varint(0)
        return (bytes([MAJOR]) + header_bytes(st["status_seq"] - 1, stamp_ns, clock, ROLE_PLANT_SIM, me)
                + varint(phase) + counts + varint(0) * 5)

    with zenoh.open(conf) as session:
        state_pub = session.declare_publisher(key("state"), encoding=enc("RobotState"))
        status_pub = session.declare_publisher(key("sim/status"), encoding=enc("SimStatus"))

        def publish(k):
            if mode == "stop" and k >= after:
                st["state"] = None  # nothing to put again either
                return
            if mode == "crash" and k >= after:
                os._exit(3)
            st["state"] = state_bytes(k, k * period_ns, CLOCK_SIM)
            st["sent"] = time.monotonic()
            state_pub.put(st["state"])

        def on_command(sample):
            data = sample.payload.to_bytes()
            if not data or data[0] != MAJOR:
                return
            r = Reader(data[1:])
            h = r.header()
            if h["role"] != ROLE_CONTROLLER:
                return
            state_seq, w1, w2 = r.varint(), r.f64(), r.f64()
            with lock:
                # In lockstep only the answer to the state awaiting it counts.
                if lockstep and (st["state"] is None or state_seq != st["k"] or st["k"] >= steps):
                    st["ignored"] += 1
                    return
                if not (math.isfinite(w1) and math.isfinite(w2)):
                    st["rejected"] += 1  # never applied: the previous command is held
                else:
                    plant.held = (w1, w2)
                if not lockstep:
                    return
                plant.step(period_ns / 1e9)
                st["k"] += 1
                if st["k"] < steps:
                    publish(st["k"])
                else:
                    st["state"] = None
                    done.set()

        def on_control(sample):
            data = sample.payload.to_bytes()
            if not data or data[0] != MAJOR:
                return
            r = Reader(data[1:])
            h = r.header()
            if h["role"] != ROLE_RIG:
                return
            command = r.varint()
            if command == START:
                st["started"].set()
            elif command == STOP:
                done.set()

        subs = [session.declare_subscriber(key("cmd/wheels"), on_command),
                session.declare_subscriber(key("sim/control"), on_control)]
        token = None if mode == "silent" else session.liveliness().declare_token(key("alive/plant"))
        while not st["started"].wait(0.1):
            if done.is_set():
                return
        if mode == "silent":
            done.wait()
            return
        if lockstep:
            with lock:
                publish(0)
            while not done.wait(RETRANSMIT_S / 2):
                with lock:
                    if st["state"] is not None and time.monotonic() - st["sent"] > RETRANSMIT_S:
                        st["sent"] = time.monotonic()
                        state_pub.put(st["state"])
            clock, stamp = CLOCK_SIM, st["k"] * period_ns
        else:
            # Real time: a state every period on the monotonic clock, the latest command
            # held over each.
            t0 = time.monotonic_ns()
            while st["k"] < steps and not done.is_set():
                with lock:
                    if not (mode == "stop" and st["k"] >= after):
                        if mode == "crash" and st["k"] >= after:
                            os._exit(3)
                        state_pub.put(state_bytes(st["k"], time.monotonic_ns(), CLOCK_MONOTONIC))
                    plant.step(period_ns / 1e9)
                    st["k"] += 1
                time.sleep(max(0.0, (t0 + st["k"] * period_ns - time.monotonic_ns()) / 1e9))
            clock, stamp = CLOCK_MONOTONIC, time.monotonic_ns()
        phase = FINISHED if st["k"] >= steps else STOPPED
        with lock:
            status_pub.put(status_bytes(phase, clock, stamp))
        # The final status must leave before the session closes.
        time.sleep(0.2)
        if mode == "deaf":
            while True:
                time.sleep(1)
        del subs, token
    print(f"minimal plant: {st['k']} steps of {steps} ({mode})", file=sys.stderr)


if __name__ == "__main__":
    main()
