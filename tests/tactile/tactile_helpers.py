"""Synthetic ground truth shared by the tactile tests (imported by name; pytest puts this folder on sys.path)."""

import numpy as np

from lerobot_lvtg.tactile.calibration import TactileCalibration


def smooth_gel(height: int, width: int, seed: int = 0) -> np.ndarray:
    """A smooth textured RGB gel image, uint8 (H, W, 3): low-frequency sinusoids, no aliasing."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    img = np.zeros((height, width, 3))
    for c in range(3):
        for _ in range(3):
            fx, fy, ph = rng.uniform(0.02, 0.12), rng.uniform(0.02, 0.12), rng.uniform(0, 2 * np.pi)
            img[..., c] += 25 * np.sin(fx * x + fy * y + ph)
    return np.clip(120 + img, 0, 255).astype(np.uint8)


def fisheye_calibration(width: int = 160, height: int = 120, **changes) -> TactileCalibration:
    """A fisheye calibration with a mild but real distortion and a rotated ROI inside the frame."""
    kwargs = {
        "camera_matrix": [[90.0, 0.0, 79.0], [0.0, 91.0, 60.5], [0.0, 0.0, 1.0]],
        "dist_coeffs": [0.05, -0.02, 0.01, -0.002],
        "image_size": (width, height),
        "roi_corners": [[40.0, 30.0], [118.0, 36.0], [114.0, 88.0], [36.0, 82.0]],
        "roi_size": (64, 40),
        "alpha": 0.7,
    }
    kwargs.update(changes)
    return TactileCalibration(**kwargs)


def render_fisheye_checkerboards(
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray,
    image_size: tuple[int, int],
    num_views: int,
    squares: tuple[int, int] = (7, 10),
    square_mm: float = 15.0,
    supersample: int = 2,
    seed: int = 0,
):
    """Render a checkerboard (rows x columns squares, white margin) through a known fisheye camera.

    The ray of every sub-pixel sample comes from inverting the fisheye model once per camera
    (`cv2.fisheye.undistortPoints`); per view, the rays are intersected with the board plane (a
    homography) and the board texture is sampled there, then the samples are box-averaged to pixels.
    Returns a list of uint8 grey images and the list of (rvec, tvec) poses.
    """
    import cv2

    rng = np.random.default_rng(seed)
    w, h = image_size
    k = supersample
    ys, xs = np.mgrid[0 : h * k, 0 : w * k].astype(np.float64)
    pixels = np.stack([(xs + 0.5) / k - 0.5, (ys + 0.5) / k - 0.5], axis=-1).reshape(-1, 1, 2)
    rays = cv2.fisheye.undistortPoints(pixels, camera_matrix, dist_coeffs.reshape(4, 1)).astype(np.float32)
    rows, cols = squares
    board_w, board_h = cols * square_mm, rows * square_mm
    margin = square_mm
    px_per_mm = 8.0
    # Texture of the board plane, pixel centres at ((X + margin) * px_per_mm, (Y + margin) * px_per_mm).
    tex_h, tex_w = int((board_h + 2 * margin) * px_per_mm), int((board_w + 2 * margin) * px_per_mm)
    ty, tx = np.mgrid[0:tex_h, 0:tex_w]
    bx, by = tx / px_per_mm - margin, ty / px_per_mm - margin
    inside = (bx >= 0) & (bx < board_w) & (by >= 0) & (by < board_h)
    black = inside & ((np.floor(bx / square_mm) + np.floor(by / square_mm)) % 2 == 0)
    texture = np.where(black, 25, 235).astype(np.uint8)
    to_texture = np.array([[px_per_mm, 0, margin * px_per_mm], [0, px_per_mm, margin * px_per_mm], [0, 0, 1]])
    corners3d = np.array(
        [[-margin, -margin, 0], [board_w + margin, -margin, 0], [board_w + margin, board_h + margin, 0]]
        + [[-margin, board_h + margin, 0]],
        np.float64,
    ).reshape(-1, 1, 3)
    images, poses = [], []
    while len(images) < num_views:
        rvec = (rng.uniform(-0.6, 0.6, size=3) * np.array([1.0, 1.0, 0.5])).reshape(3, 1)
        rot, _ = cv2.Rodrigues(rvec)
        depth = rng.uniform(110, 170)
        centre = np.array([rng.uniform(-0.35, 0.35) * depth, rng.uniform(-0.3, 0.3) * depth, depth])
        tvec = (centre - rot @ np.array([board_w / 2, board_h / 2, 0.0])).reshape(3, 1)
        # Keep only poses where the whole board, margin included, is inside the frame.
        projected, _ = cv2.fisheye.projectPoints(
            corners3d, rvec, tvec, camera_matrix, dist_coeffs.reshape(4, 1)
        )
        projected = projected.reshape(-1, 2)
        if not (
            (projected > 2).all() and (projected[:, 0] < w - 3).all() and (projected[:, 1] < h - 3).all()
        ):
            continue
        ray_to_texture = to_texture @ np.linalg.inv(np.hstack([rot[:, :2], tvec]))
        maps = cv2.perspectiveTransform(rays, ray_to_texture).reshape(h * k, w * k, 2)
        sampled = cv2.remap(
            texture, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=90
        ).astype(np.float64)
        img = sampled.reshape(h, k, w, k).mean(axis=(1, 3)) + rng.normal(0, 1.5, (h, w))
        images.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
        poses.append((rvec, tvec))
    return images, poses
