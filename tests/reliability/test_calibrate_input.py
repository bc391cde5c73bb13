"""`lvtg-calibrate roi` with malformed corners: one line naming the option (or file) and the point, status 2,
and the calibration file untouched."""

import json

import pytest
from reliability_helpers import tree_checksums

from lerobot_lvtg.scripts.lvtg_calibrate import main
from lerobot_lvtg.tactile.calibration import TactileCalibration


@pytest.fixture
def calib(tmp_path):
    path = tmp_path / "c.json"
    TactileCalibration.identity((64, 48)).save(path)
    return path


def _last_line(capfd) -> str:
    return capfd.readouterr().err.strip().splitlines()[-1]


@pytest.mark.parametrize(
    "corners, needle",
    [("1,2;60,2;60,40;7", "`corners`: point 4 must be (x, y), got [7.0]"),
     ("1,2;60,2;60,40", "`corners` must be 4 points"),
     ("nan,0;60,0;60,40;0,40", "`corners`: point 1 [nan, 0.0] must hold two finite numbers"),
     ("1,2;60,2;60,40;a,b", "`corners` must look like 'x,y;x,y;x,y;x,y'")],
)  # fmt: skip
def test_malformed_corner_string(calib, tmp_path, capfd, corners, needle):
    before = tree_checksums(tmp_path)
    code = main(["roi", f"--calibration={calib}", f"--corners={corners}"])
    last = _last_line(capfd)
    assert code == 2 and last.startswith("lvtg-calibrate roi: error: ") and needle in last, last
    assert tree_checksums(tmp_path) == before


@pytest.mark.parametrize(
    "content",
    [[[0, 0], [60, 0], [60, 40], [0]], {"roi_corners": [[0, 0], [60, 0], [60, "x"], [0, 40]]}, "[[0, 0],"],
)
def test_malformed_corners_file(calib, tmp_path, capfd, content):
    corners_file = tmp_path / "corners.json"
    corners_file.write_text(content if isinstance(content, str) else json.dumps(content))
    before = tree_checksums(tmp_path)
    code = main(["roi", f"--calibration={calib}", f"--corners_file={corners_file}"])
    last = _last_line(capfd)
    assert code == 2 and f"`corners_file` {corners_file}" in last, last
    assert "inhomogeneous" not in last
    assert tree_checksums(tmp_path) == before


def test_bad_roi_size(calib, tmp_path, capfd):
    before = tree_checksums(tmp_path)
    code = main(["roi", f"--calibration={calib}", "--corners=0,0;60,0;60,40;0,40", "--roi_size=[0,10]"])
    assert code == 2 and "`roi_size` must be [width, height]" in _last_line(capfd)
    assert tree_checksums(tmp_path) == before


def test_good_corners_still_work(calib, capfd):
    assert main(["roi", f"--calibration={calib}", "--corners=2,2;60,2;60,40;2,40"]) == 0
    assert TactileCalibration.load(calib).roi_size == (58, 38)
