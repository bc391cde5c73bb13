# Recording config: AgileX Piper (the arm of COBOT Magic, the paper's platform) with two LVTG fingers,
# teleoperated with a Piper leader arm.
#
# The Piper driver is not part of lerobot_lvtg: it is the published LeRobot plugin
# `lerobot_robot_wego_piper` (PyPI, v0.3.1 checked; import name `lerobot_robot_piper`, robot type
# `piper_follower`, teleop type `piper_leader`, CAN bus via piper_sdk). LeRobot discovers it by its name.
#
#   pip install lerobot_robot_wego_piper
#   lvtg-record --config_path=configs/robot/piper_lvtg.yaml \
#       --dataset.repo_id=$HF_USER/lvtg_piper --dataset.single_task="Wipe the plate"
#
# The plugin's robot has no tactile fields, so the fingers are plain `lvtg` cameras in `cameras`
# (camera names tactile_left / tactile_right, as everywhere in lerobot_lvtg).
robot:
  type: piper_follower
  id: lvtg_piper
  port: can0
  cameras:
    front:
      type: opencv
      index_or_path: 0
      width: 640
      height: 480
      fps: 30
    tactile_left:
      type: lvtg
      index_or_path: /dev/video2
      width: 640
      height: 480
      fps: 30
      fourcc: MJPG
      calibration_path: calib/tactile_left.json
      output: rectified
    tactile_right:
      type: lvtg
      index_or_path: /dev/video4
      width: 640
      height: 480
      fps: 30
      fourcc: MJPG
      calibration_path: calib/tactile_right.json
      output: rectified
teleop:
  type: piper_leader
  id: lvtg_piper_leader
  port: can1
dataset:
  repo_id: your_hf_user/lvtg_piper
  single_task: Pick up the object
  fps: 30
  episode_time_s: 30
  reset_time_s: 10
  num_episodes: 50
  video: true
  push_to_hub: false
play_sounds: false
