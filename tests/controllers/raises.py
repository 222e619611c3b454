#!/usr/bin/env python3
"""A law of one's own on the SDK that raises, for the rig's tests.

    rig sim --controller-cmd 'PYTHONPATH=python python3 tests/controllers/raises.py'

It needs `python/` on its path (PYTHONPATH, set on the command line as above). It
tracks with the Kanayama law until the state whose seq is RIG_TEST_RAISE_AT (default
50), where it divides by zero; RIG_TEST_RAISE_AT=never keeps it tracking to the end.
"""

import math
import os

import rig_controller


def main():
    at = os.environ.get("RIG_TEST_RAISE_AT", "50")
    k = rig_controller.scenario()["controller"]["kanayama"]
    kx, ky, kth = float(k["k_x_per_s"]), float(k["k_y_per_m2"]), float(k["k_theta_per_m"])
    b1 = 1.0 / float(k["nominal_wheel_radius_m"])
    b2 = float(k["nominal_half_track_m"]) / float(k["nominal_wheel_radius_m"])

    def law(state, ref):
        if at != "never" and state.seq >= int(at):
            return 1.0 / 0.0, 0.0
        x_e, y_e, th_e = rig_controller.tracking_error(state, ref)
        v = ref.v_m_s * math.cos(th_e) + kx * x_e
        omega = ref.omega_rad_s + ref.v_m_s * (ky * y_e + kth * math.sin(th_e))
        return b1 * v + b2 * omega, b1 * v - b2 * omega

    rig_controller.run(law)


if __name__ == "__main__":
    main()
