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
# cameras: the `lvtg` camera
# robots: robot configs with LVTG fingers
# encoder: the contrastive visuo-tactile encoder config
# policies: `act_lvtg`
# sim: the simulated benchmark env, robot and teleoperator configs

__all__ = ["__version__"]
