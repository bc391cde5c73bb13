"""LeRobot policies provided by lerobot_lvtg."""
