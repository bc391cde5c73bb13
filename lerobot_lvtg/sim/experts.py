"""Scripted controllers for the sim tasks: a touch-reading expert and the best touch-blind strategy.

The experts are privileged scripts: they know where the object is to within a few millimetres, as a good
vision system would, and correct the rest by touch. The *force* they regulate comes only from touch: the pad
normal/shear forces and the sponge displacement, which are exactly what the simulated gel images encode
(imprint darkness ~ sqrt(F), imprint drag ~ shear, the sponge edge moving up the gel). The touch-blind
baselines get the exact object positions, and even the true object width, but must commit to a fixed squeeze
or pressing depth: `tune_blind` picks the best such constant over a grid on tuning seeds disjoint from the
evaluation seeds.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from lerobot_lvtg.sim.scene import HAND_START_Z
from lerobot_lvtg.sim.tasks import OPEN, FragileGraspTask, PourTask, SimTask, WipeTask

REACH_STEPS = 15
DESCEND_STEPS = 15
FAST_CLOSE = 0.0015  # m per step, far from the object
SLOW_ZONE = 0.003  # slow down this far before the (visible) object face: impacts break fragile objects
COMMAND_TOLERANCE = 1e-6  # m: well above the float32 rounding of a command (about 1e-9 m at 2 cm)


class Controller(abc.ABC):
    """Base: produces absolute targets [x, y, z, grip] from the task's state each step."""

    def __init__(self, task: SimTask, rng: np.random.Generator | None = None):
        self.task = task
        self.rng = rng if rng is not None else np.random.default_rng(0)

    @abc.abstractmethod
    def reset(self) -> None:
        """Called after the task's reset."""

    @abc.abstractmethod
    def act(self) -> np.ndarray:
        """The next absolute target [x, y, z, grip], float32 (4,)."""

    def take_over(self, executed: np.ndarray) -> None:
        """Adopt `executed`, the command another controller (a policy) ran on the previous step, as this
        controller's own, so that the next `act()` is what it would command taking over in this state.

        This is how an expert labels the states a policy visits (DAgger). The experts override it.
        """
        raise TypeError(f"{type(self).__name__} cannot take over from another controller")


class _GraspLiftScript(Controller):
    """Reach, descend, close, lift: the shared structure of the grasping tasks' controllers.

    `position_error` (m) makes the script's estimates of the object's y, the jaws' closing axis, and of its
    faces wrong by up to that much, drawn per episode, as any vision system's estimates are. The script knows
    its own precision: it starts closing slowly `position_error` earlier than `SLOW_ZONE` before the face it
    believes in, so it never meets the object at full speed (at 1.5 mm per step a stiff finger adds more
    than 2 N in one step). `centre_by_touch` then re-centres the hand on the object while closing: the pad
    that presses harder is the one nearer the object, so the hand moves toward it (as a compliant wrist
    would), and while the pads differ by more than `CENTRE_HOLD` the jaws stop closing. Without it, the
    nearer pad pushes the object along the table while the far one closes in, and the pushing force adds to
    the squeeze: an off-centre grasp crushes a fragile box before the far pad has a hold.
    """

    lift_height = 0.1
    lift_steps = 30
    position_error = 0.0
    centre_by_touch = False
    CENTRE_GAIN = 0.001  # m of hand motion per N of left-right pad force difference, per step
    CENTRE_STEP = 0.0004  # m per step at most
    CENTRE_HOLD = 0.3  # N of left-right difference above which the jaws stop closing until re-centred

    def reset(self):
        self.grip = OPEN
        self.lift_start: int | None = None
        self.lift_z = 0.0  # the height the lift has reached (commanded)
        self.y_error = float(self.rng.uniform(-self.position_error, self.position_error))
        self.face_error = float(self.rng.uniform(-self.position_error, self.position_error))
        self.y_shift = 0.0

    def take_over(self, executed):
        # Reach and descent are timed, the same from any state. While closing, the jaws and the hand's y
        # continue from where they were commanded (touch then decides what comes next). Once the script
        # has decided to lift, the lift continues at its speed from the executed height, and the script
        # keeps the grip it felt the force at: a grip that crept open or squeezed on is labelled back to
        # it. A script that keeps servoing the grip on touch while lifted (`grips_by_touch_when_lifted`)
        # continues from the executed grip then too.
        if self.task.state.step < REACH_STEPS + DESCEND_STEPS:
            return
        if self.lift_start is not None:
            gz = self.task.grasp_height()
            self.lift_z = float(np.clip(executed[2], gz, gz + self.lift_height))
            if not self.grips_by_touch_when_lifted:
                return
        self.grip = float(executed[3])
        self.y_shift = float(executed[1]) - (self.task.params["y"] + self.y_error)

    @abc.abstractmethod
    def close_step(self, normal: np.ndarray) -> bool:
        """One step of closing; return True when the grip is done."""

    def act(self):
        task = self.task
        t = task.state.step
        prm = task.params
        gz = task.grasp_height()
        y = prm["y"] + self.y_error
        if t < REACH_STEPS:
            f = (t + 1) / REACH_STEPS
            return np.array([prm["x"] * f, y * f, 0.0, OPEN], np.float32)
        if t < REACH_STEPS + DESCEND_STEPS:
            f = (t - REACH_STEPS + 1) / DESCEND_STEPS
            return np.array([prm["x"], y, gz * f, OPEN], np.float32)
        normal = task.physics.pad_normal_forces()
        if self.lift_start is None:
            one_sided = False
            if self.centre_by_touch:
                # Pads: (left, right) = (+y, -y) side of the hand.
                imbalance = float(normal[0] - normal[1])
                shift = self.CENTRE_GAIN * imbalance
                self.y_shift += float(np.clip(shift, -self.CENTRE_STEP, self.CENTRE_STEP))
                # One pad pushes the object on its own: re-centre before squeezing any further.
                one_sided = abs(imbalance) > self.CENTRE_HOLD
            if not one_sided and self.close_step(normal):
                self.lift_start = t
                self.lift_z = gz
            z = gz
        else:
            self.hold_step(normal)
            # The decision step counts as the lift's first (its command still at the grasp height).
            rise = (2 if t == self.lift_start + 1 else 1) * self.lift_height / self.lift_steps
            z = self.lift_z = min(gz + self.lift_height, self.lift_z + rise)
        return np.array([prm["x"], y + self.y_shift, z, self.grip], np.float32)

    def approach(self) -> bool:
        """Close fast until the slow zone before the (estimated) object face; True once inside it."""
        slow_from = self.task.params["width"] / 2 + self.face_error + SLOW_ZONE + self.position_error
        # The tolerance: a grip adopted from a float32 command (`take_over`) lands a hair above `slow_from`.
        if self.grip > slow_from + COMMAND_TOLERANCE:
            self.grip = max(slow_from, self.grip - FAST_CLOSE)
            return False
        return True

    def hold_step(self, normal: np.ndarray) -> None:  # noqa: B027 - optional hook
        """Grip adjustment while lifted and holding (none by default)."""

    @property
    def grips_by_touch_when_lifted(self) -> bool:
        """Whether `hold_step` adjusts the grip on touch (then `take_over` adopts the grip while lifted)."""
        return False


class FragileGraspExpert(_GraspLiftScript):
    """Close slowly until the weaker pad feels f* ~ U[1.4, 1.9] N (between mg/2mu and F_break), then lift.

    Its estimate of the object's y is off by up to 3 mm (about a policy's error from a 96 px camera), and it
    re-centres by touch, so its demonstrations show how an off-centre contact is corrected.

    `grip_control` is how the grip follows touch once the jaws are near the box:

    * ``"threshold"``: close 0.3 mm per step below f*/2, 0.15 mm above, stop at f*, and hold that grip
      while lifting, whatever touch then says.
    * ``"servo"``: a proportional force controller on the weaker pad, grip change = `SERVO_GAIN` x
      (f* - force), at most `SERVO_MAX_SQUEEZE` closing and `SERVO_MAX_OPEN` opening per step once both
      pads touch (`SERVO_MAX_CLOSE` before the far pad does); it lifts once the force reaches
      `SERVO_LIFT_FRACTION` of f* and keeps servoing while lifted. Its commands are a smooth function of
      what touch shows: the grip opens when squeezed too hard and closes when the hold weakens, instead of
      stopping on a force target that no camera shows.
    """

    position_error = 0.003
    centre_by_touch = True
    grip_control = "threshold"
    GRIP_CONTROLS = ("threshold", "servo")
    SERVO_GAIN = 0.0005  # m per N of force error, per step: loop gain 0.13-0.75 over the hidden stiffness
    SERVO_MAX_CLOSE = 0.0003  # m per step until the far pad touches
    # m per step once both pads touch. The threshold script's slow phase (0.15 mm) was tried here: policies
    # trained on its demos crushed as many boxes and let more slip than with the full step.
    SERVO_MAX_SQUEEZE = 0.0003
    SERVO_MAX_OPEN = 0.00015  # m per step
    SERVO_LIFT_FRACTION = 0.97
    SERVO_CONTACT = 0.05  # N on the weaker pad: below it, the far pad is not on the box yet

    def reset(self):
        super().reset()
        self.f_target = float(self.rng.uniform(1.4, 1.9))

    def close_step(self, normal):
        if not self.approach():
            return False
        if self.grip_control == "servo":
            self.servo_grip(normal)
            return normal.min() >= self.SERVO_LIFT_FRACTION * self.f_target
        if normal.min() >= self.f_target:
            return True
        self.grip -= 0.0003 if normal.min() < 0.5 * self.f_target else 0.00015
        return False

    def servo_grip(self, normal: np.ndarray) -> None:
        """One step of the proportional force controller on the weaker pad."""
        weaker = float(normal.min())
        if weaker < self.SERVO_CONTACT:
            self.grip -= self.SERVO_MAX_CLOSE
            return
        change = self.SERVO_GAIN * (self.f_target - weaker)
        self.grip -= float(np.clip(change, -self.SERVO_MAX_OPEN, self.SERVO_MAX_SQUEEZE))

    def hold_step(self, normal):
        if self.grip_control == "servo":
            self.servo_grip(normal)

    @property
    def grips_by_touch_when_lifted(self):
        return self.grip_control == "servo"


class FixedSqueezeBlind(_GraspLiftScript):
    """Touch-blind grasp: close to a fixed `squeeze` past the true object faces, slowly near contact."""

    def __init__(self, task, rng=None, squeeze: float = 0.0025):
        super().__init__(task, rng)
        self.squeeze = float(squeeze)

    def close_step(self, normal):
        if not self.approach():
            return False
        target = self.task.params["width"] / 2 - self.squeeze
        if self.grip <= target + 1e-9:
            return True
        self.grip = max(target, self.grip - 0.0003)
        return False


class PourExpert(FragileGraspExpert):
    """Grasp gently (0.9-1.2 N), then tighten as the load grows, capped below F_break.

    * ``"threshold"`` (default): tighten 0.2 mm whenever the shear/normal ratio on a pad passes
      `SLIP_RATIO` (incipient slip, what the gel shows as the imprint dragging down) and no pad is at
      `FORCE_CAP`; the grip never opens.
    * ``"servo"``: the grasp servo of `FragileGraspExpert`, and once lifted a force servo whose target
      follows the shear: each pad should press at least shear / `SLIP_RATIO` (and the grasp's f*), no pad
      more than `FORCE_CAP`. The grip change is `SERVO_GAIN` x the force error, so it opens a grip that
      squeezes past the cap and closes in proportion to how far the hold lags the load: a continuous
      function of the forces the gel shows, instead of a step at a ratio threshold.
    """

    lift_height = 0.08
    lift_steps = 20
    SLIP_RATIO = 0.4  # of shear/normal; friction coefficient 0.8
    FORCE_CAP = 3.4

    def reset(self):
        super().reset()
        self.f_target = float(self.rng.uniform(0.9, 1.2))

    def hold_step(self, normal):
        touch = self.task.physics.touch()
        if self.grip_control == "servo":
            self.servo_hold(touch)
            return
        ratio = float(np.max(touch.shear / np.maximum(touch.normal, 1e-3)))
        if ratio > self.SLIP_RATIO and normal.max() < self.FORCE_CAP:
            self.grip -= 0.0002

    def servo_hold(self, touch) -> None:
        """One step of the lifted force servo (see the class docstring); positive error closes."""
        lacking = float(np.max(touch.shear / self.SLIP_RATIO - touch.normal))
        lacking = max(lacking, self.f_target - float(touch.normal.min()))
        error = min(lacking, self.FORCE_CAP - float(touch.normal.max()))
        self.grip -= float(np.clip(self.SERVO_GAIN * error, -self.SERVO_MAX_OPEN, self.SERVO_MAX_SQUEEZE))

    @property
    def grips_by_touch_when_lifted(self):
        return True  # it tightens from whatever grip it holds


class PourBlind(FixedSqueezeBlind):
    lift_height = 0.08
    lift_steps = 20


class WipeExpert(Controller):
    """Descend until the sponge touches, then stroke across the plate servoing the height so that the force
    read from touch (sponge displacement on the gel x the sponge stiffness) stays at f* ~ U[1.7, 2.3] N."""

    GAIN = 0.6  # fraction of the displacement error corrected per step

    def reset(self):
        self.f_target = float(self.rng.uniform(1.7, 2.3))
        p = self.task.physics
        self.z = float(p.data.qpos[p.qadr["hand_z"]])
        self.x = self.task.STROKE[0]
        self.contact = False
        self.done = False

    def take_over(self, executed):
        # The stroke and the height servo continue from the commanded position; contact and the stroke's
        # end stay the script's own decisions.
        self.x, self.z = float(executed[0]), float(executed[2])

    def act(self):
        task: WipeTask = self.task  # type: ignore[assignment]
        force = task.wipe_force()  # read from the sponge edge's position on the gel
        grip = task.object_spec.half_size[1] - 0.001
        y = task.params["plate_y"]
        if self.done:
            self.z += 0.003
        elif not self.contact:
            self.z -= 0.002
            self.contact = force > 0.3
        else:
            self.z -= self.GAIN * (self.f_target - force) / task.SPONGE_K
            self.x += (task.STROKE[1] - task.STROKE[0]) / task.STROKE_STEPS
            if self.x >= task.STROKE[1]:
                self.x = task.STROKE[1]
                self.done = True
        return np.array([self.x, y, self.z, grip], np.float32)


class WipeBlind(Controller):
    """Touch-blind wiping: press to a fixed depth `press` below the plate's *nominal* height, stroke, lift."""

    def __init__(self, task, rng=None, press: float = 0.005):
        super().__init__(task, rng)
        self.press = float(press)

    def reset(self):
        task: WipeTask = self.task  # type: ignore[assignment]
        p = task.physics
        self.z = float(p.data.qpos[p.qadr["hand_z"]])
        self.z_press = task.NOMINAL_TOP + task.sponge_bottom_offset() - self.press - HAND_START_Z
        self.x = task.STROKE[0]
        self.done = False

    def act(self):
        task: WipeTask = self.task  # type: ignore[assignment]
        grip = task.object_spec.half_size[1] - 0.001
        if self.done:
            self.z += 0.003
        elif self.z > self.z_press + 1e-9:
            self.z = max(self.z_press, self.z - 0.002)
        else:
            self.x += (task.STROKE[1] - task.STROKE[0]) / task.STROKE_STEPS
            if self.x >= task.STROKE[1]:
                self.x = task.STROKE[1]
                self.done = True
        return np.array([self.x, task.params["plate_y"], self.z, grip], np.float32)


EXPERTS: dict[str, type[Controller]] = {
    FragileGraspTask.name: FragileGraspExpert,
    WipeTask.name: WipeExpert,
    PourTask.name: PourExpert,
}

# Tasks whose expert takes `position_error` / `centre_by_touch` (the grasp-and-lift scripts).
GRASP_EXPERT_TASKS = tuple(name for name, cls in EXPERTS.items() if issubclass(cls, _GraspLiftScript))
# Tasks whose expert takes `grip_control`.
GRIP_CONTROL_TASKS = tuple(name for name, cls in EXPERTS.items() if issubclass(cls, FragileGraspExpert))


def grip_control_settings(task: str, grip_control: str | None) -> dict:
    """The `make_expert` settings of a command's `expert_grip_control` option: {} when it is None.

    Raises:
        ValueError: naming the option, for a task whose expert has no grip law to choose or an unknown law.
    """
    if grip_control is None:
        return {}
    if task not in GRIP_CONTROL_TASKS:
        raise ValueError(
            f"`expert_grip_control` applies to the tasks {list(GRIP_CONTROL_TASKS)}; got task {task!r}"
        )
    if grip_control not in FragileGraspExpert.GRIP_CONTROLS:
        raise ValueError(
            f"`expert_grip_control` must be one of {list(FragileGraspExpert.GRIP_CONTROLS)}, got {grip_control!r}"
        )
    return {"grip_control": grip_control}


@dataclass(frozen=True)
class BlindStrategy:
    """A task's touch-blind baseline: its controller, the constant it commits to, and the grid of values
    `tune_blind` searches."""

    controller: type[Controller]
    parameter: str
    grid: tuple[float, ...]


BLIND: dict[str, BlindStrategy] = {
    FragileGraspTask.name: BlindStrategy(
        FixedSqueezeBlind, "squeeze", tuple(np.round(np.arange(0.001, 0.0071, 0.0005), 5))
    ),
    WipeTask.name: BlindStrategy(WipeBlind, "press", tuple(np.round(np.arange(0.002, 0.0161, 0.001), 5))),
    PourTask.name: BlindStrategy(PourBlind, "squeeze", tuple(np.round(np.arange(0.001, 0.0091, 0.0005), 5))),
}


class StaleTouch(Controller):
    """Diagnostic: a controller whose touch readings are refreshed only every `refresh_steps` control steps.

    This is what a policy executing open-loop chunks of N actions perceives. While the wrapped controller
    acts, the physics' touch readings (pad normal forces, contact forces) and the wipe task's force (the
    sponge edge on the gel) return the values cached at the last refresh step; the task's own checks
    (damage, slip, success) always read the true physics. `refresh_steps=1` is the plain controller.
    """

    def __init__(self, inner: Controller, refresh_steps: int):
        if refresh_steps < 1:
            raise ValueError(f"`refresh_steps` must be >= 1, got {refresh_steps}")
        super().__init__(inner.task, inner.rng)
        self.inner = inner
        self.refresh_steps = int(refresh_steps)

    def reset(self):
        self.inner.reset()
        self._cache: dict | None = None

    def take_over(self, executed):
        self.inner.take_over(executed)

    def act(self):
        task, physics = self.task, self.task.physics
        if self._cache is None or task.state.step % self.refresh_steps == 0:
            self._cache = {"pad_normal_forces": physics.pad_normal_forces(), "touch": physics.touch()}
            if isinstance(task, WipeTask):
                self._cache["wipe_force"] = task.wipe_force()
        cache = self._cache
        # Instance attributes shadow the methods for the duration of the inner controller's act().
        physics.pad_normal_forces = lambda: cache["pad_normal_forces"].copy()
        physics.touch = lambda: cache["touch"]
        if "wipe_force" in cache:
            task.wipe_force = lambda: cache["wipe_force"]
        try:
            return self.inner.act()
        finally:
            del physics.pad_normal_forces, physics.touch
            if "wipe_force" in cache:
                del task.wipe_force


def make_expert(
    task: SimTask,
    rng: np.random.Generator | None = None,
    touch_refresh_steps: int = 1,
    *,
    position_error: float | None = None,
    centre_by_touch: bool | None = None,
    grip_control: str | None = None,
) -> Controller:
    """The task's expert; with `touch_refresh_steps` > 1, the `StaleTouch` diagnostic of it.

    `position_error` (m) and `centre_by_touch` replace the grasping experts' own settings (see
    `_GraspLiftScript`): how precise the object's position must be, and what touch re-centring saves.
    `grip_control` replaces the grasping experts' grip law (see `FragileGraspExpert`).
    """
    expert = EXPERTS[task.name](task, rng)
    if grip_control is not None:
        expert.grip_control = grip_control_settings(task.name, grip_control)["grip_control"]
    for name, value in (("position_error", position_error), ("centre_by_touch", centre_by_touch)):
        if value is None:
            continue
        if not isinstance(expert, _GraspLiftScript):
            raise ValueError(f"`{name}` applies to the grasping tasks' experts; {task.name!r}'s has none")
        if name == "position_error" and not 0 <= value < OPEN:
            raise ValueError(f"`position_error` must be in [0, {OPEN}) m, got {value}")
        setattr(expert, name, type(getattr(expert, name))(value))
    return expert if touch_refresh_steps == 1 else StaleTouch(expert, touch_refresh_steps)


def make_blind(task: SimTask, value: float, rng: np.random.Generator | None = None) -> Controller:
    """The task's touch-blind baseline committed to `value` (its squeeze or pressing depth, m)."""
    strategy = BLIND[task.name]
    return strategy.controller(task, rng, **{strategy.parameter: value})
