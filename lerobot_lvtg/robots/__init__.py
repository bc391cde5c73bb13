"""LeRobot robots with LVTG tactile fingers."""
