"""Shared pieces of the sim tests."""

import numpy as np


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
