"""Make the camera tests' source builders (`tests/cameras/lvtg_test_sources.py`) importable here too."""

import sys
from pathlib import Path

_CAMERA_TESTS = str(Path(__file__).parents[1] / "cameras")
if _CAMERA_TESTS not in sys.path:
    sys.path.insert(0, _CAMERA_TESTS)
