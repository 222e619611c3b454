#!/usr/bin/env python3
"""The Kanayama et al. (1990) tracking law as a controller of your own, on the SDK.

    rig sim --controller-cmd 'python3 python/examples/kanayama.py'

Its gains and the nominal wheel radius and half track are the scenario's
[controller.kanayama], so it computes what `rig sim --controller kanayama` does
(docs/src/model.md, "Kanayama baseline"):

    v = v_r cos(theta_e) + k_x x_e
    omega = omega_r + v_r (k_y y_e + k_theta sin(theta_e))
    (omega_1, omega_2) = (v + R omega, v - R omega) / r
"""

import math
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import rig_controller  # noqa: E402


def main():
    k = rig_controller.scenario()["controller"]["kanayama"]
    kx, ky, kth = float(k["k_x_per_s"]), float(k["k_y_per_m2"]), float(k["k_theta_per_m"])
    b1 = 1.0 / float(k["nominal_wheel_radius_m"])
    b2 = float(k["nominal_half_track_m"]) / float(k["nominal_wheel_radius_m"])

    def law(state, ref):
        x_e, y_e, th_e = rig_controller.tracking_error(state, ref)
        v = ref.v_m_s * math.cos(th_e) + kx * x_e
        omega = ref.omega_rad_s + ref.v_m_s * (ky * y_e + kth * math.sin(th_e))
        right, left = b1 * v + b2 * omega, b1 * v - b2 * omega
        if not (math.isfinite(right) and math.isfinite(left)):
            return 0.0, 0.0
        return right, left

    rig_controller.run(law)


if __name__ == "__main__":
    main()
