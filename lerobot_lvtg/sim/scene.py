"""MJCF scene of the simulated LVTG gripper: a hand on x/y/z slides with two series-elastic fingers.

Each finger is a stiff position-servoed *motor* slide carrying a spring *flex* slide (the soft gel pad and
finger compliance, whose deflection no encoder measures), so that the grip force
``F = k_flex * deflection`` cannot be inferred from the motor position and the action: only touch sees it. Each finger carries an orthographic camera 15 mm behind its gel
surface, looking along the pad normal; the tactile renderer draws only geom group 0 (the world), so the
finger (group 1) and the pad (group 2) do not occlude it.

Rendering on llvmpipe is fast only without shadows and multisampling: ``shadowsize="0" offsamples="0"``.
"""

from __future__ import annotations

from dataclasses import dataclass

# Finger and gel geometry (metres).
PAD_WIDTH = 0.026  # along world x: the rectified tactile frame's width
PAD_HEIGHT = 0.0195  # along world z: the rectified tactile frame's height (4:3 with PAD_WIDTH)
PAD_THICKNESS = 0.004
TACTILE_CAMERA_DEPTH = 0.015  # camera plane behind the gel surface
FINGER_LENGTH = 0.06
MAX_OPENING = 0.03  # motor half-opening (pad face to the gripper centre plane)
FINGER_MASS = 0.02
HAND_START_Z = 0.16


@dataclass(frozen=True)
class ObjectSpec:
    """The task's object, compiled at its *largest* size (MuJoCo's BVH bounds are fixed at compile time;
    resets may only shrink geoms: a geom grown past its compiled size misses contacts)."""

    kind: str  # "box" (free object on the table), "sponge" (held in the hand on a spring slide)
    half_size: tuple[float, float, float]
    mass: float
    rgba: str = "0.85 0.45 0.2 1"
    friction: float = 0.8


def _finger(side: str, sign: int) -> str:
    """One series-elastic finger; sign=+1 for the left finger (at +y, pad facing -y)."""
    # Camera frames: MuJoCo cameras look along their local -z. Image "up" is world +z for both fingers.
    xyaxes = "-1 0 0 0 0 1" if sign > 0 else "1 0 0 0 0 1"
    link_y = sign * (PAD_THICKNESS + 0.004)
    pad_y = sign * PAD_THICKNESS / 2
    cam_y = sign * TACTILE_CAMERA_DEPTH
    pad_z = -FINGER_LENGTH + PAD_HEIGHT / 2 + 0.003
    return f"""
      <body name="{side}_motor" pos="0 0 0">
        <joint name="{side}_motor" type="slide" axis="0 {sign} 0" range="0 {MAX_OPENING}" armature="0.2"
               damping="0" limited="true"/>
        <geom name="{side}_carriage" type="box" size="0.012 0.004 0.006" pos="0 {sign * 0.008} 0"
              group="1" contype="2" conaffinity="1" rgba="0.25 0.25 0.28 1" mass="0.03"/>
        <body name="{side}_finger" pos="0 0 0">
          <joint name="{side}_flex" type="slide" axis="0 {sign} 0" stiffness="800" damping="4"
                 range="-0.002 0.025" limited="true"/>
          <geom name="{side}_link" type="box" size="{PAD_WIDTH / 2 + 0.002} 0.004 {FINGER_LENGTH / 2}"
                pos="0 {link_y} {-FINGER_LENGTH / 2}" group="1" contype="2" conaffinity="1"
                rgba="0.2 0.2 0.22 1" mass="{FINGER_MASS}"/>
          <geom name="{side}_pad" type="box" size="{PAD_WIDTH / 2} {PAD_THICKNESS / 2} {PAD_HEIGHT / 2}"
                pos="0 {pad_y} {pad_z}" group="2" contype="2" conaffinity="1" friction="0.8 0.01 0.001"
                solref="0.01 1" rgba="0.1 0.1 0.1 1" mass="0.002"/>
          <site name="{side}_pad_site" type="box" pos="0 {pad_y} {pad_z}"
                size="{PAD_WIDTH / 2 + 0.001} {PAD_THICKNESS / 2 + 0.002} {PAD_HEIGHT / 2 + 0.001}"
                rgba="0 0 0 0"/>
          <camera name="{side}_tactile" mode="fixed" projection="orthographic" fovy="{PAD_HEIGHT}"
                  pos="0 {cam_y} {pad_z}" xyaxes="{xyaxes}"/>
        </body>
      </body>"""


def build_scene_xml(
    obj: ObjectSpec, plate: tuple[float, float, float] | None = None, wrist: bool = False
) -> str:
    """The MJCF text of the scene.

    Args:
        obj: The object: a free "box" on the table, or a "sponge" held between the fingers on a vertical
            spring slide (the wiping tool).
        plate: Half-size of a plate box (the wiping surface) compiled at its largest size, or None.
        wrist: Add a wrist camera on the hand.
    """
    hx, hy, hz = obj.half_size
    if obj.kind == "box":
        object_body = f"""
    <body name="object" pos="0 0 {hz}">
      <freejoint name="object_free"/>
      <geom name="object" type="box" size="{hx} {hy} {hz}" mass="{obj.mass}" rgba="{obj.rgba}"
            friction="{obj.friction} 0.01 0.001" solref="0.01 1" condim="4"/>
    </body>"""
        sponge_body = ""
    elif obj.kind == "sponge":
        object_body = ""
        # The sponge hangs between the pads on a vertical spring slide: wiping pushes it up relative to the
        # fingers (what the gel sees as the sponge edge moving), with force k_sponge * displacement.
        sponge_body = f"""
        <body name="object" pos="0 0 {-FINGER_LENGTH + 0.003 - 0.004}">
          <joint name="sponge_slide" type="slide" axis="0 0 1" stiffness="400" damping="6"
                 range="-0.002 0.03" limited="true"/>
          <geom name="object" type="box" size="{hx} {hy} {hz}" mass="{obj.mass}" rgba="{obj.rgba}"
                friction="{obj.friction} 0.01 0.001" solref="0.01 1" contype="4" conaffinity="1"/>
        </body>"""
    else:
        raise ValueError(f"ObjectSpec.kind must be 'box' or 'sponge'. Got {obj.kind!r}")
    plate_body = ""
    if plate is not None:
        px, py, pz = plate
        plate_body = f"""
    <body name="plate" pos="0 0 {pz}">
      <geom name="plate" type="box" size="{px} {py} {pz}" rgba="0.92 0.92 0.95 1" friction="0.3 0.01 0.001"
            solref="0.01 1"/>
    </body>"""
    wrist_cam = (
        '<camera name="wrist" mode="fixed" pos="0.0 0.06 0.02" xyaxes="-1 0 0 0 -0.55 0.83" fovy="70"/>'
        if wrist
        else ""
    )
    # Pads collide with the sponge only through explicit frictionless pairs (condim 1): the squeeze must
    # not resist the sponge's vertical spring slide.
    pairs = ""
    if obj.kind == "sponge":
        pairs = """
  <contact>
    <pair geom1="left_pad" geom2="object" condim="1" solref="0.01 1"/>
    <pair geom1="right_pad" geom2="object" condim="1" solref="0.01 1"/>
  </contact>"""
    return f"""<mujoco model="lvtg_sim">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <map znear="0.001" zfar="5"/>
    <global offwidth="256" offheight="256"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.5 0.45" rgb2="0.5 0.45 0.4"
             width="64" height="64"/>
    <material name="table" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light pos="0 -0.3 0.8" dir="0 0.3 -1" diffuse="0.8 0.8 0.8" castshadow="false"/>
    <geom name="table" type="plane" size="0.5 0.5 0.01" material="table"/>
    <!-- 30 deg off the jaws' plane, looking at the grasp: the fingers close along y, so a camera looking
         along y (as this one did) sees a 5 mm y error, the margin between a grasp and landing a finger on the
         box, as under a pixel of depth; from here it shows as the box's place between the two fingers. -->
    <camera name="front" pos="0.346 -0.2 0.22" xyaxes="0.5 0.866 0 -0.355 0.205 0.912" fovy="40"/>
    {object_body}
    {plate_body}
    <body name="hand_x" pos="0 0 {HAND_START_Z}" gravcomp="1">
      <joint name="hand_x" type="slide" axis="1 0 0" range="-0.15 0.15" armature="0.5"/>
      <geom type="box" size="0.001 0.001 0.001" group="3" contype="0" conaffinity="0" mass="0.2"/>
      <body name="hand_y" gravcomp="1">
        <joint name="hand_y" type="slide" axis="0 1 0" range="-0.15 0.15" armature="0.5"/>
        <geom type="box" size="0.001 0.001 0.001" group="3" contype="0" conaffinity="0" mass="0.2"/>
        <body name="hand" gravcomp="1">
          <joint name="hand_z" type="slide" axis="0 0 1" range="-0.16 0.1" armature="0.5"/>
          <geom name="palm" type="box" size="0.03 0.035 0.01" pos="0 0 0.01" group="1" contype="2"
                conaffinity="1" rgba="0.3 0.3 0.33 1" mass="0.3"/>
          {wrist_cam}
          {_finger("left", 1)}
          {_finger("right", -1)}
          {sponge_body}
        </body>
      </body>
    </body>
  </worldbody>
  {pairs}
  <actuator>
    <position name="hand_x" joint="hand_x" kp="3000" dampratio="1" ctrlrange="-0.15 0.15"/>
    <position name="hand_y" joint="hand_y" kp="3000" dampratio="1" ctrlrange="-0.15 0.15"/>
    <position name="hand_z" joint="hand_z" kp="3000" dampratio="1" ctrlrange="-0.16 0.1"/>
    <position name="left_motor" joint="left_motor" kp="30000" dampratio="1" ctrlrange="0 {MAX_OPENING}"/>
    <position name="right_motor" joint="right_motor" kp="30000" dampratio="1" ctrlrange="0 {MAX_OPENING}"/>
  </actuator>
  <sensor>
    <touch name="left_touch" site="left_pad_site"/>
    <touch name="right_touch" site="right_pad_site"/>
  </sensor>
</mujoco>
"""
