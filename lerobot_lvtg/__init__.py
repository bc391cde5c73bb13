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

# Registering modules, one line per capability (keep these imports cheap).
# tactile: processor steps
from lerobot_lvtg.tactile import processor_tactile  # noqa: F401, E402
# cameras: the `lvtg` camera
from lerobot_lvtg.cameras.lvtg import configuration_lvtg  # noqa: F401, E402
# robots: robot configs with LVTG fingers
from lerobot_lvtg.robots.so101_follower_lvtg import config_so101_follower_lvtg  # noqa: F401, E402
# encoder: the contrastive visuo-tactile encoder config
from lerobot_lvtg.encoder import configuration_lvtg_encoder  # noqa: F401, E402
# policies: `act_lvtg`
from lerobot_lvtg.policies.act_lvtg import configuration_act_lvtg  # noqa: F401, E402
# sim: the simulated benchmark env, robot and teleoperator configs
from lerobot_lvtg.sim import configuration_lvtg_sim, config_lvtg_sim_robot, config_lvtg_sim_expert  # noqa: F401, E402, I001

__all__ = ["__version__"]
