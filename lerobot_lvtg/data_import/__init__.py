"""Bringing existing visuo-tactile recordings into LeRobot: ROS bag and ACT-style HDF5 importers, and
a tactile inspector (`lvtg-import-rosbag`, `lvtg-import-hdf5`, `lvtg-inspect`).

Submodules are imported on use (they pull in `rosbags`, `h5py` and LeRobot's dataset writer).
"""

from lerobot_lvtg.data_import.errors import DataImportError

__all__ = ["DataImportError"]
