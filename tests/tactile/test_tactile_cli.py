"""`lvtg-calibrate` end to end on synthetic ground truth: a known fisheye camera, a known gel placement."""

import json

import cv2
import numpy as np
import pytest
from tactile_helpers import render_fisheye_checkerboards

from lerobot_lvtg.scripts.lvtg_calibrate import main
from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration
from lerobot_lvtg.tactile.enhance import TactileEnhancer
from lerobot_lvtg.tactile.intrinsics import CheckerboardSpec, calibrate_fisheye
from lerobot_lvtg.tactile.rectify import TactileRectifier

TRUE_K = np.array([[125.0, 0.0, 161.3], [0.0, 126.0, 119.2], [0.0, 0.0, 1.0]])
TRUE_D = np.array([0.03, -0.01, 0.005, -0.001])
SIZE = (320, 240)
ROI = (96, 36)  # an 80 x 30 mm gel, 1.2 px / mm
ALPHA = 0.8


@pytest.fixture(scope="module")
def board_images(tmp_path_factory):
    folder = tmp_path_factory.mktemp("board")
    images, _ = render_fisheye_checkerboards(TRUE_K, TRUE_D, SIZE, num_views=18, seed=0)
    for i, img in enumerate(images):
        cv2.imwrite(str(folder / f"board_{i:02d}.png"), img)
    # One image without a board: it must be listed, not silently dropped.
    cv2.imwrite(str(folder / "board_99_empty.png"), np.full((SIZE[1], SIZE[0]), 128, np.uint8))
    return folder


def _gel_patch(press: bool = False, seed: int = 0) -> np.ndarray:
    """The rectified gel: LED gradient exp(ALPHA y / H), pigment texture, optional dark disc."""
    w, h = ROI
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    grey = 60 * np.exp(ALPHA * y / h) * (1 + 0.1 * np.sin(0.8 * x) * np.cos(0.5 * y))
    if press:
        grey -= 25 * (((y - 18) ** 2 + (x - 48) ** 2) < 8**2)
    rng = np.random.default_rng(seed)
    grey = grey + rng.normal(0, 1.5, grey.shape)
    return np.clip(np.rint(np.repeat(grey[..., None], 3, axis=2)), 0, 255).astype(np.uint8)


# The gel's corners in the undistorted frame: rotated by ~4 degrees, 2.2x the patch scale.
GEL_CORNERS = np.array([[58.0, 80.0], [268.0, 94.0], [263.0, 173.0], [53.0, 159.0]])


def _raw_frame(patch: np.ndarray) -> np.ndarray:
    """Place the patch at GEL_CORNERS in the undistorted frame, then distort with the TRUE camera."""
    target = np.array([[0, 0], [ROI[0] - 1, 0], [ROI[0] - 1, ROI[1] - 1], [0, ROI[1] - 1]], np.float32)
    to_frame = cv2.getPerspectiveTransform(target, GEL_CORNERS.astype(np.float32))
    undistorted = cv2.warpPerspective(patch, to_frame, SIZE, flags=cv2.INTER_CUBIC, borderValue=(20, 20, 20))
    ys, xs = np.mgrid[0 : SIZE[1], 0 : SIZE[0]].astype(np.float64)
    pts = np.stack([xs.ravel(), ys.ravel()], axis=-1).reshape(-1, 1, 2)
    und = cv2.fisheye.undistortPoints(pts, TRUE_K, TRUE_D.reshape(4, 1), P=TRUE_K).reshape(
        SIZE[1], SIZE[0], 2
    )
    return cv2.remap(undistorted, und.astype(np.float32), None, cv2.INTER_CUBIC)


def test_fisheye_intrinsics_are_recovered(board_images):
    images = [(p.name, cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)) for p in sorted(board_images.iterdir())]
    result = calibrate_fisheye(images, CheckerboardSpec(rows=7, columns=10, counts="squares"))
    assert result.rejected == ["board_99_empty.png"]
    k = result.camera_matrix
    for got, true in [(k[0, 0], 125.0), (k[1, 1], 126.0), (k[0, 2], 161.3), (k[1, 2], 119.2)]:
        assert got == pytest.approx(true, rel=0.01)
    assert result.rms < 0.5


def test_board_spec_counts_are_configurable():
    assert CheckerboardSpec(rows=7, columns=10).pattern_size == (9, 6)
    assert CheckerboardSpec(rows=6, columns=9, counts="inner_corners").pattern_size == (9, 6)
    with pytest.raises(CalibrationError, match="board.counts"):
        CheckerboardSpec(counts="corners")


def test_too_few_views_is_a_clear_error(board_images):
    images = [(p.name, cv2.imread(str(p))) for p in sorted(board_images.iterdir())[-3:]]
    with pytest.raises(CalibrationError, match=r"only 2 of 3 images .*board_99_empty.png"):
        calibrate_fisheye(images, min_views=5)


def test_calibrate_cli_end_to_end(tmp_path, board_images):
    calib = tmp_path / "tactile_left.json"
    assert main(["intrinsics", f"--images={board_images}", f"--output={calib}", "--min_views=10"]) == 0
    cal = TactileCalibration.load(calib)
    assert cal.camera_matrix[0, 0] == pytest.approx(125.0, rel=0.01) and cal.image_size == SIZE

    # ROI: preview first (no corners), then the corners.
    raw_ref = _raw_frame(_gel_patch())
    cv2.imwrite(str(tmp_path / "gel.png"), cv2.cvtColor(raw_ref, cv2.COLOR_RGB2BGR))
    assert (
        main(
            [
                "roi",
                f"--calibration={calib}",
                f"--frame={tmp_path / 'gel.png'}",
                f"--preview={tmp_path / 'u.png'}",
            ]
        )
        == 0
    )
    assert cv2.imread(str(tmp_path / "u.png")).shape == (SIZE[1], SIZE[0], 3)
    corners = ";".join(f"{x},{y}" for x, y in GEL_CORNERS)
    assert (
        main(["roi", f"--calibration={calib}", f"--corners={corners}", f"--roi_size=[{ROI[0]},{ROI[1]}]"])
        == 0
    )
    cal = TactileCalibration.load(calib)
    assert cal.roi_size == ROI

    # Reference: 10 noisy no-contact raw frames; alpha comes back within 5 %.
    frames = tmp_path / "no_contact"
    frames.mkdir()
    for i in range(10):
        raw = _raw_frame(_gel_patch(seed=i + 1))
        cv2.imwrite(str(frames / f"f{i:02d}.png"), cv2.cvtColor(raw, cv2.COLOR_RGB2BGR))
    assert main(["reference", f"--calibration={calib}", f"--frames={frames}", "--num_frames=10"]) == 0
    cal = TactileCalibration.load(calib)
    assert cal.alpha == pytest.approx(ALPHA, rel=0.05)
    assert (calib.parent / cal.reference_file).is_file()
    # The rectified reference is the gel patch (calibrated K is within 1 %, one bilinear resampling).
    truth = _gel_patch().astype(float)
    inner = (slice(2, -2), slice(2, -2))
    assert np.abs(cal.reference.astype(float) - truth)[inner].mean() < 4.0

    # A press shows up in the dark channel at the right place, through the whole calibrated pipeline.
    pressed = _raw_frame(_gel_patch(press=True, seed=42))
    enhanced = TactileEnhancer(cal.reference, cal.alpha, cal.gain)(TactileRectifier(cal)(pressed))
    dark = enhanced[..., 0].astype(float)
    yy, xx = np.mgrid[0 : ROI[1], 0 : ROI[0]]
    disc = ((yy - 18) ** 2 + (xx - 48) ** 2) < 6**2
    far = ((yy - 18) ** 2 + (xx - 48) ** 2) > 11**2
    assert dark[disc].mean() > 40 and dark[far].mean() < 8

    cv2.imwrite(str(tmp_path / "press.png"), cv2.cvtColor(pressed, cv2.COLOR_RGB2BGR))
    out = tmp_path / "figure.png"
    assert (
        main(["show", f"--calibration={calib}", f"--frame={tmp_path / 'press.png'}", f"--output={out}"]) == 0
    )
    figure = cv2.imread(str(out))
    assert figure is not None and figure.shape[0] > 2 * 240


def test_cli_errors_name_the_problem(tmp_path, capfd):
    calib = tmp_path / "c.json"
    TactileCalibration.identity((64, 48)).save(calib)

    def fails_naming(args, needle):
        code = main(args)
        err = capfd.readouterr().err  # init_logging() logs to stderr
        assert code == 2 and needle in err.strip().splitlines()[-1], (code, err)

    fails_naming(["roi", f"--calibration={calib}", "--corners=1,2;3,4"], "`corners` must be 4 points")
    fails_naming(["roi", f"--calibration={calib}", "--corners=0,0;70,0;63,47;0,47"], "roi_corners")
    fails_naming(["reference", f"--calibration={calib}", f"--frames={tmp_path / 'absent'}"], "absent")
    fails_naming(["show", f"--calibration={calib}", f"--frame={tmp_path / 'x.png'}"], "x.png")
    assert main(["bogus"]) == 2
    data = json.loads(calib.read_text())
    data["dist_coeffs"] = [0, 0]
    calib.write_text(json.dumps(data))
    fails_naming(["show", f"--calibration={calib}", f"--frame={tmp_path / 'x.png'}"], "dist_coeffs")


def test_calibration_of_a_sensor_without_lens_distortion(tmp_path):
    """`no_distortion` starts a calibration from the frame size alone (DIGIT, GelSight Mini, frames undistorted
    upstream); `roi` then crops the gel exactly, and `reference` / `show` run as for a fisheye finger."""
    w, h, (x0, y0), (pw, ph) = 120, 90, (20, 15), (64, 48)
    rng = np.random.default_rng(0)
    gel = rng.integers(60, 200, size=(ph, pw, 3), dtype=np.uint8)

    def frame(patch):
        out = np.zeros((h, w, 3), np.uint8)
        out[y0 : y0 + ph, x0 : x0 + pw] = patch
        return out

    calib = tmp_path / "digit.json"
    assert main(["no_distortion", "--image_size=[120,90]", f"--output={calib}"]) == 0
    cal = TactileCalibration.load(calib)
    assert cal.distortion_model == "none" and cal.image_size == (w, h)
    np.testing.assert_array_equal(TactileRectifier(cal)(frame(gel)), frame(gel))  # the identity until `roi`
    corners = f"{x0},{y0};{x0 + pw - 1},{y0};{x0 + pw - 1},{y0 + ph - 1};{x0},{y0 + ph - 1}"
    assert main(["roi", f"--calibration={calib}", f"--corners={corners}", f"--roi_size=[{pw},{ph}]"]) == 0
    np.testing.assert_array_equal(TactileRectifier(TactileCalibration.load(calib))(frame(gel)), gel)
    frames = tmp_path / "no_contact"
    frames.mkdir()
    for i in range(10):
        cv2.imwrite(str(frames / f"f{i}.png"), cv2.cvtColor(frame(gel), cv2.COLOR_RGB2BGR))
    assert main(["reference", f"--calibration={calib}", f"--frames={frames}", "--num_frames=10"]) == 0
    cal = TactileCalibration.load(calib)
    np.testing.assert_array_equal(cal.reference, gel)
    pressed = gel.copy()
    pressed[20:28, 30:38] //= 2
    dark = TactileEnhancer(cal.reference, cal.alpha, cal.gain)(TactileRectifier(cal)(frame(pressed)))[..., 0]
    assert dark[20:28, 30:38].min() > 0 and dark[:16].max() == 0
    cv2.imwrite(str(tmp_path / "press.png"), cv2.cvtColor(frame(pressed), cv2.COLOR_RGB2BGR))
    out = tmp_path / "figure.png"
    assert (
        main(["show", f"--calibration={calib}", f"--frame={tmp_path / 'press.png'}", f"--output={out}"]) == 0
    )
    assert cv2.imread(str(out)) is not None
    # The file is not silently replaced, and the size is checked.
    assert main(["no_distortion", "--image_size=[120,90]", f"--output={calib}"]) == 2
    assert TactileCalibration.load(calib).roi_size == (pw, ph)
    assert main(["no_distortion", "--image_size=[120]", f"--output={tmp_path / 'x.json'}"]) == 2
