"""The sim fingers' shipped tactile calibrations (`lerobot_lvtg.sim.fingers.sim_finger_calibration`)."""
