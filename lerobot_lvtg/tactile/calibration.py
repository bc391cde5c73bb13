"""The per-finger tactile calibration file: fisheye intrinsics, gel ROI, no-contact reference and alpha.

One calibration describes how a raw LVTG finger frame becomes the image the learner consumes (paper,
"Tactile Image Calibration and Representation"): fisheye undistortion with `camera_matrix` /
`dist_coeffs`, ROI rectification of the four gel corners `roi_corners` into a `roi_size` patch, and the
contact enhancement against the rectified no-contact `reference` with the attenuation rate `alpha` and
the difference-channel `gain`.

On disk it is a versioned JSON file with the reference as a lossless PNG beside it::

    {"format": "lvtg_tactile_calibration", "version": 1,
     "camera_matrix": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "dist_coeffs": [k1, k2, k3, k4],
     "distortion_model": "fisheye", "image_size": [w, h],
     "roi_corners": [[x, y], ...4 points TL, TR, BR, BL], "roi_size": [w, h], "roi_warp": "affine",
     "alpha": 0.8, "gain": 3.0, "reference": "left_reference.png", "content_hash": "<sha256>"}

Conventions:
    * `roi_corners` are pixel coordinates in the *undistorted* frame (same size and camera matrix as the
      raw frame, OpenCV's default `P = K`), pixel centres at integers. They map to the centres of the
      corner pixels of the rectified patch, so the corners (0,0), (w-1,0), (w-1,h-1), (0,h-1) with
      `roi_size = image_size` and `distortion_model = "none"` give the identity.
    * `distortion_model = "none"` marks frames that are already undistorted (synthetic data, simulation);
      a fisheye with zero coefficients is *not* the identity (it is the equidistant projection).
    * `content_hash` is the SHA-256 of the canonical JSON content plus the reference pixels. `load`
      recomputes it, so an edited file or a swapped reference PNG is an error, never a silently wrong image.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lerobot_lvtg.utils.errors import UsageError
from lerobot_lvtg.utils.io import write_json_atomic, write_png_atomic

CALIBRATION_FORMAT = "lvtg_tactile_calibration"
CALIBRATION_VERSION = 1
ROI_WARPS = ("affine", "perspective")
DISTORTION_MODELS = ("fisheye", "none")
DEFAULT_GAIN = 3.0  # 9DTact scales its difference channels by 3.


class CalibrationError(UsageError):
    """A tactile calibration (file, field or frame) is invalid; the message names the problem.

    A `UsageError` (so a `ValueError`): the commands report it in one line with exit status 2.
    """


def _as_float_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise CalibrationError(f"`{name}` must be numbers of shape {shape}, got {value!r}") from e
    if arr.shape != shape:
        raise CalibrationError(f"`{name}` must have shape {shape}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"`{name}` must be finite, got {arr.tolist()}")
    return arr


def _as_size(name: str, value: Any) -> tuple[int, int]:
    if (
        not isinstance(value, (list, tuple, np.ndarray))
        or len(value) != 2
        or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in value)
    ):
        raise CalibrationError(f"`{name}` must be two integers [width, height], got {value!r}")
    w, h = int(value[0]), int(value[1])
    if w < 2 or h < 2:
        raise CalibrationError(f"`{name}` must be at least [2, 2], got [{w}, {h}]")
    return w, h


def _as_finite_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise CalibrationError(f"`{name}` must be a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise CalibrationError(f"`{name}` must be finite, got {value!r}")
    return float(value)


def roi_target_corners(roi_size: tuple[int, int]) -> np.ndarray:
    """Centres of the corner pixels of the rectified patch, order TL, TR, BR, BL, float64 (4, 2)."""
    w, h = roi_size
    return np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float64)


def _polygon_area(points: np.ndarray) -> float:
    """Signed shoelace area; positive for TL, TR, BR, BL in image coordinates (y down)."""
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def read_png_rgb(path: str | Path) -> np.ndarray:
    """Read a PNG as RGB uint8 (H, W, 3); raises `CalibrationError` naming the file when unreadable."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"`reference` file {path} does not exist")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise CalibrationError(f"`reference` file {path} is not a readable image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


@dataclass(eq=False)
class TactileCalibration:
    """Calibration of one LVTG finger camera; validated on construction (errors name the field).

    Args:
        camera_matrix: Fisheye intrinsic matrix K, (3, 3), also used as the undistorted camera matrix.
        dist_coeffs: Fisheye coefficients (k1, k2, k3, k4) of OpenCV's `cv2.fisheye` model, (4,).
        image_size: (width, height) of the raw frame.
        roi_corners: Gel corners in undistorted-frame pixels, (4, 2), order TL, TR, BR, BL.
        roi_size: (width, height) of the rectified patch.
        roi_warp: "affine" (the paper's A, least squares over the four points) or "perspective".
        alpha: Decay rate of the attenuation mask W(y) = exp(-alpha * y / H).
        gain: Gain applied to the dark and bright difference channels.
        reference: Rectified no-contact reference, uint8 (roi_h, roi_w, 3) RGB, or None if not captured.
        reference_file: File name of the reference PNG, relative to the JSON file ("" when none).
        version: Format version of the file.
        distortion_model: "fisheye", or "none" for frames that are already undistorted.
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    image_size: tuple[int, int]
    roi_corners: np.ndarray
    roi_size: tuple[int, int]
    roi_warp: str = "affine"
    alpha: float = 0.0
    gain: float = DEFAULT_GAIN
    reference: np.ndarray | None = field(default=None, repr=False)
    reference_file: str = ""
    version: int = CALIBRATION_VERSION
    distortion_model: str = "fisheye"

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check every field (shapes, finite numbers, corners inside the frame); normalise types in place."""
        if isinstance(self.version, bool) or not isinstance(self.version, (int, np.integer)):
            raise CalibrationError(f"`version` must be an integer, got {self.version!r}")
        if not 1 <= int(self.version) <= CALIBRATION_VERSION:
            raise CalibrationError(
                f"`version` {self.version} is not supported (this lerobot_lvtg reads 1..{CALIBRATION_VERSION})"
            )
        self.version = int(self.version)
        self.image_size = _as_size("image_size", self.image_size)
        self.roi_size = _as_size("roi_size", self.roi_size)
        w, h = self.image_size

        k = _as_float_array("camera_matrix", self.camera_matrix, (3, 3))
        if not (k[0, 0] > 0 and k[1, 1] > 0):
            raise CalibrationError(
                f"`camera_matrix` focal lengths must be positive, got {k[0, 0]}, {k[1, 1]}"
            )
        if k[1, 0] != 0 or k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1:
            raise CalibrationError(
                f"`camera_matrix` must be upper triangular with K[2,2] = 1, got {k.tolist()}"
            )
        if not (0 <= k[0, 2] <= w - 1 and 0 <= k[1, 2] <= h - 1):
            raise CalibrationError(
                f"`camera_matrix` principal point ({k[0, 2]}, {k[1, 2]}) lies outside the {w}x{h} frame"
            )
        self.camera_matrix = k
        self.dist_coeffs = _as_float_array("dist_coeffs", self.dist_coeffs, (4,))
        if self.distortion_model not in DISTORTION_MODELS:
            raise CalibrationError(
                f"`distortion_model` must be one of {list(DISTORTION_MODELS)}, got {self.distortion_model!r}"
            )

        corners = _as_float_array("roi_corners", self.roi_corners, (4, 2))
        outside = [
            i
            for i, (x, y) in enumerate(corners)
            if not (-1e-6 <= x <= w - 1 + 1e-6 and -1e-6 <= y <= h - 1 + 1e-6)
        ]
        if outside:
            names = ["TL", "TR", "BR", "BL"]
            bad = ", ".join(f"{names[i]}={corners[i].tolist()}" for i in outside)
            raise CalibrationError(f"`roi_corners` outside the {w}x{h} frame: {bad}")
        area = _polygon_area(corners)
        if area < 1.0:
            raise CalibrationError(
                "`roi_corners` must be ordered TL, TR, BR, BL and enclose a non-degenerate region, "
                f"got {corners.tolist()} (signed area {area:.2f})"
            )
        self.roi_corners = corners
        if self.roi_warp not in ROI_WARPS:
            raise CalibrationError(f"`roi_warp` must be one of {list(ROI_WARPS)}, got {self.roi_warp!r}")
        self.alpha = _as_finite_float("alpha", self.alpha)
        self.gain = _as_finite_float("gain", self.gain)
        if self.gain <= 0:
            raise CalibrationError(f"`gain` must be positive, got {self.gain}")
        if not isinstance(self.reference_file, str):
            raise CalibrationError(f"`reference` must be a file name or null, got {self.reference_file!r}")

        if self.reference is not None:
            ref = np.asarray(self.reference)
            rw, rh = self.roi_size
            if ref.dtype != np.uint8:
                raise CalibrationError(f"`reference` must be uint8, got {ref.dtype}")
            if ref.shape != (rh, rw, 3):
                raise CalibrationError(
                    f"`reference` must have shape (roi_h, roi_w, 3) = {(rh, rw, 3)} to match `roi_size`, "
                    f"got {ref.shape}"
                )
            self.reference = np.ascontiguousarray(ref)

    # Construction helpers ---------------------------------------------------------------------------

    @classmethod
    def identity(
        cls,
        roi_size: tuple[int, int],
        reference: np.ndarray | None = None,
        alpha: float = 0.0,
        gain: float = DEFAULT_GAIN,
    ) -> TactileCalibration:
        """Calibration for frames that are already rectified: no distortion, the ROI is the full frame."""
        w, h = _as_size("roi_size", roi_size)
        f = float(max(w, h))
        camera_matrix = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])
        return cls(
            camera_matrix=camera_matrix,
            dist_coeffs=np.zeros(4),
            image_size=(w, h),
            roi_corners=roi_target_corners((w, h)),
            roi_size=(w, h),
            roi_warp="affine",
            alpha=alpha,
            gain=gain,
            reference=reference,
            distortion_model="none",
        )

    def replace(self, **changes: Any) -> TactileCalibration:
        """A validated copy with some fields changed."""
        kwargs = {name: getattr(self, name) for name in self.__dataclass_fields__}
        kwargs.update(changes)
        return type(self)(**kwargs)

    # Serialisation ----------------------------------------------------------------------------------

    def _content(self) -> dict[str, Any]:
        """The JSON content without `content_hash` (what the hash covers, with the reference pixels)."""
        return {
            "format": CALIBRATION_FORMAT,
            "version": self.version,
            "camera_matrix": self.camera_matrix.tolist(),
            "dist_coeffs": self.dist_coeffs.tolist(),
            "distortion_model": self.distortion_model,
            "image_size": list(self.image_size),
            "roi_corners": self.roi_corners.tolist(),
            "roi_size": list(self.roi_size),
            "roi_warp": self.roi_warp,
            "alpha": self.alpha,
            "gain": self.gain,
            "reference": self.reference_file or None,
        }

    def content_hash(self) -> str:
        """SHA-256 over the canonical JSON content and the reference pixels (shape + bytes)."""
        digest = hashlib.sha256(json.dumps(self._content(), sort_keys=True).encode())
        if self.reference is not None:
            digest.update(repr(self.reference.shape).encode())
            digest.update(self.reference.tobytes())
        return digest.hexdigest()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready content including `content_hash` (the reference itself is stored as a PNG)."""
        return {**self._content(), "content_hash": self.content_hash()}

    @classmethod
    def from_dict(cls, data: dict[str, Any], reference: np.ndarray | None = None) -> TactileCalibration:
        """Build from JSON content (as written by `to_dict`), validating every field.

        Args:
            data: The parsed JSON object.
            reference: The reference pixels, if `data["reference"]` names a file (loaded by the caller).

        Raises:
            CalibrationError: A field is missing, has the wrong type or shape, is not finite, or the
                stored `content_hash` does not match the content.
        """
        if not isinstance(data, dict):
            raise CalibrationError(f"calibration must be a JSON object, got {type(data).__name__}")
        if data.get("format", CALIBRATION_FORMAT) != CALIBRATION_FORMAT:
            raise CalibrationError(f"`format` must be {CALIBRATION_FORMAT!r}, got {data.get('format')!r}")
        required = [
            "version",
            "camera_matrix",
            "dist_coeffs",
            "image_size",
            "roi_corners",
            "roi_size",
            "alpha",
        ]
        missing = [key for key in required if key not in data]
        if missing:
            raise CalibrationError(f"calibration is missing field(s) {missing}")
        reference_file = data.get("reference") or ""
        if reference_file and reference is None:
            raise CalibrationError(f"`reference` names {reference_file!r} but no reference pixels were given")
        calibration = cls(
            camera_matrix=data["camera_matrix"],
            dist_coeffs=data["dist_coeffs"],
            image_size=data["image_size"],
            roi_corners=data["roi_corners"],
            roi_size=data["roi_size"],
            roi_warp=data.get("roi_warp", "affine"),
            alpha=data["alpha"],
            gain=data.get("gain", DEFAULT_GAIN),
            reference=reference if reference_file else None,
            reference_file=reference_file,
            version=data["version"],
            distortion_model=data.get("distortion_model", "fisheye"),
        )
        stored = data.get("content_hash")
        if stored is not None and stored != calibration.content_hash():
            raise CalibrationError(
                "`content_hash` does not match the calibration content and reference pixels "
                "(the file or its reference PNG was changed after it was written); recalibrate or re-save"
            )
        return calibration

    def save(self, path: str | Path) -> Path:
        """Write the JSON (and the reference PNG beside it, as `<stem>_reference.png`) atomically.

        The reference is written first and the JSON last, so a reader never sees a JSON whose reference
        is missing. Returns the JSON path.
        """
        path = Path(path)
        calibration = self
        if self.reference is not None:
            reference_file = self.reference_file or f"{path.stem}_reference.png"
            if Path(reference_file).name != reference_file:
                raise CalibrationError(f"`reference` must be a plain file name, got {reference_file!r}")
            calibration = self.replace(reference_file=reference_file)
            write_png_atomic(path.parent / reference_file, self.reference)
        elif self.reference_file:
            calibration = self.replace(reference_file="")
        write_json_atomic(path, calibration.to_dict())
        self.reference_file = calibration.reference_file
        return path

    @classmethod
    def load(cls, path: str | Path) -> TactileCalibration:
        """Read and validate a calibration JSON (and its reference PNG).

        Raises:
            CalibrationError: The file is missing or not JSON, a field is invalid, the reference file is
                missing or has the wrong size, or the content hash does not match.
        """
        path = Path(path)
        if not path.is_file():
            raise CalibrationError(f"calibration file {path} does not exist")
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CalibrationError(f"calibration file {path} is not valid JSON: {e}") from e
        reference = None
        reference_file = data.get("reference") if isinstance(data, dict) else None
        if reference_file:
            if not isinstance(reference_file, str) or Path(reference_file).name != reference_file:
                raise CalibrationError(f"`reference` must be a plain file name, got {reference_file!r}")
            reference = read_png_rgb(path.parent / reference_file)
        try:
            return cls.from_dict(data, reference=reference)
        except CalibrationError as e:
            raise CalibrationError(f"{path}: {e}") from e

    # Use -------------------------------------------------------------------------------------------

    def check_frame_size(self, width: int, height: int) -> None:
        """Raise if a raw frame of `width` x `height` is not the size this calibration was made for."""
        if (int(width), int(height)) != tuple(self.image_size):
            raise CalibrationError(
                f"frame size {width}x{height} does not match the calibration's `image_size` "
                f"{self.image_size[0]}x{self.image_size[1]}"
            )

    def require_reference(self) -> np.ndarray:
        """The reference pixels; raises if the calibration has none (run `lvtg-calibrate reference`)."""
        if self.reference is None:
            raise CalibrationError(
                "`reference` is not set: capture a no-contact reference with `lvtg-calibrate reference`"
            )
        return self.reference
