"""Import ROS bags (ROS 1 `.bag`, ROS 2 folders) of an LVTG robot into a `LeRobotDataset`.

No ROS installation is needed (the `rosbags` reader). Every bag becomes one episode (or one per segment
around gaps), all streams resampled at `--fps` by nearest timestamp; the largest accepted offset per
stream is printed and stored in `meta/lvtg_import.json`.

Example:

```shell
lvtg-import-rosbag \
    --bags='[recordings/]' \
    --topics.rgb=/camera/color/image_raw \
    --topics.tactile_left=/lvtg/left/image_raw/compressed \
    --topics.tactile_right=/lvtg/right/image_raw/compressed \
    --topics.state=/joint_states --topics.action=/joint_commands \
    --calibration.tactile_left=calib/left.json --calibration.tactile_right=calib/right.json \
    --fps=30 --sync=nearest --tolerance_s=0.034 \
    --dataset.repo_id=user/lvtg_wipe --dataset.single_task="wipe the plate" \
    --push_to_hub=false
```
"""

from lerobot.configs import parser
from lerobot.utils.utils import init_logging

from lerobot_lvtg.data_import.rosbag import RosbagImportConfig, format_report, import_rosbags
from lerobot_lvtg.utils.errors import command


@parser.wrap()
def import_rosbag(cfg: RosbagImportConfig):
    """Run the import and print the per-stream offsets (bad input raises `DataImportError`: exit status 2)."""
    result = import_rosbags(cfg)
    print(format_report(result))
    return result


@command("lvtg-import-rosbag")
def main():
    """Console entry point `lvtg-import-rosbag`."""
    init_logging()
    import_rosbag()


if __name__ == "__main__":
    main()
