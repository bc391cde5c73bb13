"""The `lvtg` LeRobot camera: an LVTG tactile finger with its calibration applied in the capture thread.

LeRobot's `make_device_from_device_class` finds `LVTGCamera` here, next to `LVTGCameraConfig`.
"""

from lerobot_lvtg.cameras.lvtg.camera_lvtg import LVTGCamera
from lerobot_lvtg.cameras.lvtg.configuration_lvtg import LVTGCameraConfig, TactileOutput
from lerobot_lvtg.cameras.lvtg.push_source import PushChannel, open_push_channel

__all__ = ["LVTGCamera", "LVTGCameraConfig", "PushChannel", "TactileOutput", "open_push_channel"]
