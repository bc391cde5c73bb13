"""The simulated LVTG benchmark (MuJoCo, CPU only): three touch-dependent tasks, simulated LVTG fingers,
scripted experts, the gym env, and the LeRobot env / robot / teleoperator configs.

Only the configuration modules are imported here (they are cheap); MuJoCo loads with `lerobot_lvtg.sim.env`.
"""

from lerobot_lvtg.sim.config_lvtg_sim_robot import LVTGSimRobotConfig
from lerobot_lvtg.sim.config_lvtg_sim_scripted import LVTGSimScriptedConfig
from lerobot_lvtg.sim.configuration_lvtg_sim import LVTGSimEnvConfig
from lerobot_lvtg.sim.constants import SIM_TASKS

__all__ = ["LVTGSimEnvConfig", "LVTGSimScriptedConfig", "LVTGSimRobotConfig", "SIM_TASKS"]
