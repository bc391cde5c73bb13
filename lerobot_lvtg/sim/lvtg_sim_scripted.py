"""The sim's scripted controllers (expert or touch-blind baseline) as a LeRobot `Teleoperator` (type
``lvtg_sim_scripted``)."""

from __future__ import annotations

from typing import Any

from lerobot.teleoperators.teleoperator import Teleoperator

from lerobot_lvtg.sim.config_lvtg_sim_scripted import LVTGSimScriptedConfig
from lerobot_lvtg.sim.lvtg_sim_robot import ACTION_KEYS, connected_sim


class LVTGSimScripted(Teleoperator):
    """Reads the privileged state of the `lvtg_sim` robot with the same id and returns the scripted action.

    The robot need not be connected when this connects (`lerobot-record` connects the teleop first); the
    sim is looked up at the first `get_action`.
    """

    config_class = LVTGSimScriptedConfig
    name = "lvtg_sim_scripted"

    def __init__(self, config: LVTGSimScriptedConfig):
        super().__init__(config)
        self.config = config
        self._connected = False
        self._controller = None
        self._episode = -1

    @property
    def action_features(self) -> dict:
        return dict.fromkeys(ACTION_KEYS, float)

    @property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        """Nothing to calibrate."""

    def configure(self) -> None:
        """Nothing to configure."""

    def connect(self, calibrate: bool = True) -> None:
        self._connected = True

    def get_action(self) -> dict[str, float]:
        from lerobot_lvtg.sim.experts import BLIND
        from lerobot_lvtg.sim.rollout import make_controller

        if not self._connected:
            raise RuntimeError(f"{self} is not connected")
        robot = connected_sim(self.config.id)
        # The robot starts the next episode as soon as one ends, so `robot.episode` is the one to plan for.
        if robot.episode != self._episode:
            value = self.config.blind_value
            if self.config.controller == "blind" and value is None:
                grid = BLIND[robot.env.sim_task.name].grid
                value = grid[len(grid) // 2]
            # Seeded by the episode's env seed, exactly as `lvtg-sim-generate` and `lvtg-sim-eval` build it.
            self._controller = make_controller(robot.env, self.config.controller, robot.episode_seed, value)
            self._controller.reset()
            self._episode = robot.episode
        action = self._controller.act()
        return {k: float(v) for k, v in zip(ACTION_KEYS, action, strict=True)}

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        """The sim expert takes no feedback."""

    def disconnect(self) -> None:
        self._connected = False
        self._controller = None
