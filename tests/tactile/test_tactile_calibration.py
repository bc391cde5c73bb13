"""The calibration file: round trip, content hash, and every malformed case names the problem."""

import json

import numpy as np
import pytest
from tactile_helpers import fisheye_calibration, smooth_gel

from lerobot_lvtg.datasets.tactile_calibration import (
    dataset_calibration_dir,
    load_dataset_calibrations,
    save_dataset_calibrations,
)
from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration
from lerobot_lvtg.utils.io import write_png_atomic


@pytest.fixture
def saved(tmp_path):
    """A calibration with a reference, saved to tmp_path; returns (json path, calibration)."""
    cal = fisheye_calibration(reference=smooth_gel(40, 64))
    path = cal.save(tmp_path / "left.json")
    return path, cal


def test_save_load_round_trip(saved):
    path, cal = saved
    assert (path.parent / "left_reference.png").is_file()
    loaded = TactileCalibration.load(path)
    np.testing.assert_array_equal(loaded.reference, cal.reference)
    np.testing.assert_array_equal(loaded.camera_matrix, cal.camera_matrix)
    np.testing.assert_array_equal(loaded.roi_corners, cal.roi_corners)
    assert (loaded.image_size, loaded.roi_size, loaded.alpha, loaded.gain) == (
        cal.image_size,
        cal.roi_size,
        cal.alpha,
        cal.gain,
    )
    assert loaded.content_hash() == cal.content_hash() == json.loads(path.read_text())["content_hash"]
    assert not list(path.parent.glob("*.tmp")), "atomic writes must not leave temporary files"


def test_content_hash_covers_fields_and_pixels():
    cal = fisheye_calibration(reference=smooth_gel(40, 64))
    other_alpha = cal.replace(alpha=0.71)
    ref = cal.reference.copy()
    ref[5, 5, 0] ^= 1
    other_pixels = cal.replace(reference=ref)
    hashes = {cal.content_hash(), other_alpha.content_hash(), other_pixels.content_hash()}
    assert len(hashes) == 3


def test_identity_calibration_is_valid_and_named():
    cal = TactileCalibration.identity((64, 48), alpha=0.5)
    assert cal.distortion_model == "none"
    assert cal.image_size == cal.roi_size == (64, 48)
    cal.check_frame_size(64, 48)
    with pytest.raises(CalibrationError, match="image_size"):
        cal.check_frame_size(640, 480)


def _edit_json(path, edit):
    data = json.loads(path.read_text())
    edit(data)
    data.pop("content_hash", None)  # test the field validation itself, not only the hash
    path.write_text(json.dumps(data))


MALFORMED = [
    ("missing_field", lambda d: d.pop("camera_matrix"), "camera_matrix"),
    ("missing_alpha", lambda d: d.pop("alpha"), "alpha"),
    ("wrong_shape_K", lambda d: d.update(camera_matrix=[[1, 0], [0, 1]]), "camera_matrix"),
    ("nan_K", lambda d: d["camera_matrix"][0].__setitem__(0, float("nan")), "camera_matrix"),
    ("negative_focal", lambda d: d["camera_matrix"][1].__setitem__(1, -5.0), "camera_matrix"),
    ("K_not_triangular", lambda d: d["camera_matrix"][2].__setitem__(0, 0.1), "camera_matrix"),
    ("wrong_shape_D", lambda d: d.update(dist_coeffs=[0.1, 0.2, 0.3]), "dist_coeffs"),
    ("inf_D", lambda d: d["dist_coeffs"].__setitem__(2, float("inf")), "dist_coeffs"),
    ("string_D", lambda d: d.update(dist_coeffs="zero"), "dist_coeffs"),
    ("image_size_float", lambda d: d.update(image_size=[160.5, 120]), "image_size"),
    ("image_size_len", lambda d: d.update(image_size=[160]), "image_size"),
    ("roi_size_zero", lambda d: d.update(roi_size=[0, 40]), "roi_size"),
    ("corners_outside", lambda d: d["roi_corners"].__setitem__(1, [400.0, 36.0]), "roi_corners"),
    ("corners_negative", lambda d: d["roi_corners"].__setitem__(0, [-3.0, 30.0]), "roi_corners"),
    ("corners_wrong_order", lambda d: d.update(roi_corners=d["roi_corners"][::-1]), "roi_corners"),
    ("corners_three", lambda d: d.update(roi_corners=d["roi_corners"][:3]), "roi_corners"),
    ("corners_nan", lambda d: d["roi_corners"][2].__setitem__(0, float("nan")), "roi_corners"),
    ("principal_point_outside", lambda d: d["camera_matrix"][0].__setitem__(2, 999.0), "camera_matrix"),
    ("bad_warp", lambda d: d.update(roi_warp="cubic"), "roi_warp"),
    ("bad_model", lambda d: d.update(distortion_model="kannala"), "distortion_model"),
    ("alpha_string", lambda d: d.update(alpha="0.8"), "alpha"),
    ("alpha_nan", lambda d: d.update(alpha=float("nan")), "alpha"),
    ("gain_negative", lambda d: d.update(gain=-1.0), "gain"),
    ("future_version", lambda d: d.update(version=99), "version"),
    ("wrong_format", lambda d: d.update(format="something_else"), "format"),
    ("reference_missing_file", lambda d: d.update(reference="nope.png"), "reference"),
    ("reference_path_traversal", lambda d: d.update(reference="../x.png"), "reference"),
    ("roi_size_mismatches_reference", lambda d: d.update(roi_size=[60, 40]), "reference"),
]


@pytest.mark.parametrize(("edit", "field"), [(e, f) for _, e, f in MALFORMED], ids=[m[0] for m in MALFORMED])
def test_malformed_calibration_names_the_field(saved, edit, field):
    path, _ = saved
    _edit_json(path, edit)
    with pytest.raises(CalibrationError, match=field):
        TactileCalibration.load(path)


def test_edited_file_fails_the_content_hash(saved):
    path, _ = saved
    data = json.loads(path.read_text())
    data["alpha"] = 0.9  # a plausible, valid value: only the hash can tell
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="content_hash"):
        TactileCalibration.load(path)


def test_swapped_reference_png_fails_the_content_hash(saved):
    path, cal = saved
    write_png_atomic(path.parent / "left_reference.png", 255 - cal.reference)
    with pytest.raises(CalibrationError, match="content_hash"):
        TactileCalibration.load(path)


def test_not_json_and_missing_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CalibrationError, match="not valid JSON"):
        TactileCalibration.load(bad)
    with pytest.raises(CalibrationError, match="does not exist"):
        TactileCalibration.load(tmp_path / "absent.json")
    bad.write_text("[1, 2]")
    with pytest.raises(CalibrationError, match="JSON object"):
        TactileCalibration.load(bad)


def test_reference_shape_checked_on_construction():
    with pytest.raises(CalibrationError, match="reference"):
        fisheye_calibration(reference=smooth_gel(41, 64))
    with pytest.raises(CalibrationError, match="reference"):
        fisheye_calibration(reference=smooth_gel(40, 64).astype(np.float32))


def test_dataset_calibrations_round_trip(tmp_path):
    root = tmp_path / "ds"
    assert load_dataset_calibrations(root) == {}
    (root / "meta").mkdir(parents=True)
    left = TactileCalibration.identity((64, 48), smooth_gel(48, 64, 1), alpha=0.8)
    right = fisheye_calibration(reference=smooth_gel(40, 64, 2))
    folder = save_dataset_calibrations(root, {"tactile_left": left, "tactile_right": right})
    assert folder == dataset_calibration_dir(root)
    loaded = load_dataset_calibrations(root)
    assert set(loaded) == {"tactile_left", "tactile_right"}
    np.testing.assert_array_equal(loaded["tactile_left"].reference, left.reference)
    assert loaded["tactile_left"].distortion_model == "none"
    np.testing.assert_array_equal(loaded["tactile_right"].reference, right.reference)
    assert loaded["tactile_right"].alpha == right.alpha
    index = json.loads((folder / "index.json").read_text())
    assert index["cameras"]["tactile_left"]["content_hash"] == loaded["tactile_left"].content_hash()

    # A calibration file replaced behind the index's back is detected.
    loaded["tactile_left"].replace(alpha=0.1).save(folder / "tactile_left.json")
    with pytest.raises(CalibrationError, match="tactile_left"):
        load_dataset_calibrations(root)
    with pytest.raises(CalibrationError, match="camera name"):
        save_dataset_calibrations(root, {"../evil": left})


def test_synthetic_dataset_stores_identity_calibrations(synthetic_dataset, synthetic_spec):
    from lerobot_lvtg.datasets.synthetic import tactile_reference

    calibrations = load_dataset_calibrations(synthetic_dataset.root)
    assert set(calibrations) == {"tactile_left", "tactile_right"}
    h, w = synthetic_spec.tactile_size
    for finger, name in enumerate(("tactile_left", "tactile_right")):
        cal = calibrations[name]
        assert cal.distortion_model == "none" and cal.roi_size == (w, h)
        np.testing.assert_array_equal(cal.reference, tactile_reference(synthetic_spec, finger))
        assert cal.alpha == pytest.approx(synthetic_spec.led_alpha, rel=0.05)
