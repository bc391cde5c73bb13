"""Shared pieces of the sim tests."""

import numpy as np

from lerobot_lvtg.sim.experts import DESCEND_STEPS, REACH_STEPS


class ReplayPolicy:
    """A stand-in for `SimPolicy`: replays fixed commands (the last one once they run out)."""

    def __init__(self, commands: np.ndarray):
        self.commands = np.asarray(commands, np.float32)

    def reset(self):
        self.t = 0

    def act(self, obs, task_description):
        command = self.commands[min(self.t, len(self.commands) - 1)]
        self.t += 1
        return command.copy()


def first_lift_step(commands: np.ndarray) -> int:
    """The step of a grasp script's first lifted command: the first after the descent above the grasp height."""
    closing = REACH_STEPS + DESCEND_STEPS
    z = np.asarray(commands)[closing:, 2]
    return closing + int(np.flatnonzero(z > z[0] + 1e-6)[0])
