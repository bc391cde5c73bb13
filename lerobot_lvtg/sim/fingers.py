"""Simulated LVTG fingers: indentation from MuJoCo -> the RAW frame the finger's camera would see.

The real sensor is a camera with a fisheye lens looking at a gel lit from its bottom edge. The simulated
finger reproduces that image formation, so that the package's calibration file, rectifier and enhancement
run on sim frames exactly as on real ones:

1. *Indentation* (a "band" method): an orthographic depth camera behind
   the gel gives the contact *shape* (the parts of the object within a thin band of the gel surface), and
   the pad's normal force gives its *magnitude*, ``delta0 = c * sqrt(F)`` measured from the deepest point.
   Shear (the object pulling along the pad) drags the imprint along with the gel surface, in proportion
   to the force, fractions of a pixel included.
2. *Gel image* (in rectified gel coordinates): a no-contact gel whose brightness grows towards the LED
   strip at the bottom edge, ``exp(alpha * y / H)`` (the gradient the enhancement's mask ``W(y)`` removes),
   with a faint pigment texture; contact darkens it in proportion to depth, with a bright rim.
3. *Raw frame*: every raw pixel goes back through the fisheye model (OpenCV's ``cv2.fisheye``, known
   ``K``, ``D``) and the gel's placement (``roi_corners`` in the undistorted frame) to the gel image; pixels
   outside the gel see the dark sensor housing. Sensor noise is added last, on the raw pixels.

`sim_finger_calibration()` returns the TactileCalibration implied by this model; the shipped files in
``assets/calibration/`` are checked against it in the tests, and `lvtg-calibrate`'s fitting functions
recover it from frames rendered by `render_checkerboard()` / `render_raw()`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from lerobot_lvtg.sim.constants import SIM_CALIBRATION_DIR, TACTILE_RAW_SIZE, TACTILE_ROI_SIZE
from lerobot_lvtg.tactile.calibration import TactileCalibration
from lerobot_lvtg.tactile.rectify import TactileRectifier, raw_to_undistorted, roi_transform

CALIBRATION_DIR = SIM_CALIBRATION_DIR
FINGERS = ("left", "right")

# Image formation constants.
RAW_SIZE = TACTILE_RAW_SIZE  # (w, h) of the raw finger frame
ROI_SIZE = TACTILE_ROI_SIZE  # (w, h) of the rectified gel patch (4:3, the pad's aspect ratio)
LED_ALPHA = 0.9  # bottom-LED gradient exp(alpha * y / H)
GEL_LEVEL = 55.0  # grey level at the top row of the gel
HOUSING_LEVEL = 12.0  # grey level of the housing around the gel
NOISE_STD = 2.0  # sensor noise on raw pixels, grey levels
PRESS_GAIN = 0.0006  # indentation depth (m) per sqrt(N) of pad force
BAND = 0.0015  # contact band behind the deepest point (m)
DEPTH_SCALE = 0.0012  # indentation (m) at which the gel is fully darkened
SHEAR_PX_PER_N = 1.2  # imprint drag (rectified px) per newton of shear along the pad


@dataclass(frozen=True)
class FingerOptics:
    """The fisheye camera and the gel's placement in its undistorted frame (different for each finger,
    like two real sensors assembled by hand)."""

    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float]
    corners: tuple[tuple[float, float], ...]  # TL, TR, BR, BL in undistorted pixels
    tint: tuple[float, float, float]
    texture_phase: float

    @property
    def camera_matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


OPTICS: dict[str, FingerOptics] = {
    "left": FingerOptics(
        fx=62.0, fy=61.0, cx=64.2, cy=47.1, dist=(0.08, -0.02, 0.004, 0.0),
        corners=((21.0, 16.5), (106.5, 15.0), (107.5, 80.0), (20.0, 81.5)),
        tint=(1.0, 0.96, 0.9), texture_phase=0.0,
    ),
    "right": FingerOptics(
        fx=60.5, fy=60.0, cx=62.8, cy=48.3, dist=(0.07, -0.015, 0.003, 0.0),
        corners=((19.5, 17.5), (105.0, 17.0), (106.0, 82.5), (19.0, 82.0)),
        tint=(0.97, 0.97, 0.92), texture_phase=1.7,
    ),
}  # fmt: skip


def gel_reference(finger: str) -> np.ndarray:
    """The noise-free no-contact gel in rectified coordinates, float32 (roi_h, roi_w, 3)."""
    optics = OPTICS[finger]
    w, h = ROI_SIZE
    y = np.arange(h, dtype=np.float32)[:, None]
    x = np.arange(w, dtype=np.float32)[None, :]
    grey = GEL_LEVEL * np.exp(LED_ALPHA * y / h) + 2.5 * np.sin(0.8 * x + optics.texture_phase) * np.cos(
        0.6 * y
    )
    return grey[..., None] * np.asarray(optics.tint, np.float32)


def indentation_map(
    depth: np.ndarray, normal_force: float, shear_down: float, gel_depth: float
) -> np.ndarray:
    """Band-method indentation (m), float32 (roi_h, roi_w), from the finger camera's depth image.

    Args:
        depth: Orthographic depth (m) from the camera plane, (roi_h, roi_w), rows top to bottom.
        normal_force: Pad normal force (N).
        shear_down: Shear along the pad's image-down direction (N); drags the imprint.
        gel_depth: Distance of the gel surface from the camera plane (m).
    """
    if normal_force <= 1e-3:
        return np.zeros_like(depth, dtype=np.float32)
    near = depth < gel_depth + BAND
    if not near.any():
        return np.zeros_like(depth, dtype=np.float32)
    delta0 = PRESS_GAIN * np.sqrt(normal_force)
    dmin = float(depth[near].min())
    ind = np.where(near, np.clip(delta0 - (depth - dmin), 0.0, None), 0.0).astype(np.float32)
    # A camera pixel integrates light over its area, so a drag of a fraction of a pixel shows as the
    # imprint's edge rows changing intensity: blend the two whole-pixel shifts around the drag.
    drag = SHEAR_PX_PER_N * shear_down
    whole = int(np.floor(drag))
    frac = np.float32(drag - whole)
    if frac == 0:  # no shear, or a whole number of rows: nothing to blend
        return _shift_rows(ind, whole)
    return (1 - frac) * _shift_rows(ind, whole) + frac * _shift_rows(ind, whole + 1)


def _shift_rows(image: np.ndarray, rows: int) -> np.ndarray:
    """`image` moved down by `rows` (up if negative), zeros where it uncovers."""
    if rows == 0:
        return image
    out = np.zeros_like(image)
    if abs(rows) >= image.shape[0]:
        return out
    if rows > 0:
        out[rows:] = image[:-rows]
    else:
        out[:rows] = image[-rows:]
    return out


def gel_image(reference: np.ndarray, indentation: np.ndarray) -> np.ndarray:
    """The lit gel with an imprint, float32 (roi_h, roi_w, 3): darker with depth, a bright rim around it."""
    press = np.clip(indentation / DEPTH_SCALE, 0.0, 1.0)
    blurred = cv2.GaussianBlur(press, (5, 5), 1.0)
    rim = np.clip(blurred - press, 0.0, None)
    return reference * (1.0 - 0.6 * press)[..., None] + 90.0 * rim[..., None]


class FingerCamera:
    """Turns gel images into raw frames (and back) for one finger; maps are built once."""

    def __init__(self, finger: str):
        if finger not in OPTICS:
            raise ValueError(f"`finger` must be one of {list(OPTICS)}, got {finger!r}")
        self.finger = finger
        self.optics = OPTICS[finger]
        self.reference = gel_reference(finger)
        cal = self.geometry_calibration
        w, h = RAW_SIZE
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
        undist = raw_to_undistorted(np.stack([xs.ravel(), ys.ravel()], axis=1), cal)
        matrix, _ = roi_transform(cal)
        rect = np.hstack([undist, np.ones((len(undist), 1))]) @ matrix.T
        rect = rect[:, :2] / rect[:, 2:]
        self._map_x = rect[:, 0].reshape(h, w).astype(np.float32)
        self._map_y = rect[:, 1].reshape(h, w).astype(np.float32)
        rw, rh = ROI_SIZE
        # The gel extends a pixel beyond the ROI corners (as on the real sensor), so the rectified border
        # never interpolates with the housing.
        inside = (
            (self._map_x >= -1.5)
            & (self._map_x <= rw + 0.5)
            & (self._map_y >= -1.5)
            & (self._map_y <= rh + 0.5)
        )
        # The housing is lit a little by the LEDs at the bottom; a hard gel border like the real frame.
        housing = HOUSING_LEVEL * (1.0 + 0.6 * (ys / h)).astype(np.float32)
        self._inside = inside[..., None].astype(np.float32)
        self._housing = (housing[..., None] * (1.0 - self._inside)).astype(np.float32)

    @cached_property
    def geometry_calibration(self) -> TactileCalibration:
        """Intrinsics and ROI of this finger (no reference): the ground truth of the render model."""
        o = self.optics
        return TactileCalibration(
            camera_matrix=o.camera_matrix,
            dist_coeffs=np.asarray(o.dist, np.float64),
            image_size=RAW_SIZE,
            roi_corners=np.asarray(o.corners, np.float64),
            roi_size=ROI_SIZE,
            roi_warp="affine",
            alpha=LED_ALPHA,
        )

    def raw_from_gel(self, gel: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """Project a gel image (float, rectified coordinates) into the raw frame, uint8 (raw_h, raw_w, 3)."""
        warped = cv2.remap(gel.astype(np.float32), self._map_x, self._map_y, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
        raw = warped * self._inside + self._housing
        if rng is not None:
            raw = raw + rng.normal(0.0, NOISE_STD, size=raw.shape).astype(np.float32)
        return np.clip(np.rint(raw), 0, 255).astype(np.uint8)

    def render_raw(self, indentation: np.ndarray | None, rng: np.random.Generator | None) -> np.ndarray:
        """The raw frame for an indentation map (None = no contact)."""
        gel = self.reference if indentation is None else gel_image(self.reference, indentation)
        return self.raw_from_gel(gel, rng)

    def render_checkerboard(
        self, rvec: np.ndarray, tvec: np.ndarray, squares: tuple[int, int] = (8, 6), square: float = 1.0
    ) -> np.ndarray:
        """A checkerboard seen through the fisheye lens at pose (rvec, tvec) (board units), uint8 RGB.

        Used to check that the package's intrinsics calibration recovers this finger's `K`, `D`: every raw
        pixel is back-projected through the *true* fisheye model onto the board plane.
        """
        o = self.optics
        w, h = RAW_SIZE
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
        pts = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
        rays = cv2.fisheye.undistortPoints(pts, o.camera_matrix, np.asarray(o.dist).reshape(4, 1)).reshape(
            -1, 2
        )
        rays = np.hstack([rays, np.ones((len(rays), 1))])  # normalised pinhole rays (x/z, y/z, 1)
        rot, _ = cv2.Rodrigues(np.asarray(rvec, np.float64))
        normal = rot[:, 2]
        t = np.asarray(tvec, np.float64).reshape(3)
        s = (normal @ t) / (rays @ normal)  # ray parameter at the board plane
        hit = rays * s[:, None] - t
        board = hit @ rot  # board coordinates (u, v, 0)
        u, v = board[:, 0] / square, board[:, 1] / square
        nx, ny = squares
        on_board = (s > 0) & (u >= -1) & (u < nx + 1) & (v >= -1) & (v < ny + 1)
        checker = ((np.floor(u) + np.floor(v)) % 2 == 0) & (u >= 0) & (u < nx) & (v >= 0) & (v < ny)
        grey = np.where(on_board, np.where(checker, 30.0, 220.0), 100.0).reshape(h, w)
        # Supersampling-free: a little blur stands in for the lens' point spread.
        grey = cv2.GaussianBlur(grey.astype(np.float32), (3, 3), 0.7)
        return np.repeat(np.clip(grey, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def no_contact_frames(finger: str, count: int, seed: int = 0) -> list[np.ndarray]:
    """`count` noisy raw no-contact frames of one finger (what `lvtg-capture-reference` would record)."""
    cam = FingerCamera(finger)
    rng = np.random.default_rng(seed)
    return [cam.render_raw(None, rng) for _ in range(count)]


def build_sim_calibration(finger: str, frames: int = 32, seed: int = 0) -> TactileCalibration:
    """The complete calibration of a sim finger: the render model's geometry plus a captured reference.

    The reference is the rectified mean of `frames` noisy no-contact raw frames, as a real capture.
    """
    from lerobot_lvtg.tactile.reference import average_frames

    cam = FingerCamera(finger)
    geometry = cam.geometry_calibration
    rectifier = TactileRectifier(geometry)
    reference = average_frames([rectifier(f) for f in no_contact_frames(finger, frames, seed)])
    return geometry.replace(reference=reference, reference_file=f"{finger}_reference.png")


def sim_finger_calibration(finger: str) -> TactileCalibration:
    """The shipped calibration of a sim finger, loaded (and validated) from ``assets/calibration``."""
    if finger not in FINGERS:
        raise ValueError(f"`finger` must be one of {list(FINGERS)}, got {finger!r}")
    path = CALIBRATION_DIR / f"{finger}.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"sim finger calibration {path} is missing; regenerate it with "
            "`python -m lerobot_lvtg.sim.fingers` (writes assets/calibration/)"
        )
    return TactileCalibration.load(path)


def main() -> None:
    """Write the sim fingers' calibration files into the package's assets (run once, shipped)."""
    CALIBRATION_DIR.mkdir(parents=True, exist_ok=True)
    for finger in FINGERS:
        path = build_sim_calibration(finger).save(CALIBRATION_DIR / f"{finger}.json")
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
