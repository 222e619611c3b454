"""A plant of your own on the rig, in Python: write a model, the SDK does the rest.

    import rig_plant

    class MyRobot:
        def reset(self, scenario):
            # scenario: the run's scenario file as a dict
            return x_m, y_m, theta_rad                 # the pose of P at t = 0
        def step(self, right_rad_s, left_rad_s, dt_s):
            # the command held over dt_s
            return x_m, y_m, theta_rad                 # the pose of P after it
        # Optional: the wheel speeds a state reports (default: the held command).
        def wheels(self):
            return right_rad_s, left_rad_s

    rig_plant.run(MyRobot())

Run it as the rig's plant, in plant-sim's place:

    rig sim --controller fuzzy --plant-cmd 'python3 my_plant.py'

The rig starts the program with the run in its environment (docs/src/plant.md; proto/WIRE.md, "A plant of your own"):

    RIG_ZENOH_CONFIG      Zenoh config: the run's plant identity and endpoints
    RIG_ROBOT             robot name in the keys rig/v3/<robot>/...
    RIG_SCENARIO          the checked scenario file (TOML)
    RIG_CONTROL_PERIOD_S  the control period
    RIG_LOCKSTEP          1: a step per answered state (lockstep), 0: real time

The SDK opens the session, declares the liveliness token rig/v3/<robot>/alive/plant
once it listens, waits for the run's Start, and then publishes the states:
- in lockstep, state k stamped k·dt on the simulated clock, and state k + 1 once the
  command answering state k arrived (that command held over the step); a state not
  answered for a while is put again, the same bytes; commands for another state are
  ignored;
- in real time, a state every period on CLOCK_MONOTONIC (absolute deadlines), the
  latest command held; a period without a fresh command counts as missing, a command
  answering a state older than the last one put as late (ticks the model overran are
  counted in the log's `overruns`).
A command that is not finite is never applied (the previous one stays held) and is
counted as rejected. After the last step it publishes the final SimStatus (Finished)
and returns; SIGTERM, SIGINT or the rig's Stop end the run early (Stopped). A model
that raises ends the run: the status says Failed, and `run` raises the exception (the
program exits 1 with its traceback, printed once).

Needs eclipse-zenoh 1.10.2 and python/rig_wire.py.
"""

import math
import os
import signal
import sys
import threading
import time

import zenoh

import rig_env
import rig_wire

__all__ = ["Environment", "run", "scenario", "steps_of"]

# A lockstep state not answered within this is put again.
RETRANSMIT_S = 0.2
# The final status is given this long to leave before the session closes.
FINAL_STATUS_LINGER_S = 0.2


period_ns = rig_env.period_ns


class Environment(rig_env.Environment):
    """What the rig tells its plant program."""

    @staticmethod
    def from_env(env=None):
        return rig_env.Environment.from_env(env, "rig_plant", "--plant-cmd")


def scenario(env=None):
    """The run's scenario file, as a dict."""
    return rig_env.scenario(env or Environment.from_env())


def steps_of(scen):
    """The run's number of states: duration / period, rounded as the rig rounds it."""
    return round(float(scen["timing"]["duration_s"]) * 1e9 / period_ns(scen))


def _pose(p):
    x, y, th = p
    return {"x_m": float(x), "y_m": float(y), "theta_rad": float(th)}


class _Run:
    """One run of `model`: the protocol of proto/WIRE.md, "A plant of your own"."""

    def __init__(self, model, env, log):
        self.model, self.env, self.log = model, env, log
        self.scen = scenario(env)
        self.period_ns = period_ns(self.scen)
        self.steps = steps_of(self.scen)
        self.lock = threading.Lock()
        self.done = threading.Event()
        self.started = threading.Event()
        self.failure = None
        self.k = 0
        self.held = (0.0, 0.0)
        self.fresh = False
        self.counts = {"rejected": 0, "ignored": 0, "late": 0, "missing": 0, "malformed": 0, "overruns": 0}
        self.current = None
        self.sent = 0.0
        self.status_seq = 0
        self.instance = os.getpid() & 0xFFFFFFFF
        self.pose = model.reset(self.scen)

    def state(self, stamp_ns, clock):
        wheels = self.model.wheels() if hasattr(self.model, "wheels") else self.held
        return rig_wire.encode("RobotState", {
            "header": {"seq": self.k, "stamp_ns": stamp_ns, "clock": clock,
                       "sender": {"role": "PlantSim", "instance": self.instance}},
            "pose": _pose(self.pose),
            "wheels": {"right_rad_s": float(wheels[0]), "left_rad_s": float(wheels[1])}})

    def step(self):
        """The model over one period with the held command; a model that raises ends the run."""
        try:
            self.pose = self.model.step(self.held[0], self.held[1], self.period_ns / 1e9)
        except Exception as e:  # noqa: BLE001 - any error of the model ends the run
            self.failure = e
            self.log(f"the model raised at step {self.k}: {type(e).__name__}: {e}")
            self.done.set()
            return False
        self.k += 1
        return True

    def status(self, phase, stamp_ns, clock):
        seq, self.status_seq = self.status_seq, self.status_seq + 1
        return rig_wire.encode("SimStatus", {
            "header": {"seq": seq, "stamp_ns": stamp_ns, "clock": clock,
                       "sender": {"role": "PlantSim", "instance": self.instance}}, "phase": phase,
            "steps_done": self.k, "steps_total": self.steps,
            "late_commands": self.counts["late"], "missing_commands": self.counts["missing"],
            "rejected_commands": self.counts["rejected"], "malformed_messages": self.counts["malformed"],
            "latency": {"samples": 0, "p50_ns": 0, "p90_ns": 0, "p99_ns": 0, "max_ns": 0}})

    def on_command(self, sample, publish):
        try:
            c = rig_wire.decode("WheelCommand", sample.payload.to_bytes())
        except rig_wire.WireError:
            self.counts["malformed"] += 1
            return
        if c["header"]["sender"]["role"] != "Controller":
            return
        with self.lock:
            if self.env.lockstep and (self.current is None or c["state_seq"] != self.k or self.k >= self.steps):
                self.counts["ignored"] += 1
                return
            if not self.env.lockstep and c["state_seq"] + 1 < self.k:
                # It answers a state older than the last one put: late (still applied,
                # as the latest command there is).
                self.counts["late"] += 1
            w = (c["wheels"]["right_rad_s"], c["wheels"]["left_rad_s"])
            if all(math.isfinite(v) for v in w):
                self.held = w
            else:
                self.counts["rejected"] += 1
            self.fresh = True
            if not self.env.lockstep:
                return
            if not self.step():
                self.current = None
                return
            if self.k < self.steps:
                self.publish_state(publish)
            else:
                self.current = None
                self.done.set()

    def publish_state(self, publish):
        self.current = self.state(self.k * self.period_ns, "Sim")
        self.sent = time.monotonic()
        publish(self.current)

    def on_control(self, sample):
        try:
            c = rig_wire.decode("SimControl", sample.payload.to_bytes())
        except rig_wire.WireError:
            self.counts["malformed"] += 1
            return
        if c["header"]["sender"]["role"] != "Rig":
            return
        if c["command"] == "Start":
            self.started.set()
        else:
            self.done.set()

    def lockstep(self, state_pub):
        with self.lock:
            self.publish_state(state_pub.put)
        while not self.done.wait(RETRANSMIT_S / 2):
            with self.lock:
                if self.current is not None and time.monotonic() - self.sent > RETRANSMIT_S:
                    self.sent = time.monotonic()
                    state_pub.put(self.current)
        return "Sim", self.k * self.period_ns

    def realtime(self, state_pub):
        t0 = time.monotonic_ns()
        while self.k < self.steps and not self.done.is_set():
            with self.lock:
                if self.k > 0 and not self.fresh:
                    self.counts["missing"] += 1
                self.fresh = False
                state_pub.put(self.state(time.monotonic_ns(), "Monotonic"))
                if not self.step():
                    break
            wait_ns = t0 + self.k * self.period_ns - time.monotonic_ns()
            if wait_ns > 0:
                time.sleep(wait_ns / 1e9)
            else:
                self.counts["overruns"] += 1
        return "Monotonic", time.monotonic_ns()


def run(model, env=None, log=None):
    """Runs `model` as the rig's plant until the scenario's last step (or SIGTERM, or
    the rig's Stop). Returns the number of steps done."""
    env = env or Environment.from_env()
    log = log or (lambda m: print(f"rig_plant: {m}", file=sys.stderr, flush=True))
    r = _Run(model, env, log)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: r.done.set())
    key = lambda topic: rig_wire.key(env.robot, topic)  # noqa: E731
    with zenoh.open(zenoh.Config.from_file(env.zenoh_config)) as session:
        state_pub = session.declare_publisher(key("state"), encoding=rig_wire.encoding("RobotState"))
        status_pub = session.declare_publisher(key("sim/status"), encoding=rig_wire.encoding("SimStatus"))
        subs = [session.declare_subscriber(key("cmd/wheels"), lambda s: r.on_command(s, state_pub.put)),
                session.declare_subscriber(key("sim/control"), r.on_control)]
        token = session.liveliness().declare_token(key("alive/plant"))
        log(f"ready: robot {env.robot}, {'lockstep' if env.lockstep else 'real time'}, "
            f"{r.steps} steps of {env.control_period_s} s")
        while not r.started.wait(0.1):
            if r.done.is_set():
                break
        if r.started.is_set():
            clock, stamp = r.lockstep(state_pub) if env.lockstep else r.realtime(state_pub)
            phase = "Failed" if r.failure is not None else ("Finished" if r.k >= r.steps else "Stopped")
            with r.lock:
                status_pub.put(r.status(phase, stamp, clock))
            time.sleep(FINAL_STATUS_LINGER_S)
        token.undeclare()
        for s in subs:
            s.undeclare()
    log(f"stopped after {r.k} of {r.steps} steps: {r.counts}")
    if r.failure is not None:
        raise r.failure
    return r.k
