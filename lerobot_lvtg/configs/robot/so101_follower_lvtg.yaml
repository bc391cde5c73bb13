# Recording config: SO-101 follower arm with two LVTG fingers, teleoperated with an SO-101 leader arm.
#
#   lvtg-record --config_path=configs/robot/so101_follower_lvtg.yaml \
#       --robot.port=/dev/ttyACM0 --teleop.port=/dev/ttyACM1 \
#       --dataset.repo_id=$HF_USER/lvtg_so101 --dataset.single_task="Pick up the sponge"
#
# Any field can be overridden on the command line (e.g. --robot.tactile_left.index_or_path=/dev/video6).
# The fingers capture 640x480 like the paper's (up to 90 FPS with fourcc MJPG on the OV5674 module) and
# are stored as their rectified ROI, losslessly; `calib/tactile_*.json` come from `lvtg-calibrate`.
robot:
  type: so101_follower_lvtg
  id: lvtg_follower
  port: /dev/ttyACM0
  cameras:
    front:
      type: opencv
      index_or_path: 0
      width: 640
      height: 480
      fps: 30
  tactile_left:
    index_or_path: /dev/video2
    width: 640
    height: 480
    fps: 30
    fourcc: MJPG
    calibration_path: calib/tactile_left.json
    output: rectified
  tactile_right:
    index_or_path: /dev/video4
    width: 640
    height: 480
    fps: 30
    fourcc: MJPG
    calibration_path: calib/tactile_right.json
    output: rectified
teleop:
  type: so101_leader
  id: lvtg_leader
  port: /dev/ttyACM1
dataset:
  repo_id: your_hf_user/lvtg_so101
  single_task: Pick up the object
  fps: 30
  episode_time_s: 30
  reset_time_s: 10
  num_episodes: 50
  video: true
  push_to_hub: false
play_sounds: false
