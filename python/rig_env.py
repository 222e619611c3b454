"""What the rig gives a program it runs for the user (a controller, `--controller-cmd`,
or a plant, `--plant-cmd`): the run in the environment (proto/WIRE.md, "A controller of
your own" and "A plant of your own"). Shared by rig_controller and rig_plant.
"""

import os
import tomllib
from dataclasses import dataclass

NAMES = ("RIG_ZENOH_CONFIG", "RIG_ROBOT", "RIG_SCENARIO", "RIG_CONTROL_PERIOD_S", "RIG_LOCKSTEP")


@dataclass(frozen=True)
class Environment:
    """What the rig tells its program."""

    zenoh_config: str
    robot: str
    scenario_path: str
    control_period_s: float
    lockstep: bool

    @staticmethod
    def from_env(env=None, who="rig_env", flag="--controller-cmd"):
        """The run from `env` (os.environ by default); a missing or bad variable ends
        the program, naming `who` and the `rig sim` flag that runs it."""
        env = os.environ if env is None else env
        missing = [k for k in NAMES if k not in env]
        if missing:
            raise SystemExit(f"{who}: {', '.join(missing)} not set: run me with `rig sim {flag} '...'`")
        if env["RIG_LOCKSTEP"] not in ("0", "1"):
            raise SystemExit(f"{who}: RIG_LOCKSTEP is {env['RIG_LOCKSTEP']!r}, not 0 or 1")
        return Environment(env["RIG_ZENOH_CONFIG"], env["RIG_ROBOT"], env["RIG_SCENARIO"],
                           float(env["RIG_CONTROL_PERIOD_S"]), env["RIG_LOCKSTEP"] == "1")


def scenario(env):
    """The run's scenario file, as a dict."""
    with open(env.scenario_path, "rb") as f:
        return tomllib.load(f)


def period_ns(scenario_dict):
    """The control period in ns, as the rig rounds it."""
    return max(1, round(float(scenario_dict["timing"]["control_period_s"]) * 1e9))
