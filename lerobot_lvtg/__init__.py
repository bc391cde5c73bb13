"""lerobot_lvtg: the LVTG visuo-tactile gripper as a LeRobot plugin.

Importing this package registers every config type it provides with LeRobot's registries (policy
`act_lvtg`, camera `lvtg`, robots with LVTG fingers, the tactile processor steps and the simulated env).
Only configuration modules are imported here; modeling code and heavy dependencies (MuJoCo) load lazily
through LeRobot's own factories, as LeRobot does for its built-in types.
"""

try:
    import lerobot  # noqa: F401
except ImportError as e:  # pragma: no cover - exercised in a subprocess test
    raise ImportError(
        "lerobot_lvtg is a LeRobot plugin and needs `lerobot` (0.6.x) installed: "
        "pip install 'lerobot[training]>=0.6.1,<0.7'"
    ) from e

__version__ = "0.1.0"

# Registering modules, one per capability: configuration modules only, so the import stays cheap.
# isort: off
from lerobot_lvtg.tactile import processor_tactile  # noqa: E402, F401  (processor step lvtg_tactile_enhance)
from lerobot_lvtg.tactile import frame_check  # noqa: E402, F401  (processor step lvtg_tactile_frame_check)
from lerobot_lvtg.cameras.lvtg import configuration_lvtg  # noqa: E402, F401  (camera lvtg)
from lerobot_lvtg.robots.so101_follower_lvtg import config_so101_follower_lvtg  # noqa: E402, F401
from lerobot_lvtg.encoder import configuration_lvtg_encoder  # noqa: E402, F401
from lerobot_lvtg.policies.act_lvtg import configuration_act_lvtg  # noqa: E402, F401  (policy act_lvtg)
from lerobot_lvtg.sim import configuration_lvtg_sim  # noqa: E402, F401  (env lvtg_sim)
from lerobot_lvtg.sim import config_lvtg_sim_robot, config_lvtg_sim_scripted  # noqa: E402, F401
# isort: on

__all__ = ["__version__"]
