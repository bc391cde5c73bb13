"""The simulated LVTG benchmark (MuJoCo, CPU only): three touch-dependent tasks, simulated LVTG fingers,
scripted experts, the gym env, and the LeRobot env / robot / teleoperator configs.

Only the configuration modules are imported here (they are cheap); MuJoCo loads with `lerobot_lvtg.sim.env`.
"""

from lerobot_lvtg.sim.config_lvtg_sim_expert import LVTGSimExpertConfig
from lerobot_lvtg.sim.config_lvtg_sim_robot import LVTGSimRobotConfig
from lerobot_lvtg.sim.configuration_lvtg_sim import SIM_TASK_EPISODE_LENGTH, LVTGSimEnvConfig

SIM_TASKS = tuple(SIM_TASK_EPISODE_LENGTH)

__all__ = ["LVTGSimEnvConfig", "LVTGSimExpertConfig", "LVTGSimRobotConfig", "SIM_TASKS"]
