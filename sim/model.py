"""Builds the MJCF of the Panda tabletop scene for one task and compiles it in C MuJoCo."""

from __future__ import annotations

import functools
from pathlib import Path

import mujoco

_ASSETS = Path(__file__).parent / "assets"

TIMESTEP = 0.005
"""Physics step (s): the simplified Panda gains are tuned for 5 ms."""

HOME_QPOS = (0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853)
"""panda.xml "home": the TCP sits at (0.5545, 0, 0.5211), pointing straight down."""

FINGER_OPEN = 0.04
"""Each finger slides 0..0.04 m, so the jaw opens 0..0.08 m."""

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))

_SCENE = """
<mujoco model="panda_{task}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="implicitfast" iterations="10" ls_iterations="10" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>
  <default>
    <default class="panda">
      <default class="visual"><geom contype="0" conaffinity="0" group="2" rgba="0.95 0.95 0.95 1" density="0"/></default>
      <default class="arm_big"><joint axis="0 0 1" armature="0.1" damping="40"/></default>
      <default class="arm_small"><joint axis="0 0 1" armature="0.1" damping="2"/></default>
      <default class="finger"><joint type="slide" axis="0 1 0" range="0 0.04" armature="0.1" damping="10"/></default>
      <default class="pad">
        <geom type="box" contype="1" conaffinity="3" condim="3" friction="1 0.005 0.0001"
              solref="0.01 1" solimp="0.99 0.995 0.01" rgba="0.2 0.2 0.2 1" density="0"/>
      </default>
    </default>
    <default class="object"><geom contype="2" conaffinity="1" condim="3" friction="1 0.03 0.003" solref="0.01 1"/></default>
    <default class="fixture"><geom contype="1" conaffinity="1" condim="3" friction="1 0.03 0.003" solref="0.01 1"/></default>
    <default class="marker"><geom contype="0" conaffinity="0" group="1" density="0"/></default>
  </default>
  <visual>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
  </visual>
  <worldbody>
    <light pos="0.5 0 1.5" dir="0 0 -1"/>
    <light pos="1.2 -0.6 1.0" dir="-0.6 0.4 -0.7" diffuse="0.4 0.4 0.4" directional="true"/>
    <camera name="front" pos="1.15 0 0.75" xyaxes="0 1 0 -0.669 0 0.743" fovy="45"/>
    <geom name="table" type="plane" size="1 1 0.01" class="fixture" rgba="0.55 0.45 0.35 1"/>
    {panda}
    {fixtures}
    {objects}
  </worldbody>
  <actuator>
    <position name="actuator1" joint="joint1" kp="1000" kv="20" ctrlrange="-2.8973 2.8973" forcerange="-100 100"/>
    <position name="actuator2" joint="joint2" kp="1000" kv="20" ctrlrange="-1.7628 1.7628" forcerange="-100 100"/>
    <position name="actuator3" joint="joint3" kp="750" kv="4" ctrlrange="-2.8973 2.8973" forcerange="-100 100"/>
    <position name="actuator4" joint="joint4" kp="750" kv="4" ctrlrange="-3.0718 -0.0698" forcerange="-100 100"/>
    <position name="actuator5" joint="joint5" kp="300" kv="2" ctrlrange="-2.8973 2.8973" forcerange="-12 12"/>
    <position name="actuator6" joint="joint6" kp="300" kv="2" ctrlrange="-0.0175 3.7525" forcerange="-12 12"/>
    <position name="actuator7" joint="joint7" kp="300" kv="2" ctrlrange="-2.8973 2.8973" forcerange="-12 12"/>
    <general name="actuator8" joint="finger_joint1" gainprm="350" biastype="affine" biasprm="0 -350 -10"
             ctrlrange="0 0.04" forcerange="-200 200"/>
  </actuator>
  <equality>
    <joint joint1="finger_joint1" joint2="finger_joint2" solref="0.005 1" solimp="0.95 0.99 0.001"/>
  </equality>
  <keyframe>
    <key name="home" qpos="{home_qpos}" ctrl="{home_ctrl}"/>
  </keyframe>
</mujoco>
"""


def _panda_body() -> str:
    text = (_ASSETS / "panda.xml").read_text()
    start = text.index("<mujocoinclude>") + len("<mujocoinclude>")
    end = text.index("</mujocoinclude>")
    return text[start:end]


def scene_xml(task: str, fixtures: str, objects: str, object_qpos: tuple[float, ...]) -> str:
    """The full MJCF string of the Panda scene with a task's fixtures and free objects."""
    arm = " ".join(str(q) for q in HOME_QPOS)
    home_qpos = f"{arm} {FINGER_OPEN} {FINGER_OPEN} " + " ".join(str(q) for q in object_qpos)
    return _SCENE.format(
        task=task,
        timestep=TIMESTEP,
        panda=_panda_body(),
        fixtures=fixtures,
        objects=objects,
        home_qpos=home_qpos,
        home_ctrl=f"{arm} {FINGER_OPEN}",
    )


@functools.cache
def compile_xml(xml: str) -> mujoco.MjModel:
    """Compiles (and caches) an MJCF string; the arm bodies get full gravity compensation."""
    spec = mujoco.MjSpec.from_string(xml)
    for body in spec.bodies:
        if body.name.startswith("link") or body.name in ("hand", "left_finger", "right_finger"):
            body.gravcomp = 1.0
    return spec.compile()
