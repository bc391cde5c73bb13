# Recording config: Lebai arm (e.g. the LM3) with two LVTG fingers, teleoperated from a phone/VR
# browser through the `teleop` package.
#
# The Lebai driver is not part of lerobot_lvtg: it is Lebai's published LeRobot plugin `lerobot_lebai`
# (PyPI, v0.0.3 checked; robot type `lerobot_lebai`, any Lebai arm reachable through `lebai-sdk` at
# `ip`:`port`; it does not name the LM3 specifically). Its distribution name does not start with a
# prefix LeRobot scans (`lerobot_robot_...`), so load it with `--robot.discover_packages_path`.
# The teleoperator is the published `lerobot_teleoperator_teleop` plugin (v0.0.2 checked), discovered by name.
#
#   pip install lerobot_lebai lerobot_teleoperator_teleop
#   lvtg-record --config_path=configs/robot/lebai_lm3_lvtg.yaml \
#       --robot.discover_packages_path=lerobot_lebai \
#       --dataset.repo_id=$HF_USER/lvtg_lebai --dataset.single_task="Insert the peg"
robot:
  type: lerobot_lebai
  id: lvtg_lebai
  ip: 192.168.1.184
  port: 3031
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
  type: lerobot_teleoperator_teleop
  id: lvtg_lebai_teleop
  port: "4443"
  host: 0.0.0.0
dataset:
  repo_id: your_hf_user/lvtg_lebai
  single_task: Pick up the object
  fps: 30
  episode_time_s: 30
  reset_time_s: 10
  num_episodes: 50
  video: true
  push_to_hub: false
play_sounds: false
