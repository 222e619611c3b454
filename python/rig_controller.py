"""A controller of your own on the rig, in Python: write one function, the SDK does the rest.

    import rig_controller

    def law(state, ref):
        # state: rig_controller.State (t_s, x_m, y_m, theta_rad, wheels, seq)
        # ref:   rig_controller.RefSample of the scenario at state.t_s
        return right_rad_s, left_rad_s

    rig_controller.run(law)

Run it as the rig's controller:

    rig sim --controller-cmd 'python3 my_law.py'

The rig starts the program with the run in its environment (docs/src/controller.md; proto/WIRE.md, "A controller of your own"):

    RIG_ZENOH_CONFIG      Zenoh config: the run's controller identity and endpoints
    RIG_ROBOT             robot name in the keys rig/v3/<robot>/...
    RIG_SCENARIO          the checked scenario file (TOML)
    RIG_CONTROL_PERIOD_S  the control period
    RIG_LOCKSTEP          1: every state is answered (lockstep), 0: real time

The SDK opens the session, subscribes to the robot state, declares the liveliness
token rig/v3/<robot>/alive/controller once it listens, answers every state with one
WheelCommand carrying that state's seq (a state sent again gets the same answer; an
older one is dropped), publishes the reference sample it used, and exits 0 on the
plant's final status or on SIGTERM/SIGINT. A law that raises ends `run` with its
exception (the program exits 1 with its traceback, printed once).

The reference is computed here from the scenario's [reference], as the rig's own
generator computes it (RK4 of model (4) in steps of one control period,
docs/src/model.md "Reference trajectory"); the rig checks every published reference
against its own and names a difference in the summary (`reference_mismatch`).

Needs eclipse-zenoh 1.10.2 and python/rig_wire.py.
"""

import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass

import zenoh

import rig_env
import rig_wire

__all__ = ["State", "RefSample", "ReferenceGenerator", "Environment", "run", "scenario", "tracking_error"]


@dataclass(frozen=True)
class State:
    """A robot state: the pose of P and the wheel speeds, at t_s on the run's timeline."""

    seq: int
    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    right_rad_s: float
    left_rad_s: float


@dataclass(frozen=True)
class RefSample:
    """The reference robot at t_s: its pose, speeds and dv/dt."""

    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    omega_rad_s: float
    v_dot_m_s2: float


def wrap_angle(a):
    """Wraps an angle into (-pi, pi], as the rig does."""
    if -math.pi < a <= math.pi:
        return a
    r = math.fmod(a + math.pi, 2.0 * math.pi)
    if r < 0.0:
        r += 2.0 * math.pi
    w = r - math.pi
    return w + 2.0 * math.pi if w <= -math.pi else w


def tracking_error(state, ref):
    """Eq. (5) of docs/src/model.md: the reference in the robot frame, (x_e, y_e, theta_e)."""
    s, c = math.sin(state.theta_rad), math.cos(state.theta_rad)
    dx, dy = ref.x_m - state.x_m, ref.y_m - state.y_m
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(ref.theta_rad - state.theta_rad)


def _speeds(profile, t):
    kind = profile["profile"]
    if kind == "circle":
        return float(profile["v_m_s"]), float(profile["omega_rad_s"]), 0.0
    if kind == "line":
        return float(profile["v_m_s"]), 0.0, 0.0
    if kind == "figure_eight":
        a, w = float(profile["size_m"]), 2.0 * math.pi / float(profile["period_s"])
        s1, c1 = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2.0 * w * t), math.cos(2.0 * w * t)
        dx, dy = a * w * c1, a * w * c2
        ddx, ddy = -a * w * w * s1, -2.0 * a * w * w * s2
        v = _hypot(dx, dy)  # > 0: cos(wt) and cos(2wt) never vanish together
        return v, (dx * ddy - dy * ddx) / (v * v), (dx * ddx + dy * ddy) / v
    raise ValueError(f"reference.profile {kind!r} is not circle, line or figure_eight")


def _hypot(x, y):
    # The C library's hypot, as the rig's f64::hypot (math.hypot has its own algorithm).
    return _libm_hypot(x, y)


try:
    import ctypes
    import ctypes.util

    _libm = ctypes.CDLL(ctypes.util.find_library("m"))
    _libm.hypot.restype = ctypes.c_double
    _libm.hypot.argtypes = [ctypes.c_double, ctypes.c_double]
    _libm_hypot = _libm.hypot
except (OSError, AttributeError):  # pragma: no cover - no C library: close enough
    _libm_hypot = math.hypot


def _pose_rate(d, pose, v, w):
    # Eq. (4) with docs/src/model.md's corrected second row.
    s, c = math.sin(pose[2]), math.cos(pose[2])
    return (v * c + d * w * s, v * s - d * w * c, w)


class ReferenceGenerator:
    """The scenario's reference, as the rig's sans-IO generator computes it: RK4 of
    model (4) from the start pose, in steps of at most one control period."""

    def __init__(self, scenario_dict):
        self.profile = scenario_dict["reference"]
        start = self.profile["start"]
        self.d = float(scenario_dict["controller"]["p_offset_m"])
        self.max_substep_ns = max(1, period_ns(scenario_dict))
        self.t_ns = 0
        self.pose = (float(start["x_m"]), float(start["y_m"]), float(start["theta_rad"]))

    def sample_at(self, t_ns):
        """The reference at t_ns (it never runs back: an earlier time gets the last)."""
        while self.t_ns < t_ns:
            step_ns = min(t_ns - self.t_ns, self.max_substep_ns)
            t0, h = self.t_ns / 1e9, step_ns / 1e9
            half = h / 2.0
            p = self.pose

            def f(t, q):
                v, w, _ = _speeds(self.profile, t)
                return _pose_rate(self.d, q, v, w)

            k1 = f(t0, p)
            k2 = f(t0 + half, tuple(p[i] + k1[i] * half for i in range(3)))
            k3 = f(t0 + half, tuple(p[i] + k2[i] * half for i in range(3)))
            k4 = f(t0 + h, tuple(p[i] + k3[i] * h for i in range(3)))
            self.pose = tuple(p[i] + (k1[i] + k2[i] * 2.0 + k3[i] * 2.0 + k4[i]) * (h / 6.0) for i in range(3))
            self.t_ns += step_ns
        t_s = self.t_ns / 1e9
        v, w, v_dot = _speeds(self.profile, t_s)
        return RefSample(t_s, self.pose[0], self.pose[1], self.pose[2], v, w, v_dot)


period_ns = rig_env.period_ns


class Environment(rig_env.Environment):
    """What the rig tells its controller program."""

    @staticmethod
    def from_env(env=None):
        return rig_env.Environment.from_env(env, "rig_controller", "--controller-cmd")


def scenario(env=None):
    """The run's scenario file, as a dict (e.g. for a law's gains)."""
    return rig_env.scenario(env or Environment.from_env())


class _Timeline:
    """A state's time as the rig judges it: a simulated stamp as it is; in lockstep on
    a wall clock (the CAN path) one period per seq after the first; in real time the
    stamp since the first state."""

    def __init__(self, period_ns_, lockstep):
        self.period_ns, self.lockstep, self.first = period_ns_, lockstep, None

    def t_ns(self, header):
        if self.first is None:
            self.first = (header["stamp_ns"], header["seq"])
        if header["clock"] == "Sim":
            return header["stamp_ns"]
        if self.lockstep:
            return max(0, header["seq"] - self.first[1]) * self.period_ns
        return max(0, header["stamp_ns"] - self.first[0])


def run(law, env=None, log=None):
    """Runs `law(state, ref) -> (right_rad_s, left_rad_s)` as the rig's controller until
    the plant's run ends (or SIGTERM). Returns the number of states answered."""
    env = env or Environment.from_env()
    log = log or (lambda m: print(f"rig_controller: {m}", file=sys.stderr, flush=True))
    scen = scenario(env)
    reference = ReferenceGenerator(scen)
    timeline = _Timeline(period_ns(scen), env.lockstep)
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    lock = threading.Lock()
    # The law's exception, if it raised: the program ends with it (exit status 1, its
    # traceback printed once), never answering another state.
    failure = {"error": None}
    last = {"seq": None, "cmd": None, "ref": None, "sender": None}
    counts = {"answered": 0, "repeats": 0, "stale": 0, "malformed": 0}
    own = {"seq": 0}
    instance = os.getpid() & 0xFFFFFFFF
    key = lambda topic: rig_wire.key(env.robot, topic)  # noqa: E731
    conf = zenoh.Config.from_file(env.zenoh_config)
    with zenoh.open(conf) as session:
        cmd_pub = session.declare_publisher(key("cmd/wheels"), encoding=rig_wire.encoding("WheelCommand"))
        ref_pub = session.declare_publisher(key("reference"), encoding=rig_wire.encoding("Reference"))

        def on_state(sample):
            try:
                s = rig_wire.decode("RobotState", sample.payload.to_bytes())
            except rig_wire.WireError:
                counts["malformed"] += 1
                return
            h = s["header"]
            with lock:
                if failure["error"] is not None:
                    return
                if last["sender"] is not None and last["sender"] != h["sender"]:
                    # Another plant took over: start afresh.
                    last.update(seq=None, cmd=None, ref=None)
                    timeline.first = None
                    reference.__init__(scen)
                last["sender"] = h["sender"]
                if last["seq"] is not None and h["seq"] == last["seq"]:
                    counts["repeats"] += 1
                    cmd_pub.put(last["cmd"])
                    return
                if last["seq"] is not None and h["seq"] < last["seq"]:
                    counts["stale"] += 1
                    return
                t_ns = timeline.t_ns(h)
                ref = reference.sample_at(t_ns)
                p, w = s["pose"], s["wheels"]
                state = State(h["seq"], t_ns / 1e9, p["x_m"], p["y_m"], p["theta_rad"],
                              w["right_rad_s"], w["left_rad_s"])
                try:
                    right, left = law(state, ref)
                except Exception as e:  # noqa: BLE001 - any error of the law ends the run
                    failure["error"] = e
                    log(f"the law raised at state {h['seq']}: {type(e).__name__}: {e}")
                    done.set()
                    return
                stamp = h["stamp_ns"] if h["clock"] == "Sim" else time.monotonic_ns()
                header = {"seq": own["seq"], "stamp_ns": stamp, "clock": h["clock"],
                          "sender": {"role": "Controller", "instance": instance}}
                own["seq"] += 1
                cmd = rig_wire.encode("WheelCommand", {
                    "header": header, "state_seq": h["seq"],
                    "wheels": {"right_rad_s": float(right), "left_rad_s": float(left)}})
                refmsg = rig_wire.encode("Reference", {
                    "header": header, "state_seq": h["seq"], "t_s": ref.t_s,
                    "pose": {"x_m": ref.x_m, "y_m": ref.y_m, "theta_rad": ref.theta_rad},
                    "v_m_s": ref.v_m_s, "omega_rad_s": ref.omega_rad_s, "v_dot_m_s2": ref.v_dot_m_s2})
                # The command first: it is what the plant waits for.
                cmd_pub.put(cmd)
                ref_pub.put(refmsg)
                last.update(seq=h["seq"], cmd=cmd, ref=refmsg)
                counts["answered"] += 1

        def on_status(sample):
            try:
                st = rig_wire.decode("SimStatus", sample.payload.to_bytes())
            except rig_wire.WireError:
                counts["malformed"] += 1
                return
            if st["header"]["sender"]["role"] == "PlantSim" and st["phase"] != "Running":
                log(f"the plant's run ended ({st['phase']}, {st['steps_done']} steps)")
                done.set()

        states = session.declare_subscriber(key("state"), on_state)
        status = session.declare_subscriber(key("sim/status"), on_status)
        token = session.liveliness().declare_token(key("alive/controller"))
        log(f"ready: robot {env.robot}, {'lockstep' if env.lockstep else 'real time'}, "
            f"period {env.control_period_s} s")
        while not done.wait(0.1):
            pass
        token.undeclare()
        states.undeclare()
        status.undeclare()
    log(f"stopped: {counts}")
    if failure["error"] is not None:
        raise failure["error"]
    return counts["answered"]
