"""`act_lvtg`: LeRobot's ACT with a tactile branch (the LVTG paper's policy).

Importing this package registers the config type and the light `lvtg_keep_raw_inputs` processor step
(needed to load a saved pipeline); the modeling and processor modules are imported lazily by LeRobot's
factory (`policies/factory.py`), as LeRobot does for its own policies.
"""

from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig
from lerobot_lvtg.policies.act_lvtg.steps_act_lvtg import KeepRawInputsStep

__all__ = ["ACTLVTGConfig", "KeepRawInputsStep"]
