"""LeRobot cameras provided by lerobot_lvtg."""
