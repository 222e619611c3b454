#!/usr/bin/env python3
"""The kinematic plant of plant-sim, in Python on the plant SDK (python/rig_plant.py).

    rig sim --controller fuzzy --plant-cmd 'python3 python/examples/unicycle_plant.py'

Model (2) of point P (docs/src/model.md, "Kinematics"), integrated with classical RK4
over each period with the command held, the scenario's wheel-speed limit clamping each
command and its first-order motor lag on the wheels: plant-sim's Plant::step, in the
same order of IEEE operations, so its trace is plant-sim's bit for bit
(tests/own_plant.rs). It leaves out what plant-sim draws from seeded generators,
`[plant.noise]` and `[plant.latency]`, and refuses a scenario that sets them.
"""

import math
import sys
import os

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import rig_plant  # noqa: E402


class Unicycle:
    def reset(self, scenario):
        p = scenario["plant"]
        noise = p.get("noise", {})
        if any(float(noise.get(k, 0.0)) != 0.0 for k in ("position_std_m", "heading_std_rad", "wheel_speed_std_rad_s")):
            raise SystemExit("unicycle_plant: [plant.noise] is not modelled here: use plant-sim")
        if "latency" in p:
            raise SystemExit("unicycle_plant: [plant.latency] is not modelled here: use plant-sim")
        self.r, self.big_r, self.d = (float(p[k]) for k in ("wheel_radius_m", "half_track_m", "p_offset_m"))
        self.limit = float(p["wheel_speed_limit_rad_s"])
        self.tau = float(p["motor_time_constant_s"])
        s = p["start"]
        self.x = [float(s["x_m"]), float(s["y_m"]), float(s["theta_rad"]), 0.0, 0.0]
        return tuple(self.x[:3])

    def rate(self, x, w1, w2):
        """Eq. (2): the wheel Jacobian at θ times the wheel speeds (plant-sim's order)."""
        s, c = math.sin(x[2]), math.cos(x[2])
        r, k, d = self.r, self.r / (2.0 * self.big_r), self.d
        return [(r / 2.0 * c + k * d * s) * w1 + (r / 2.0 * c - k * d * s) * w2,
                (r / 2.0 * s - k * d * c) * w1 + (r / 2.0 * s + k * d * c) * w2,
                k * w1 + -k * w2]

    def rk4(self, x, dt, f):
        half = dt / 2.0
        k1 = f(x)
        k2 = f([a + b * half for a, b in zip(x, k1)])
        k3 = f([a + b * half for a, b in zip(x, k2)])
        k4 = f([a + b * dt for a, b in zip(x, k3)])
        return [a + (b1 + b2 * 2.0 + b3 * 2.0 + b4) * (dt / 6.0) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]

    def step(self, right_rad_s, left_rad_s, dt_s):
        u1 = min(max(right_rad_s, -self.limit), self.limit)
        u2 = min(max(left_rad_s, -self.limit), self.limit)
        if self.tau == 0.0:
            pose = self.rk4(self.x[:3], dt_s, lambda p: self.rate(p, u1, u2))
            self.x = pose + [u1, u2]
        else:
            tau = self.tau
            self.x = self.rk4(self.x, dt_s, lambda s: self.rate(s, s[3], s[4]) + [(u1 - s[3]) / tau, (u2 - s[4]) / tau])
        return tuple(self.x[:3])

    def wheels(self):
        return self.x[3], self.x[4]


if __name__ == "__main__":
    rig_plant.run(Unicycle())
