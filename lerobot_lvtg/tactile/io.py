"""Reading calibration inputs: image folders, glob patterns, single images and video files."""

from __future__ import annotations

import glob
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from lerobot_lvtg.constants import IMAGE_FILE_SUFFIXES, VIDEO_FILE_SUFFIXES
from lerobot_lvtg.tactile.calibration import CalibrationError


def read_image_rgb(path: str | Path) -> np.ndarray:
    """An image file as RGB uint8 (H, W, 3); raises `CalibrationError` naming the file."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise CalibrationError(f"cannot read image {path}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _image_paths(source: str) -> list[Path]:
    path = Path(source)
    if path.is_dir():
        paths = [p for p in sorted(path.iterdir()) if p.suffix.lower() in IMAGE_FILE_SUFFIXES]
    elif any(ch in source for ch in "*?["):
        paths = [Path(p) for p in sorted(glob.glob(source)) if Path(p).suffix.lower() in IMAGE_FILE_SUFFIXES]
    elif path.is_file():
        paths = [path]
    else:
        raise CalibrationError(
            f"{source} is neither an image, a video, a folder nor a glob pattern that matches"
        )
    if not paths:
        raise CalibrationError(f"no images ({', '.join(IMAGE_FILE_SUFFIXES)}) found in {source}")
    return paths


def iter_frames(source: str | Path, limit: int | None = None) -> Iterator[tuple[str, np.ndarray]]:
    """Yield (name, RGB uint8 frame) from a folder, glob, image file or video file (first `limit`)."""
    source = str(source)
    if Path(source).is_file() and Path(source).suffix.lower() in VIDEO_FILE_SUFFIXES:
        capture = cv2.VideoCapture(source)
        if not capture.isOpened():
            raise CalibrationError(f"cannot open video {source}")
        try:
            index = 0
            while limit is None or index < limit:
                ok, frame = capture.read()
                if not ok:
                    break
                yield f"{Path(source).name}#{index}", cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                index += 1
        finally:
            capture.release()
        return
    for i, path in enumerate(_image_paths(source)):
        if limit is not None and i >= limit:
            break
        yield path.name, read_image_rgb(path)
