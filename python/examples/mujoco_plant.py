#!/usr/bin/env python3
"""MuJoCo as the rig's plant: a differential-drive robot with mass, motors and tyres.

    rig sim --controller fuzzy --plant-cmd 'python3 python/examples/mujoco_plant.py'

The model is made from the scenario (docs/src/plant.md, "MuJoCo as the plant"):
- `[plant]`: the wheel radius r, the half track R, the offset d of the tracked point P
  behind the axle, the start pose of P;
- `[plant.mujoco]` (defaults below when the scenario has none): the chassis's and each
  wheel's mass, each wheel motor's torque limit and velocity gain, the tyres' friction
  on the floor, MuJoCo's timestep (a whole fraction of the control period).

A chassis box that moves in x, y, z and yaw (a ground robot that does not tip: no pitch
or roll), its centre of mass a quarter of the way from the axle to a passive caster (a frictionless sphere behind the axle: its contact has no tangential
dimension); two driven wheels (cylinders on hinges
at ±R, the right one at −y), each with a velocity actuator: torque
`velocity_gain · (ω_command − ω)`, clipped to ± the torque limit; a floor plane whose
contacts with the tyres have the given sliding friction (MuJoCo's no-slip solver keeps
a tyre from creeping below that limit). With a finite `[plant] wheel_speed_limit_rad_s`
each drive clamps its speed set-point to it. Each control period the held command is
the actuators' target for period / timestep MuJoCo steps. An integration that blows up
ends the run (MuJoCo would reset the robot to its start): the status says Failed. A state is the
pose of P (the axle midpoint minus d along the heading) and the wheels' hinge speeds.

The defaults are a robot of the paper's size (r = 0.15 m, track 1.5 m): a 40 kg chassis,
2 kg wheels, 20 N·m per motor, tyres with friction 0.8 (rubber on concrete).
"""

import math
import os
import sys

import mujoco

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import rig_plant  # noqa: E402

DEFAULTS = {
    "chassis_mass_kg": 40.0,
    "wheel_mass_kg": 2.0,
    "torque_limit_n_m": 20.0,
    "velocity_gain_n_m_s": 50.0,
    "friction": 0.8,
    "timestep_s": 0.00025,
}
# The caster: a sphere this far behind the axle, of this radius.
CASTER_BACK_M, CASTER_RADIUS_M = 0.6, 0.05
# Half the width of a tyre.
TYRE_HALF_WIDTH_M = 0.03


def model_xml(r, big_r, m, speed_limit):
    """The MJCF of the robot, its chassis's origin at the axle midpoint."""
    mu = m["friction"]
    caster_z = -(r - CASTER_RADIUS_M)
    torque = m["torque_limit_n_m"]
    # A drive clamps its speed set-point to the motor's top speed.
    ctrl = "" if math.isinf(speed_limit) else f' ctrllimited="true" ctrlrange="{-speed_limit!r} {speed_limit!r}"'
    wheel = f'''<geom type="cylinder" size="{r!r} {TYRE_HALF_WIDTH_M!r}" euler="{math.pi / 2!r} 0 0"
              mass="{m['wheel_mass_kg']!r}" condim="3" friction="{mu!r} 0.005 0.0001"/>'''
    actuator = f'''kv="{m['velocity_gain_n_m_s']!r}" forcelimited="true" forcerange="{-torque!r} {torque!r}"{ctrl}'''
    return f"""
<mujoco model="rig differential drive">
  <compiler angle="radian"/>
  <option timestep="{m['timestep_s']!r}" integrator="implicitfast" cone="elliptic" noslip_iterations="20"/>
  <worldbody>
    <!-- No friction of its own: MuJoCo gives a contact the larger of its two geoms'
         frictions, so the tyres' is the contact's. -->
    <geom name="floor" type="plane" size="0 0 1" condim="1" friction="0 0 0"/>
    <body name="chassis" pos="0 0 {r!r}">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <geom name="body" type="box" size="0.45 {0.8 * big_r!r} 0.1" pos="{-CASTER_BACK_M / 4!r} 0 0.15"
            mass="{m['chassis_mass_kg']!r}" contype="0" conaffinity="0"/>
      <geom name="caster" type="sphere" size="{CASTER_RADIUS_M!r}" pos="{-CASTER_BACK_M!r} 0 {caster_z!r}"
            mass="0.5" condim="1"/>
      <body name="right" pos="0 {-big_r!r} 0">
        <joint name="right" type="hinge" axis="0 1 0"/>
        {wheel}
      </body>
      <body name="left" pos="0 {big_r!r} 0">
        <joint name="left" type="hinge" axis="0 1 0"/>
        {wheel}
      </body>
    </body>
  </worldbody>
  <actuator>
    <velocity name="right" joint="right" {actuator}/>
    <velocity name="left" joint="left" {actuator}/>
  </actuator>
</mujoco>
"""


class Unstable(RuntimeError):
    """MuJoCo's integration blew up (it would reset the robot to its start)."""


class MujocoRobot:
    def reset(self, scenario):
        p = scenario["plant"]
        self.m = {**DEFAULTS, **p.get("mujoco", {})}
        r, big_r, self.d = (float(p[k]) for k in ("wheel_radius_m", "half_track_m", "p_offset_m"))
        xml = model_xml(r, big_r, self.m, float(p["wheel_speed_limit_rad_s"]))
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        period = float(scenario["timing"]["control_period_s"])
        self.substeps = max(1, round(period / self.m["timestep_s"]))
        j = self.model.joint
        self.q = {n: self.model.jnt_qposadr[j(n).id] for n in ("x", "y", "yaw")}
        self.dof = (self.model.jnt_dofadr[j("right").id], self.model.jnt_dofadr[j("left").id])
        # The start pose of P: the axle midpoint M = P + d (cos θ, sin θ).
        s = p["start"]
        x, y, th = float(s["x_m"]), float(s["y_m"]), float(s["theta_rad"])
        self.data.qpos[self.q["x"]] = x + self.d * math.cos(th)
        self.data.qpos[self.q["y"]] = y + self.d * math.sin(th)
        self.data.qpos[self.q["yaw"]] = th
        mujoco.mj_forward(self.model, self.data)
        return self.pose()

    def pose(self):
        """P from the chassis: the axle midpoint and the yaw joint (unwrapped)."""
        mx, my, th = (float(self.data.qpos[self.q[n]]) for n in ("x", "y", "yaw"))
        return mx - self.d * math.cos(th), my - self.d * math.sin(th), th

    def step(self, right_rad_s, left_rad_s, dt_s):
        self.data.ctrl[0], self.data.ctrl[1] = right_rad_s, left_rad_s
        for _ in range(self.substeps):
            mujoco.mj_step(self.model, self.data)
        bad = self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number
        if bad > 0:
            raise Unstable(f"MuJoCo's integration became unstable at t = {self.data.time:.4f} s "
                           f"(a smaller [plant.mujoco] timestep_s, or a softer velocity_gain_n_m_s)")
        return self.pose()

    def wheels(self):
        return float(self.data.qvel[self.dof[0]]), float(self.data.qvel[self.dof[1]])


if __name__ == "__main__":
    # MuJoCo's warnings go to the plant's log (DIR/plant.log), not to MUJOCO_LOG.TXT in
    # the working directory.
    mujoco.set_mju_user_warning(lambda text: print(f"mujoco_plant: MuJoCo: {text}", file=sys.stderr, flush=True))
    rig_plant.run(MujocoRobot())
