"""Calibrate an LVTG finger, one step per subcommand, all writing into ONE calibration file.

Steps (paper, "Tactile Image Calibration and Representation"); a sensor without lens distortion (GelSight
Mini, DIGIT, rectilinear fingers) starts with `no_distortion --image_size="[w,h]"` instead of step 1:

1. `intrinsics`: fisheye K and D from ~20 checkerboard images (default board: 7x10 *squares* of 15 mm,
   i.e. 6x9 inner corners; `--board.counts=inner_corners` if your numbers count inner corners). Prints
   the RMS reprojection error and every image where the board was not found.
2. `roi`: the four gel corners (TL, TR, BR, BL), given with `--corners` or `--corners_file`, in pixels of
   the undistorted frame (or of the raw frame with `--points_in=raw`). Without corners and with `--frame`,
   it writes the undistorted frame to `--preview` so you can read the corners off in any image viewer
   (no display is needed anywhere). Prints the residual of the least-squares affine fit.
3. `reference`: the mean of `--num_frames` no-contact frames (9DTact uses 10), rectified, stored as a
   lossless PNG, and alpha of W(y) = exp(-alpha y / H) fitted from it (least-squares slope of the log
   row brightness against y / H; see `lerobot_lvtg.tactile.reference`).
4. `show`: one PNG figure of the stages for a frame: raw, undistorted + ROI, ROI, dark, bright, enhanced.

```shell
lvtg-calibrate intrinsics --images=captures/board/ --output=calib/tactile_left.json
lvtg-calibrate no_distortion --image_size="[320,240]" --output=calib/digit.json   # instead, without a fisheye
lvtg-calibrate roi --calibration=calib/tactile_left.json --frame=captures/gel.png --preview=/tmp/undist.png
lvtg-calibrate roi --calibration=calib/tactile_left.json --corners="102,88;530,95;526,260;98,252" \\
    --roi_size="[400,150]"
lvtg-calibrate reference --calibration=calib/tactile_left.json --frames=captures/no_contact/ --num_frames=10
lvtg-calibrate show --calibration=calib/tactile_left.json --frame=captures/press.png --output=pipeline.png
```
"""

import json
import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lerobot.configs import parser
from lerobot.utils.utils import init_logging

from lerobot_lvtg.tactile.calibration import (
    CalibrationError,
    TactileCalibration,
    roi_target_corners,
)
from lerobot_lvtg.tactile.intrinsics import CheckerboardSpec, calibrate_fisheye
from lerobot_lvtg.tactile.io import iter_frames, read_image_rgb
from lerobot_lvtg.tactile.rectify import TactileRectifier, raw_to_undistorted, roi_transform
from lerobot_lvtg.utils.errors import OutputExistsError, call_command
from lerobot_lvtg.utils.io import write_png_atomic

logger = logging.getLogger(__name__)


# intrinsics ---------------------------------------------------------------------------------------


@dataclass
class IntrinsicsConfig:
    # Checkerboard images: a folder, a glob pattern ("captures/*.png") or a video file.
    images: str
    # Calibration file to create, or to update (its ROI/reference are kept if the frame size is unchanged).
    output: Path
    # The board; rows/columns count squares by default (`counts`: "squares" | "inner_corners").
    board: CheckerboardSpec = field(default_factory=CheckerboardSpec)
    # Fewest images that must show the board.
    min_views: int = 10
    # Half size of the sub-pixel corner search window, px (keep it under half a square).
    subpix_window: int = 5


def run_intrinsics(cfg: IntrinsicsConfig) -> TactileCalibration:
    """Calibrate K and D and write them into `cfg.output`."""
    frames = list(iter_frames(cfg.images))
    total = len(frames)

    def progress(i: int, name: str, found: bool) -> None:
        logger.info(f"[{i + 1}/{total}] {name}: {'board found' if found else 'BOARD NOT FOUND'}")

    result = calibrate_fisheye(frames, cfg.board, cfg.min_views, cfg.subpix_window, progress)
    logger.info(f"used {len(result.used)} of {total} images; RMS reprojection error {result.rms:.3f} px")
    if result.rejected:
        logger.warning(f"board not found in {len(result.rejected)} image(s): {', '.join(result.rejected)}")
    worst = int(np.argmax(result.per_view_rms))
    logger.info(f"worst view: {result.used[worst]} ({result.per_view_rms[worst]:.3f} px)")
    k = result.camera_matrix
    logger.info(f"fx={k[0, 0]:.2f} fy={k[1, 1]:.2f} cx={k[0, 2]:.2f} cy={k[1, 2]:.2f} D={result.dist_coeffs}")

    w, h = result.image_size
    changes = {"camera_matrix": k, "dist_coeffs": result.dist_coeffs, "distortion_model": "fisheye"}
    if cfg.output.is_file():
        previous = TactileCalibration.load(cfg.output)
        if previous.image_size == result.image_size:
            calibration = previous.replace(**changes)
            logger.info(
                "kept the ROI and reference of the existing file; re-run `reference` if K changed much"
            )
        else:
            calibration = None
            logger.warning(f"{cfg.output} was for {previous.image_size}; starting a new calibration")
    else:
        calibration = None
    if calibration is None:
        # Until `roi` runs, the ROI is the whole undistorted frame.
        calibration = TactileCalibration(
            image_size=(w, h), roi_corners=roi_target_corners((w, h)), roi_size=(w, h), **changes
        )
    calibration.save(cfg.output)
    logger.info(f"wrote {cfg.output}")
    return calibration


# no_distortion ------------------------------------------------------------------------------------


@dataclass
class NoDistortionConfig:
    # Frame size [width, height] of the sensor's camera.
    image_size: list[int]
    # Calibration file to create.
    output: Path
    # Replace an existing calibration file.
    overwrite: bool = False


def run_no_distortion(cfg: NoDistortionConfig) -> TactileCalibration:
    """Start a calibration for a sensor without lens distortion to undo (GelSight Mini, DIGIT, rectilinear
    DTact-style fingers, or frames undistorted upstream): no checkerboard; `roi`, `reference` and `show`
    then run as usual. Until `roi` runs, the ROI is the whole frame."""
    size = cfg.image_size
    if len(size) != 2 or any(isinstance(v, bool) or not isinstance(v, int) or v < 8 for v in size):
        raise CalibrationError(f"`image_size` must be [width, height] in pixels (each >= 8), got {size!r}")
    if cfg.output.exists() and not cfg.overwrite:
        raise OutputExistsError(f"`output` {cfg.output} exists; pass --overwrite=true to replace it")
    calibration = TactileCalibration.identity(roi_size=(size[0], size[1]))
    calibration.save(cfg.output)
    logger.info(f"wrote {cfg.output}: {size[0]}x{size[1]}, no distortion; next: `lvtg-calibrate roi`")
    return calibration


# roi ----------------------------------------------------------------------------------------------


@dataclass
class RoiConfig:
    # The calibration file to update (needs intrinsics).
    calibration: Path
    # The four gel corners TL, TR, BR, BL as "x,y;x,y;x,y;x,y".
    corners: str | None = None
    # Or a JSON file holding [[x, y], ...] (4 points) or {"roi_corners": [...]}.
    corners_file: Path | None = None
    # Coordinates of the points: "undistorted" (default, as in the preview) or "raw" frame pixels.
    points_in: str = "undistorted"
    # Size [w, h] of the rectified patch; default: the mean edge lengths of the corner quadrilateral.
    roi_size: list[int] | None = None
    # "affine" (the paper's A, least squares) or "perspective".
    warp: str = "affine"
    # A raw frame; with `preview`, its undistorted version is written there for picking corners.
    frame: Path | None = None
    preview: Path | None = None


def _corner_array(points, source: str) -> np.ndarray:
    """`points` as a (4, 2) float array of finite pixel coordinates; `source` names where they came from."""
    expected = "4 points (x, y) in the order TL, TR, BR, BL"
    if not isinstance(points, (list, tuple)) or len(points) != 4:
        raise CalibrationError(f"{source} must be {expected}, got {points!r}")
    for i, point in enumerate(points):
        if not isinstance(point, (list, tuple)) or len(point) != 2:
            raise CalibrationError(f"{source}: point {i + 1} must be (x, y), got {point!r} ({expected})")
        for v in point:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise CalibrationError(f"{source}: point {i + 1} {point!r} must hold two finite numbers")
    return np.asarray(points, dtype=np.float64)


def _parse_corners(cfg: RoiConfig) -> np.ndarray | None:
    if cfg.corners is not None and cfg.corners_file is not None:
        raise CalibrationError("give either `corners` or `corners_file`, not both")
    if cfg.corners is not None:
        try:
            points = [[float(v) for v in p.split(",")] for p in cfg.corners.split(";") if p.strip()]
        except ValueError as e:
            raise CalibrationError(f"`corners` must look like 'x,y;x,y;x,y;x,y', got {cfg.corners!r}") from e
        return _corner_array(points, "`corners`")
    if cfg.corners_file is not None:
        try:
            data = json.loads(Path(cfg.corners_file).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise CalibrationError(
                f"`corners_file` {cfg.corners_file} is not a readable JSON file: {e}"
            ) from e
        points = data.get("roi_corners") if isinstance(data, dict) else data
        return _corner_array(points, f"`corners_file` {cfg.corners_file}")
    return None


def _check_roi_size(roi_size: list[int] | None) -> tuple[int, int] | None:
    if roi_size is None:
        return None
    if len(roi_size) != 2 or any(int(v) < 1 for v in roi_size):
        raise CalibrationError(f"`roi_size` must be [width, height] of positive pixels, got {roi_size!r}")
    return int(roi_size[0]), int(roi_size[1])


def run_roi(cfg: RoiConfig) -> TactileCalibration | None:
    """Set the ROI from four corners, or write an undistorted preview for picking them."""
    calibration = TactileCalibration.load(cfg.calibration)
    corners = _parse_corners(cfg)
    if corners is None:
        if cfg.frame is None or cfg.preview is None:
            raise CalibrationError(
                "give the four gel corners (`corners` or `corners_file`), or `frame` + `preview`"
            )
        undistorted = TactileRectifier(calibration).undistort(read_image_rgb(cfg.frame))
        write_png_atomic(cfg.preview, undistorted)
        logger.info(
            f"wrote the undistorted frame to {cfg.preview}; read the gel corners TL, TR, BR, BL off it"
        )
        return None
    if cfg.points_in not in ("undistorted", "raw"):
        raise CalibrationError(f"`points_in` must be 'undistorted' or 'raw', got {cfg.points_in!r}")
    if cfg.points_in == "raw":
        corners = raw_to_undistorted(corners, calibration)
    roi_size = _check_roi_size(cfg.roi_size)
    if not np.isfinite(corners).all():  # e.g. a raw point that undistorts to nowhere
        raise CalibrationError(f"`corners` {corners.tolist()} are not finite in the undistorted frame")
    if roi_size is None:
        top, bottom = np.linalg.norm(corners[1] - corners[0]), np.linalg.norm(corners[2] - corners[3])
        left, right = np.linalg.norm(corners[3] - corners[0]), np.linalg.norm(corners[2] - corners[1])
        roi_size = (int(round((top + bottom) / 2)), int(round((left + right) / 2)))
        if min(roi_size) < 1:
            raise CalibrationError(
                f"`corners` {corners.tolist()} enclose no area (the ROI would be {roi_size})"
            )
    updated = calibration.replace(
        roi_corners=corners, roi_size=roi_size, roi_warp=cfg.warp, reference=None, reference_file=""
    )
    _, residual = roi_transform(updated)
    logger.info(f"ROI {roi_size[0]}x{roi_size[1]} ({cfg.warp}); corner fit residual {residual:.3f} px")
    if cfg.warp == "affine" and residual > 2.0:
        logger.warning("the corners are far from a parallelogram; consider `--warp=perspective`")
    if calibration.reference is not None:
        logger.warning("the ROI changed, so the old reference was dropped: run `lvtg-calibrate reference`")
    updated.save(cfg.calibration)
    logger.info(f"wrote {cfg.calibration}")
    return updated


# reference ----------------------------------------------------------------------------------------


@dataclass
class ReferenceConfig:
    # The calibration file to update (intrinsics and ROI set).
    calibration: Path
    # No-contact frames: a folder, a glob pattern or a video file.
    frames: str
    # Number of frames averaged (9DTact uses 10).
    num_frames: int = 10
    # "raw" frames are rectified first; "rectified" frames are used as they are.
    input: str = "raw"
    # Gain of the dark/bright channels; default: keep the file's (3 by default, as 9DTact).
    gain: float | None = None


def run_reference(cfg: ReferenceConfig) -> TactileCalibration:
    """Average no-contact frames into the reference, fit alpha, and store both."""
    from lerobot_lvtg.tactile.reference import average_frames, fit_alpha, row_flatness

    if cfg.num_frames < 1:
        raise CalibrationError(f"`num_frames` must be >= 1, got {cfg.num_frames}")
    if cfg.input not in ("raw", "rectified"):
        raise CalibrationError(f"`input` must be 'raw' or 'rectified', got {cfg.input!r}")
    calibration = TactileCalibration.load(cfg.calibration)
    rectifier = TactileRectifier(calibration) if cfg.input == "raw" else None

    def rectified_frames():
        for i, (name, frame) in enumerate(iter_frames(cfg.frames, cfg.num_frames)):
            logger.info(f"[{i + 1}/{cfg.num_frames}] {name}")
            if rectifier is not None:
                yield rectifier(frame)
            else:
                if frame.shape[:2] != (calibration.roi_size[1], calibration.roi_size[0]):
                    raise CalibrationError(
                        f"rectified frame {name} is {frame.shape[1]}x{frame.shape[0]}, `roi_size` is "
                        f"{calibration.roi_size[0]}x{calibration.roi_size[1]}"
                    )
                yield frame

    frames = list(rectified_frames())
    if len(frames) < cfg.num_frames:
        logger.warning(f"only {len(frames)} frames available, fewer than `num_frames`={cfg.num_frames}")
    reference = average_frames(frames)
    alpha = fit_alpha(reference)
    logger.info(
        f"alpha = {alpha:.4f}; row-brightness spread {row_flatness(reference, 0.0):.3f} -> "
        f"{row_flatness(reference, alpha):.3f} (std/mean of row means before -> after W(y))"
    )
    gain = calibration.gain if cfg.gain is None else cfg.gain
    updated = calibration.replace(reference=reference, reference_file="", alpha=alpha, gain=gain)
    updated.save(cfg.calibration)
    logger.info(f"wrote {cfg.calibration} and its reference {updated.reference_file}")
    return updated


# show ---------------------------------------------------------------------------------------------


@dataclass
class ShowConfig:
    # The calibration file (complete: intrinsics, ROI and reference).
    calibration: Path
    # A raw frame to show the stages for.
    frame: Path
    # Where to write the PNG figure.
    output: Path = Path("lvtg_pipeline.png")


def run_show(cfg: ShowConfig) -> Path:
    """Write the pipeline figure for one frame."""
    from lerobot_lvtg.tactile.figure import pipeline_figure

    calibration = TactileCalibration.load(cfg.calibration)
    figure = pipeline_figure(calibration, read_image_rgb(cfg.frame))
    write_png_atomic(cfg.output, figure)
    logger.info(f"wrote {cfg.output}")
    return cfg.output


# dispatch -----------------------------------------------------------------------------------------


@parser.wrap()
def intrinsics(cfg: IntrinsicsConfig):
    return run_intrinsics(cfg)


@parser.wrap()
def no_distortion(cfg: NoDistortionConfig):
    return run_no_distortion(cfg)


@parser.wrap()
def roi(cfg: RoiConfig):
    return run_roi(cfg)


@parser.wrap()
def reference(cfg: ReferenceConfig):
    return run_reference(cfg)


@parser.wrap()
def show(cfg: ShowConfig):
    return run_show(cfg)


SUBCOMMANDS = {
    "intrinsics": intrinsics,
    "no_distortion": no_distortion,
    "roi": roi,
    "reference": reference,
    "show": show,
}


def main(argv: list[str] | None = None) -> int:
    """`lvtg-calibrate <intrinsics|roi|reference|show> --field=value ...`; returns the exit code."""
    init_logging()
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in SUBCOMMANDS:
        print(
            f"usage: lvtg-calibrate {{{','.join(SUBCOMMANDS)}}} [--help] [--field=value ...]", file=sys.stderr
        )
        if argv and argv[0] not in ("-h", "--help"):
            print(f"error: unknown subcommand {argv[0]!r}", file=sys.stderr)
            return 2
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    saved = sys.argv
    sys.argv = [f"lvtg-calibrate {command}", *rest]  # parser.wrap reads sys.argv
    try:
        # Bad input (a `CalibrationError`, a rejected option) ends in one line and exit status 2.
        return call_command(SUBCOMMANDS[command], f"lvtg-calibrate {command}")
    finally:
        sys.argv = saved


if __name__ == "__main__":
    sys.exit(main())
