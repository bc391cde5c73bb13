"""The MuJoCo side of the sim: model, data, named indices, the 25 Hz control step and touch readings."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_lvtg.sim.gl import ensure_gl_backend
from lerobot_lvtg.sim.scene import ObjectSpec, build_scene_xml

ensure_gl_backend()  # before MuJoCo picks its OpenGL platform at import

import mujoco  # noqa: E402

SUBSTEPS = 20  # 500 Hz physics (timestep 0.002 in the MJCF)


@dataclass
class Touch:
    """What the two gel pads feel this step (the quantities the tactile image encodes).

    Attributes:
        normal: Normal force on (left, right) pads, N.
        shear_down: Tangential force along world -z on each pad, N (the object pulling down).
        shear: Magnitude of the tangential force on each pad, N.
    """

    normal: np.ndarray
    shear_down: np.ndarray
    shear: np.ndarray


class Physics:
    """A compiled scene with cached ids and helpers shared by the tasks, the env and the experts."""

    def __init__(self, obj: ObjectSpec, plate: tuple[float, float, float] | None = None, wrist: bool = False):
        self.model = mujoco.MjModel.from_xml_string(build_scene_xml(obj, plate=plate, wrist=wrist))
        self.data = mujoco.MjData(self.model)
        m = self.model
        name = mujoco.mj_name2id
        self.jnt = {
            n: name(m, mujoco.mjtObj.mjOBJ_JOINT, n)
            for n in ("hand_x", "hand_y", "hand_z", "left_motor", "right_motor", "left_flex", "right_flex")
        }
        self.qadr = {n: m.jnt_qposadr[j] for n, j in self.jnt.items()}
        self.vadr = {n: m.jnt_dofadr[j] for n, j in self.jnt.items()}
        self.pad_geom = [name(m, mujoco.mjtObj.mjOBJ_GEOM, f"{s}_pad") for s in ("left", "right")]
        self.object_geom = name(m, mujoco.mjtObj.mjOBJ_GEOM, "object")
        self.object_body = name(m, mujoco.mjtObj.mjOBJ_BODY, "object")
        self.hand_body = name(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
        self.plate_body = name(m, mujoco.mjtObj.mjOBJ_BODY, "plate")
        self.plate_geom = name(m, mujoco.mjtObj.mjOBJ_GEOM, "plate")
        self.touch_adr = [
            m.sensor_adr[name(m, mujoco.mjtObj.mjOBJ_SENSOR, f"{s}_touch")] for s in ("left", "right")
        ]
        self.tactile_cam = [name(m, mujoco.mjtObj.mjOBJ_CAMERA, f"{s}_tactile") for s in ("left", "right")]
        self.sponge_joint = name(m, mujoco.mjtObj.mjOBJ_JOINT, "sponge_slide")
        self._f6 = np.zeros(6)

    # State -----------------------------------------------------------------------------------------

    def reset(self) -> None:
        mujoco.mj_resetData(self.model, self.data)

    def set_hand(self, x: float, y: float, z: float, opening: float) -> None:
        """Place the hand and both finger motors (and their servo targets) without dynamics."""
        d = self.data
        for joint, value in (("hand_x", x), ("hand_y", y), ("hand_z", z)):
            d.qpos[self.qadr[joint]] = value
        d.qpos[self.qadr["left_motor"]] = opening
        d.qpos[self.qadr["right_motor"]] = opening
        d.ctrl[:] = [x, y, z, opening, opening]

    def agent_pos(self) -> np.ndarray:
        """Joint state as the robot reports it: hand x, y, z and the gripper *motor* opening (float32 (4,))."""
        q = self.data.qpos
        grip = 0.5 * (q[self.qadr["left_motor"]] + q[self.qadr["right_motor"]])
        return np.array(
            [q[self.qadr["hand_x"]], q[self.qadr["hand_y"]], q[self.qadr["hand_z"]], grip], np.float32
        )

    def hand_pos(self) -> np.ndarray:
        """World position of the hand body (m)."""
        return self.data.xpos[self.hand_body].copy()

    def object_pos(self) -> np.ndarray:
        return self.data.xpos[self.object_body].copy()

    def pad_normal_forces(self) -> np.ndarray:
        """Summed normal force on each pad's site (the touch sensors), N."""
        return np.array([self.data.sensordata[a] for a in self.touch_adr])

    def touch(self) -> Touch:
        """Normal and tangential pad forces from the contact list (mj_contactForce, contact frame)."""
        d = self.data
        normal = np.zeros(2)
        shear_down = np.zeros(2)
        shear = np.zeros(2)
        for i in range(d.ncon):
            c = d.contact[i]
            for side, pad in enumerate(self.pad_geom):
                if pad not in (c.geom1, c.geom2):
                    continue
                mujoco.mj_contactForce(self.model, d, i, self._f6)
                frame = c.frame.reshape(3, 3)
                # The contact force acts on geom2 along +normal (geom1 -> geom2); geom1 feels the opposite.
                world = frame.T @ self._f6[:3]
                on_pad = world if c.geom2 == pad else -world
                tangential = on_pad - (on_pad @ frame[0]) * frame[0]
                normal[side] += abs(self._f6[0])
                # The object pulls the pad surface down <=> the force on the pad points down (-z).
                shear_down[side] += -tangential[2]
                shear[side] += np.linalg.norm(tangential)
        return Touch(normal=normal, shear_down=shear_down, shear=shear)

    def step(self, action: np.ndarray, substep_hook=None) -> None:
        """Apply an absolute target [x, y, z, grip] and advance one control period (SUBSTEPS physics steps).

        `substep_hook(physics)` runs after every physics step (the tasks' break checks).
        """
        lo = self.model.actuator_ctrlrange[:, 0]
        hi = self.model.actuator_ctrlrange[:, 1]
        ctrl = np.array([action[0], action[1], action[2], action[3], action[3]], dtype=np.float64)
        self.data.ctrl[:] = np.clip(ctrl, lo, hi)
        for _ in range(SUBSTEPS):
            mujoco.mj_step(self.model, self.data)
            if substep_hook is not None:
                substep_hook(self)

    def forward(self) -> None:
        mujoco.mj_forward(self.model, self.data)
