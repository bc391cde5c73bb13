"""Simulated LVTG fingers: raw frames the package's calibration pipeline handles like real ones."""

import cv2
import numpy as np
import pytest

from lerobot_lvtg.scripts.lvtg_calibrate import (
    IntrinsicsConfig,
    ReferenceConfig,
    run_intrinsics,
    run_reference,
)
from lerobot_lvtg.sim.fingers import (
    LED_ALPHA,
    SHEAR_PX_PER_N,
    FingerCamera,
    build_sim_calibration,
    gel_image,
    indentation_map,
    no_contact_frames,
    sim_finger_calibration,
)
from lerobot_lvtg.tactile.calibration import TactileCalibration
from lerobot_lvtg.tactile.enhance import enhance
from lerobot_lvtg.tactile.intrinsics import CheckerboardSpec
from lerobot_lvtg.tactile.rectify import TactileRectifier, composed_maps


@pytest.mark.parametrize("finger", ["left", "right"])
def test_shipped_calibration_matches_the_render_model(finger):
    shipped = sim_finger_calibration(finger)
    rebuilt = build_sim_calibration(finger)
    assert shipped.content_hash() == rebuilt.content_hash()
    assert shipped.distortion_model == "fisheye" and shipped.image_size == (128, 96)
    # The reference is what rectifying a no-contact frame gives: the noise-free gel, within the noise.
    assert np.abs(shipped.reference.astype(float) - FingerCamera(finger).reference).mean() < 2.0


def test_raw_frame_has_the_real_sensor_structure():
    cam = FingerCamera("left")
    raw = cam.render_raw(None, np.random.default_rng(0))
    grey = raw.mean(axis=2)
    # Gel inside a larger frame: dark housing at the corners, the lit gel in the middle.
    assert grey[:4, :4].mean() < 25 and grey[40:56, 56:72].mean() > 50
    # Bottom-LED gradient: the gel is brighter towards its bottom edge.
    assert grey[70:76, 40:90].mean() > 1.5 * grey[20:26, 40:90].mean()
    # Fisheye: straight gel edges are bowed in the raw frame (the gel's top edge is not a straight row).
    top_edge = [np.argmax(grey[:, x] > 30) for x in (30, 64, 98)]
    assert top_edge[1] < min(top_edge[0], top_edge[2])
    # Sensor noise: two captures of the same scene differ.
    again = cam.render_raw(None, np.random.default_rng(1))
    assert 1.0 < np.abs(raw.astype(float) - again).mean() < 4.0


def test_enhancement_on_rectified_sim_frames_isolates_the_contact():
    cam = FingerCamera("right")
    cal = sim_finger_calibration("right")
    indentation = np.zeros((48, 64), np.float32)
    indentation[20:34, 10:40] = 0.001  # a 1 mm deep rectangular press
    rect = TactileRectifier(cal)(cam.render_raw(indentation, np.random.default_rng(0)))
    out = enhance(rect, cal.reference, cal.alpha, cal.gain)
    dark = out[..., 0].astype(float)
    assert dark[23:31, 14:36].mean() > 40  # inside the press
    assert dark[2:14, 45:62].mean() < 8  # far from it: only noise
    # The attenuation mask removes the LED gradient from the corrected reference channel.
    ref_rows = out[..., 2].astype(float).mean(axis=1)
    assert ref_rows[40:46].mean() / ref_rows[2:8].mean() < 1.15


def test_lvtg_calibrate_recovers_the_sim_calibration(tmp_path):
    """`lvtg-calibrate intrinsics` + `reference` on rendered boards and no-contact frames."""
    cam = FingerCamera("left")
    truth = sim_finger_calibration("left")
    rng = np.random.default_rng(0)
    boards = tmp_path / "boards"
    boards.mkdir()
    for i in range(12):
        rvec = np.array([rng.uniform(-0.35, 0.35), rng.uniform(-0.35, 0.35), rng.uniform(-0.2, 0.2)])
        rot, _ = cv2.Rodrigues(rvec)
        tvec = -rot @ np.array([4.0, 3.0, 0.0]) + np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.6, 0.6),
                                                            rng.uniform(4.5, 6.0)])  # fmt: skip
        cv2.imwrite(str(boards / f"board_{i:02d}.png"), cam.render_checkerboard(rvec, tvec)[..., ::-1])
    out = tmp_path / "left.json"
    board = CheckerboardSpec(rows=6, columns=8, counts="squares", square_size_mm=1.0)
    est = run_intrinsics(IntrinsicsConfig(images=str(boards), output=out, board=board, min_views=8))
    np.testing.assert_allclose(np.diag(est.camera_matrix)[:2], np.diag(truth.camera_matrix)[:2], rtol=0.03)
    # The ROI step takes the gel corners from the user; give it the true ones, then capture the reference.
    est.replace(roi_corners=truth.roi_corners, roi_size=truth.roi_size).save(out)
    frames = tmp_path / "no_contact"
    frames.mkdir()
    for i, frame in enumerate(no_contact_frames("left", 10, seed=5)):
        cv2.imwrite(str(frames / f"f_{i:02d}.png"), frame[..., ::-1])
    recovered = run_reference(ReferenceConfig(calibration=out, frames=str(frames), num_frames=10))
    recovered = TactileCalibration.load(out)
    # The rectification map from the recovered intrinsics lands within half a pixel of the true one.
    err = np.abs(np.stack(composed_maps(recovered)) - np.stack(composed_maps(truth)))
    assert err.max() < 0.75 and err.mean() < 0.2
    assert abs(recovered.alpha - LED_ALPHA) < 0.1
    assert np.abs(recovered.reference.astype(float) - truth.reference).mean() < 2.5


def test_gel_image_darkens_with_depth():
    ref = FingerCamera("left").reference
    shallow = np.full((48, 64), 0.0003, np.float32)
    deep = np.full((48, 64), 0.0009, np.float32)
    assert gel_image(ref, deep).mean() < gel_image(ref, shallow).mean() < ref.mean()


def test_shear_drags_the_imprint_in_proportion_also_below_one_row():
    """The imprint's centroid moves `SHEAR_PX_PER_N` rows per newton of shear along the pad, fractions of a
    row included (a camera pixel averages the light over its area), with its total depth kept; a drag of a
    whole number of rows is that exact shift."""
    depth = np.full((48, 64), 0.02, np.float32)
    depth[18:26, 24:40] = 0.0  # a flat patch pressed into the gel, away from the edges
    rows = np.arange(48, dtype=np.float64)[:, None]

    def centroid(ind):
        return float((ind * rows).sum() / ind.sum())

    still = indentation_map(depth, 1.0, 0.0, gel_depth=0.0005)
    for shear in (0.1, 0.3, 0.5, 1.0, -0.4):
        dragged = indentation_map(depth, 1.0, shear, gel_depth=0.0005)
        assert centroid(dragged) - centroid(still) == pytest.approx(SHEAR_PX_PER_N * shear, abs=1e-4)
        assert dragged.sum() == pytest.approx(still.sum(), rel=1e-5)
    two_rows = indentation_map(depth, 1.0, 2 / SHEAR_PX_PER_N, gel_depth=0.0005)
    np.testing.assert_allclose(two_rows[2:], still[:-2], atol=1e-9)
    assert not two_rows[:2].any()
