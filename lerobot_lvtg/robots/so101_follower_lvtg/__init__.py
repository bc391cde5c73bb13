"""`so101_follower_lvtg`: the SO-101 follower arm with two LVTG fingers.

Only the config is imported here (cheap, no motor SDK); LeRobot's `make_device_from_device_class` finds
`SO101FollowerLVTG` in `so101_follower_lvtg.py` from the config module name (`config_xxx` -> `xxx`).
"""

from lerobot_lvtg.robots.so101_follower_lvtg.config_so101_follower_lvtg import SO101FollowerLVTGConfig

__all__ = ["SO101FollowerLVTGConfig"]
