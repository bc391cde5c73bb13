"""Alias module so that stock LeRobot finds this plugin with no extra flags.

LeRobot's `register_third_party_plugins()` (lerobot/utils/import_utils.py) imports every installed
distribution whose metadata Name starts with `lerobot_policy_` (or `lerobot_camera_`, ...) as a module of
exactly that name. Our distribution is `lerobot_policy_lvtg`, so this module must exist; importing the
real package registers every policy, camera, robot, processor step and env type it provides. In a LeRobot
command it also makes this plugin's argument errors end in one line naming the reason (exit status 2).
"""

import lerobot_lvtg  # noqa: F401
from lerobot_lvtg.utils.errors import install_lerobot_cli_excepthook

# `lerobot-train --policy.type=act_lvtg --policy.tactile_mode=rawr`: the reason as the last line, exit 2.
install_lerobot_cli_excepthook()
