"""The three simulated LVTG tasks, each modelled on one of the paper's, with hidden per-episode physics.

=================  ==========================================  =====================================
task               paper counterpart                           what only touch reveals
=================  ==========================================  =====================================
``fragile_grasp``  fragile cup / potato chip grasp-and-lift     finger stiffness -> grip force; breaks
                                                               above ``F_break``, slips below mg/2mu
``wipe``           plate wiping                                pad force on a plate of hidden height
                                                               and tilt; must stay in a force window
``pour``           bottle pouring (shifting load)              liquid poured into the held cup makes a
                                                               fixed grip slip; too tight crushes it
=================  ==========================================  =====================================

Each task samples its hidden parameters from the episode's generator, applies them to the compiled model
(geoms are only ever shrunk below their compiled size: MuJoCo fixes collision bounds at compile time), checks for damage
on every physics substep, and reports per-step events. The scripted experts and touch-blind baselines
live in `lerobot_lvtg.sim.experts`.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np

from lerobot_lvtg.sim.constants import SIM_TASK_EPISODE_LENGTH, check_task
from lerobot_lvtg.sim.physics import Physics
from lerobot_lvtg.sim.scene import FINGER_LENGTH, FINGER_MASS, HAND_START_Z, PAD_HEIGHT, ObjectSpec

OPEN = 0.026  # gripper motor half-opening at the start of an episode
PAD_Z = -FINGER_LENGTH + PAD_HEIGHT / 2 + 0.003  # pad centre in the hand frame
SLIP_STEP = 0.001  # object motion along the pads per control step (25 mm/s) counted as a slip event (m)
DROP_DRIFT = 0.01  # drift relative to the hand that fails a grasp (m)


@dataclass
class Events:
    """Per-step outcome of a task (copied into the env's `info`)."""

    success: bool = False
    failed: bool = False
    slip: bool = False
    damage: bool = False
    reason: str = ""


@dataclass
class EpisodeState:
    """Mutable per-episode bookkeeping shared by a task's checks (reset every episode)."""

    step: int = 0
    broken: bool = False
    damage_pending: bool = False
    grasped: bool = False
    rel0: np.ndarray | None = None
    prev_rel: np.ndarray | None = None
    slipping: bool = False
    slip_count: int = 0
    damage_count: int = 0
    hold_steps: int = 0
    extra: dict = field(default_factory=dict)


class SimTask(abc.ABC):
    """Base class: a scene, hidden parameters, per-substep damage checks and per-step events."""

    name: str = ""
    description: str = ""
    max_steps: int = 150
    object_spec: ObjectSpec
    plate: tuple[float, float, float] | None = None

    def __init__(self, physics: Physics):
        self.physics = physics
        self.params: dict[str, float] = {}
        self.state = EpisodeState()

    # Overridden by tasks ---------------------------------------------------------------------------

    @abc.abstractmethod
    def sample(self, rng: np.random.Generator) -> dict[str, float]:
        """Hidden parameters of one episode."""

    @abc.abstractmethod
    def apply(self, params: dict[str, float]) -> None:
        """Write the parameters into the model and set the initial state (after `physics.reset()`)."""

    def substep(self, physics: Physics) -> None:  # noqa: B027 - optional hook
        """Runs after every physics substep (damage checks)."""

    @abc.abstractmethod
    def evaluate(self) -> Events:
        """Events of the control step that just ended."""

    def before_step(self) -> None:  # noqa: B027 - optional hook
        """Runs before each control step (time-varying physics, e.g. the poured load)."""

    # Shared ----------------------------------------------------------------------------------------

    def reset(self, rng: np.random.Generator, params: dict[str, float] | None = None) -> dict[str, float]:
        self.state = EpisodeState()
        self.params = dict(params) if params is not None else self.sample(rng)
        self.physics.reset()
        self.apply(self.params)
        self.physics.forward()
        return self.params

    def set_finger_stiffness(self, k: float) -> None:
        """Hidden finger (gel + finger compliance) stiffness; damping kept near critical for every k."""
        p = self.physics
        for side in ("left", "right"):
            j = p.jnt[f"{side}_flex"]
            p.model.jnt_stiffness[j] = k
            p.model.dof_damping[p.vadr[f"{side}_flex"]] = 2.0 * 0.8 * np.sqrt(k * (FINGER_MASS + 0.002))

    def track_grasp(self, events: Events) -> None:
        """Slip bookkeeping of a held object: slip events and the drop failure."""
        p, s = self.physics, self.state
        normal = p.pad_normal_forces()
        rel = p.object_pos() - p.hand_pos()
        if not s.grasped and normal.min() > 0.05:
            s.grasped = True
            s.rel0 = rel.copy()
            s.prev_rel = rel.copy()
            return
        if not s.grasped:
            return
        # Slip is motion along the pad surfaces (world x and z); y is the closing direction, in which the
        # object is merely centred between the pads.
        moved = float(np.linalg.norm((rel - s.prev_rel)[[0, 2]]))
        slipping = moved > SLIP_STEP and normal.max() > 0.01
        if slipping and not s.slipping:
            s.slip_count += 1
            events.slip = True
        s.slipping = slipping
        s.prev_rel = rel.copy()
        if float(np.linalg.norm(rel - s.rel0)) > DROP_DRIFT:
            events.failed = True
            events.reason = "slip"

    def mark_broken(self) -> None:
        s = self.state
        if not s.broken:
            s.broken = True
            s.damage_pending = True
            s.damage_count += 1
            self.physics.model.geom_rgba[self.physics.object_geom] = [0.35, 0.2, 0.1, 1.0]

    def pop_damage(self, events: Events) -> None:
        if self.state.damage_pending:
            self.state.damage_pending = False
            events.damage = True
            events.failed = True
            events.reason = "damage"


class GraspLiftTask(SimTask):
    """Shared structure of the grasp-and-lift tasks: a box of hidden width placed at a random spot, hidden
    finger stiffness, breaking above `F_BREAK` on any physics substep, success after `HOLD` steps lifted
    `LIFT` above the table (plus whatever `holding` adds) without slipping away.

    Subclasses set the class constants and may draw extra hidden parameters (`sample_extra`), change the
    model further (`apply_extra`) and add success conditions (`holding`).
    """

    F_BREAK: float
    LIFT: float
    HOLD = 20
    WIDTH_RANGE: tuple[float, float]
    RGBA: tuple[float, float, float, float]
    GRASP_CLEARANCE: float  # pad top above the box top at the grasp height (m): the box edge shows in touch

    def sample(self, rng):
        params = {
            "x": float(rng.uniform(-0.03, 0.03)),
            "y": float(rng.uniform(-0.03, 0.03)),
            "width": float(rng.uniform(*self.WIDTH_RANGE)),
            "stiffness": float(np.exp(rng.uniform(np.log(250.0), np.log(1500.0)))),
        }
        params.update(self.sample_extra(rng))  # drawn after the shared ones: the same episodes per seed
        params["f_break"] = self.F_BREAK
        return params

    def sample_extra(self, rng: np.random.Generator) -> dict[str, float]:
        """Hidden parameters beyond the shared ones (none by default)."""
        return {}

    def apply(self, params):
        p = self.physics
        p.model.geom_size[p.object_geom][1] = params["width"] / 2
        p.model.geom_rgba[p.object_geom] = list(self.RGBA)
        self.apply_extra(params)
        self.set_finger_stiffness(params["stiffness"])
        hz = self.object_spec.half_size[2]
        adr = p.model.jnt_qposadr[p.model.body_jntadr[p.object_body]]
        p.data.qpos[adr : adr + 7] = [params["x"], params["y"], hz, 1, 0, 0, 0]
        p.set_hand(0.0, 0.0, 0.0, OPEN)

    def apply_extra(self, params: dict[str, float]) -> None:  # noqa: B027 - optional hook
        """Further model changes of a subclass (after the width, before the stiffness)."""

    def substep(self, physics):
        if not self.state.broken and physics.pad_normal_forces().max() > self.params["f_break"]:
            self.mark_broken()

    def grasp_height(self) -> float:
        """hand_z joint value that puts the pad top `GRASP_CLEARANCE` above the box top."""
        pad_top = PAD_Z + PAD_HEIGHT / 2
        return 2 * self.object_spec.half_size[2] + self.GRASP_CLEARANCE - pad_top - HAND_START_Z

    def holding(self) -> bool:
        """Extra condition for a lifted step to count towards success (none by default)."""
        return True

    def evaluate(self):
        ev = Events()
        self.pop_damage(ev)
        if ev.failed:
            return ev
        self.track_grasp(ev)
        if ev.failed:
            return ev
        s = self.state
        lifted = self.physics.object_pos()[2] - self.object_spec.half_size[2] >= self.LIFT
        s.hold_steps = s.hold_steps + 1 if (lifted and self.holding()) else 0
        if s.hold_steps >= self.HOLD:
            ev.success = True
        return ev


class FragileGraspTask(GraspLiftTask):
    """Grasp a fragile box and lift it: it breaks if either pad's normal force exceeds `F_break` on any
    physics substep, and slips out below the holding force (about mg/2mu = 0.92 N). The finger stiffness
    (logU[250, 1500] N/m) and the box width (U[28, 44] mm) are hidden, so the force reached for a given
    grip command is unknown without touch. Success: not broken, lifted >= 6 cm for 20 steps, drift < 1 cm.
    """

    name = "fragile_grasp"
    description = "Grasp the fragile box without crushing it and lift it."
    max_steps = SIM_TASK_EPISODE_LENGTH[name]
    object_spec = ObjectSpec(kind="box", half_size=(0.009, 0.022, 0.03), mass=0.15)
    F_BREAK = 2.5
    LIFT = 0.06
    WIDTH_RANGE = (0.028, 0.044)
    RGBA = (0.85, 0.45, 0.2, 1.0)
    GRASP_CLEARANCE = 0.008


class WipeTask(SimTask):
    """Wipe a plate with a sponge held in the gripper, keeping the wiping force in [1, 3] N along the whole
    stroke. The plate's height (+-8 mm) and tilt (+-0.05 rad along the stroke) are hidden; the sponge sits
    on a spring slide between the gel pads (400 N/m), so the force shows in touch as the sponge edge moving
    up the gel. Damage: more than 5 N on the plate. Slip events: losing contact during the stroke.
    Success: >= 90% of the stroke's steps inside the force window and no damage.
    """

    name = "wipe"
    description = "Wipe the plate with the sponge, pressing neither too lightly nor too hard."
    max_steps = SIM_TASK_EPISODE_LENGTH[name]
    object_spec = ObjectSpec(
        kind="sponge", half_size=(0.015, 0.0125, 0.015), mass=0.02, rgba="0.95 0.85 0.2 1"
    )
    plate = (0.1, 0.07, 0.015)
    SPONGE_K = 400.0
    FORCE_WINDOW = (1.0, 3.0)
    F_DAMAGE = 5.0
    STROKE = (-0.06, 0.06)  # hand x along the stroke
    STROKE_STEPS = 80
    NOMINAL_TOP = 0.03
    QUALITY = 0.9
    END_TOLERANCE = 0.003  # the stroke ends when the hand is this close to its end (it lags its target)

    def sample(self, rng):
        return {
            "height": float(rng.uniform(-0.008, 0.008)),
            "tilt": float(rng.uniform(-0.05, 0.05)),
            "plate_y": float(rng.uniform(-0.02, 0.02)),
        }

    def apply(self, params):
        p = self.physics
        m = p.model
        m.body_pos[p.plate_body] = [
            0.0,
            params["plate_y"],
            self.NOMINAL_TOP - self.plate[2] + params["height"],
        ]
        half = params["tilt"] / 2
        m.body_quat[p.plate_body] = [np.cos(half), 0.0, np.sin(half), 0.0]
        m.jnt_stiffness[p.sponge_joint] = self.SPONGE_K
        self.set_finger_stiffness(800.0)
        # The sponge is already pinched: motors 1 mm inside its faces (0.8 N grip).
        grip = self.object_spec.half_size[1] - 0.001
        p.set_hand(self.STROKE[0], params["plate_y"], -0.03, grip)
        for side in ("left", "right"):
            p.data.qpos[p.qadr[f"{side}_flex"]] = 0.001
        self.state.extra.update(in_window=0, stroke_steps=0, contact=False)

    def sponge_bottom_offset(self) -> float:
        """Height of the sponge's bottom face below the hand body at rest (m)."""
        p = self.physics
        m = p.model
        return -(m.body_pos[p.object_body][2] - self.object_spec.half_size[2])

    def wipe_force(self) -> float:
        """Force the sponge presses on the plate, N: its spring force plus its weight (quasi-static). The
        instantaneous contact force chatters between box corners on a tilted plate; the spring does not."""
        return self.SPONGE_K * self.sponge_displacement() + self.object_spec.mass * 9.81

    def sponge_displacement(self) -> float:
        """How far the sponge sits up its slide (m; -mg/k when hanging free): what the gel sees as the edge
        moving."""
        return float(self.physics.data.qpos[self.physics.model.jnt_qposadr[self.physics.sponge_joint]])

    def substep(self, physics):
        if not self.state.broken and self.wipe_force() > self.F_DAMAGE:
            self.mark_broken()

    def evaluate(self):
        ev = Events()
        self.pop_damage(ev)
        if ev.failed:
            return ev
        s, ex = self.state, self.state.extra
        force = self.wipe_force()
        x = float(self.physics.data.qpos[self.physics.qadr["hand_x"]])
        # The stroke is the hand's travel across [STROKE[0] + 5 mm, STROKE[1]] (judged where it is).
        if self.STROKE[0] + 0.005 <= x <= self.STROKE[1] and force > 0.05:
            ex["stroke_started"] = True
        if ex.get("stroke_started") and not ex.get("stroke_done"):
            ex["stroke_steps"] += 1
            lo, hi = self.FORCE_WINDOW
            ex["in_window"] += int(lo <= force <= hi)
            contact = force > 0.2
            if ex["contact"] and not contact:
                s.slip_count += 1
                ev.slip = True
            ex["contact"] = contact
            if x >= self.STROKE[1] - self.END_TOLERANCE:
                ex["stroke_done"] = True
        if ex.get("stroke_done"):
            quality = ex["in_window"] / max(1, ex["stroke_steps"])
            ex["quality"] = quality
            if quality >= self.QUALITY:
                ev.success = True
            else:
                ev.failed = True
                ev.reason = "force_window"
        return ev


class PourTask(GraspLiftTask):
    """Hold a cup while liquid is poured into it: the load grows from 60 g to a hidden 250-400 g, starting at
    a hidden time, and its centre of mass shifts sideways, so a grip that held the empty cup slips; a grip
    tight enough for the full cup from the start crushes it for stiff fingers (`F_break` = 4 N). Finger
    stiffness is hidden as in `fragile_grasp`. Success: lifted, not crushed, drift < 1 cm, 20 steps after
    the pour ends.
    """

    name = "pour"
    description = "Hold the cup steady while it is being filled."
    max_steps = SIM_TASK_EPISODE_LENGTH[name]
    object_spec = ObjectSpec(kind="box", half_size=(0.012, 0.018, 0.035), mass=0.06, rgba="0.3 0.55 0.85 1")
    F_BREAK = 4.0
    LIFT = 0.05
    WIDTH_RANGE = (0.030, 0.036)
    RGBA = (0.3, 0.55, 0.85, 1.0)
    GRASP_CLEARANCE = 0.006
    EMPTY_MASS = 0.06
    POUR_STEPS = 30

    def sample_extra(self, rng):
        return {
            "full_mass": float(rng.uniform(0.25, 0.40)),
            "pour_start": float(rng.integers(85, 101)),
            "com_shift": float(rng.uniform(-0.008, 0.008)),
        }

    def apply_extra(self, params):
        m = self.physics.model
        self._base_inertia = getattr(self, "_base_inertia", m.body_inertia[self.physics.object_body].copy())
        self._set_load(0.0)

    def _set_load(self, fraction: float) -> None:
        p, prm = self.physics, self.params
        mass = self.EMPTY_MASS + fraction * (prm["full_mass"] - self.EMPTY_MASS)
        p.model.body_mass[p.object_body] = mass
        p.model.body_inertia[p.object_body] = self._base_inertia * mass / self.EMPTY_MASS
        p.model.body_ipos[p.object_body] = [fraction * prm["com_shift"], 0.0, -0.01 * fraction]

    def before_step(self):
        t = self.state.step - self.params["pour_start"]
        self._set_load(float(np.clip(t / self.POUR_STEPS, 0.0, 1.0)))

    def holding(self) -> bool:
        """Only the steps after the pour has ended count."""
        return self.state.step >= self.params["pour_start"] + self.POUR_STEPS


TASKS: dict[str, type[SimTask]] = {t.name: t for t in (FragileGraspTask, WipeTask, PourTask)}


def task_class(name: str) -> type[SimTask]:
    """The task class for a name, with an error listing the valid names."""
    return TASKS[check_task(name)]
