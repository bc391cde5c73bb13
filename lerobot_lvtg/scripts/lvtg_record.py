"""Record a visuo-tactile LeRobotDataset: LeRobot's `lerobot-record`, with LVTG fingers stored losslessly.

`lvtg-record` takes exactly the arguments of `lerobot-record` (it runs LeRobot's own `record()`), plus
`--tactile_video` and `--per_episode_calibration`. Compared with `lerobot-record` it

1. stores every `lvtg` camera as lossless PNG images while the other cameras stay AV1 video (LeRobot's
   `--dataset.video` applies to all cameras, and AV1 at crf 30 erases most of a gel's contact signal,
   see `benchmarks/bench_tactile_storage.py`); `--tactile_video=true` stores them as video too;
2. writes each finger's calibration (JSON, content hash, reference PNG) into
   `<dataset>/meta/lvtg_calibration/` before the first frame, so training and inference apply the same
   transform and `push_to_hub` uploads it with the dataset; the dataset card names it;
3. keeps every completed episode when the recording is killed, and `--resume=true` appends to it (same
   storage, same calibrations: a changed one is refused unless `--per_episode_calibration=true`).

Example (SO-101 follower with two LVTG fingers, leader arm as teleoperator):

```shell
lvtg-record --config_path=configs/robot/so101_follower_lvtg.yaml \\
    --robot.port=/dev/ttyACM0 --teleop.port=/dev/ttyACM1 \\
    --dataset.repo_id=$HF_USER/lvtg_pick_place --dataset.single_task="Pick up the cube"
```

Without a config file, the same flags as `lerobot-record`:

```shell
lvtg-record --robot.type=so101_follower_lvtg --robot.port=/dev/ttyACM0 --robot.id=arm \\
    --robot.cameras="{front: {type: opencv, index_or_path: 0, width: 640, height: 480, fps: 30}}" \\
    --robot.tactile_left="{index_or_path: /dev/video2, width: 640, height: 480, fps: 30, \\
        calibration_path: calib/tactile_left.json}" \\
    --robot.tactile_right="{index_or_path: /dev/video4, width: 640, height: 480, fps: 30, \\
        calibration_path: calib/tactile_right.json}" \\
    --teleop.type=so101_leader --teleop.port=/dev/ttyACM1 --teleop.id=leader \\
    --dataset.repo_id=$HF_USER/lvtg_pick_place --dataset.single_task="Pick up the cube" \\
    --dataset.num_episodes=20 --dataset.push_to_hub=true
```

After an interruption, the same command with `--resume=true --dataset.root=<the dataset folder>` and the
number of episodes still to record.
"""

from dataclasses import dataclass, fields

from lerobot.configs import parser
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.scripts.lerobot_record import RecordConfig
from lerobot.utils.import_utils import register_third_party_plugins

import lerobot_lvtg  # noqa: F401  (registers the `lvtg` camera and the robots)
from lerobot_lvtg.datasets.recording import record_with_lvtg
from lerobot_lvtg.utils.errors import command


@dataclass
class LVTGRecordConfig(RecordConfig):
    # Store the `lvtg` cameras as video like the other cameras (lossy with LeRobot's default AV1 encoder)
    # instead of lossless PNG images.
    tactile_video: bool = False
    # With --resume=true: accept a finger calibration that changed since the dataset was recorded and store
    # it for the new episodes (meta/lvtg_calibration/sessions.json); otherwise a changed one is refused.
    per_episode_calibration: bool = False


@parser.wrap()
def lvtg_record(cfg: LVTGRecordConfig) -> LeRobotDataset:
    """Run LeRobot's `record()` with lossless tactile storage and the calibrations in the dataset."""
    # `record()` only accepts its own config type as an argument (parser.wrap re-parses the CLI otherwise).
    record_cfg = RecordConfig(**{f.name: getattr(cfg, f.name) for f in fields(RecordConfig)})
    return record_with_lvtg(
        record_cfg, tactile_video=cfg.tactile_video, per_episode_calibration=cfg.per_episode_calibration
    )


@command("lvtg-record")
def main() -> None:
    register_third_party_plugins()  # other plugins (e.g. an arm's) as lerobot-record does
    lvtg_record()


if __name__ == "__main__":
    main()
