"""Is the tactile stream of a dataset alive? A summary and a contact sheet, for any LVTG `LeRobotDataset`.

For every tactile key (`observation.images.tactile*`) the summary gives its frame size, how it is stored
(PNG images are lossless; LeRobot's video is lossy AV1/yuv420p unless the codec says otherwise), whether
a calibration is stored with the dataset (`meta/lvtg_calibration/`, hash-checked by
`load_dataset_calibrations`) and matches the stored (rectified) frame size, and, when the calibration
has a no-contact reference, the number of frames with contact per episode.

Contact is detected on the enhancement's dark channel (`TactileEnhancer`, paper "Contact Information
Enhancement"): dark = gain * max(0, I'_ref - I'_cur), so dark / gain is how much darker than the
reference the gel is, in attenuation-corrected grey levels. A frame is in contact when the mean of
dark / gain over the patch exceeds `contact_threshold` grey levels. Grey-level noise of standard
deviation s alone gives a mean of about 0.4 * s * mean(W) (0.4 s is the mean of max(0, noise); W(y) <= 1
is the attenuation mask, mean 0.69 for alpha = 0.8): 0.28 for the synthetic dataset's noise, where
presses of 20 % of full depth or more give 0.79 and more. The default 0.5 stays above the noise floor
for noise up to s ~ 1.8 grey levels (0.5 / (0.4 * 0.69)); raise it for noisier sensors (the summary
keeps every frame's value in `contact_energy`).

The contact sheet shows, at a few evenly spaced timestamps of one episode, each RGB camera and each
finger's stored frame beside its enhanced frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from lerobot.utils.constants import OBS_IMAGES

from lerobot_lvtg.constants import is_tactile_key
from lerobot_lvtg.utils.errors import UsageError

LOSSLESS_VIDEO_CODECS = ("ffv1", "png", "rawvideo")
SHEET_TILE_HEIGHT = 96  # px; tiles are scaled to this height (nearest neighbour, so pixels stay visible)
SHEET_LABEL_HEIGHT = 16
DEFAULT_CONTACT_THRESHOLD = 0.5  # grey levels of mean darkening (module docstring)


@dataclass
class TactileSummary:
    """What `inspect_dataset` found for one tactile key."""

    key: str
    camera: str
    shape: tuple[int, ...]
    storage: str
    lossless: bool
    calibration: str  # "present", "missing" or "invalid: <reason>"
    calibration_hash: str | None = None
    calibration_size_matches: bool | None = None
    has_reference: bool = False
    contact_frames: dict[int, int] | None = None
    episode_frames: dict[int, int] = field(default_factory=dict)
    contact_energy: dict[int, list[float]] = field(default_factory=dict)


@dataclass
class DatasetSummary:
    """Summary of a dataset's tactile streams."""

    repo_id: str
    root: Path
    fps: int
    num_episodes: int
    num_frames: int
    rgb_keys: list[str]
    tactile: list[TactileSummary]
    contact_threshold: float

    def format(self) -> str:
        """Human-readable text (what `lvtg-inspect` prints)."""
        lines = [
            f"{self.repo_id} at {self.root}: {self.num_episodes} episodes, {self.num_frames} frames, {self.fps} fps",
            f"RGB cameras: {', '.join(self.rgb_keys) or 'none'}",
        ]
        if not self.tactile:
            lines.append("No tactile keys (observation.images.tactile*).")
        for t in self.tactile:
            h, w = t.shape[:2]
            lines.append(f"{t.key}: {w}x{h}, {t.storage} ({'lossless' if t.lossless else 'LOSSY'})")
            calib = t.calibration
            if t.calibration == "present":
                match = "matches" if t.calibration_size_matches else "DOES NOT match"
                calib = f"present (hash {t.calibration_hash[:12]}), rectified size {match} the frames"
                calib += ", reference stored" if t.has_reference else ", no reference"
            lines.append(f"  calibration: {calib}")
            if t.contact_frames is None:
                lines.append("  contact: not computed (needs a calibration with a no-contact reference)")
            else:
                per_ep = ", ".join(f"ep {e}: {n}/{t.episode_frames[e]}" for e, n in t.contact_frames.items())
                lines.append(
                    f"  frames with contact (mean darkening > {self.contact_threshold} grey levels): {per_ep}"
                )
        return "\n".join(lines)


def _storage(feature: dict) -> tuple[str, bool]:
    if feature["dtype"] == "image":
        return "PNG images", True
    info = feature.get("info") or {}
    codec, pix_fmt = info.get("video.codec", "?"), info.get("video.pix_fmt", "?")
    return f"video {codec}/{pix_fmt}", codec in LOSSLESS_VIDEO_CODECS


def _to_uint8(image) -> np.ndarray:
    """A LeRobot image (float CHW tensor in [0, 1]) as uint8 HWC."""
    array = image.numpy() if hasattr(image, "numpy") else np.asarray(image)
    if array.ndim == 3 and array.shape[0] in (1, 3) and array.shape[-1] not in (1, 3):
        array = array.transpose(1, 2, 0)
    if array.dtype != np.uint8:
        array = np.clip(np.rint(array * 255.0), 0, 255).astype(np.uint8)
    return array


def _episode_range(dataset, episode: int) -> tuple[int, int]:
    # A dataset fresh from `create()`/`finalize()` has not loaded its episode table yet.
    dataset.meta.ensure_readable()
    row = dataset.meta.episodes[int(episode)]
    return int(row["dataset_from_index"]), int(row["dataset_to_index"])


def _frames(dataset, key: str, start: int, stop: int, batch: int = 64):
    """uint8 frames of one key for absolute indices [start, stop)."""
    if dataset.features[key]["dtype"] == "image":
        for a in range(start, stop, batch):
            for image in dataset.hf_dataset[a : min(stop, a + batch)][key]:
                yield _to_uint8(image)
    else:  # video: decode through the dataset
        for i in range(start, stop):
            yield _to_uint8(dataset[i][key])


def mean_darkening(enhancer, frame: np.ndarray) -> float:
    """Mean of dark / gain over the patch: attenuation-corrected grey levels darker than the reference."""
    return float(enhancer(frame)[..., 0].astype(np.float64).mean() / enhancer.gain)


def inspect_dataset(dataset, contact_threshold: float = DEFAULT_CONTACT_THRESHOLD) -> DatasetSummary:
    """Summarise the tactile streams of a loaded `LeRobotDataset` (module docstring)."""
    from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations_by_camera
    from lerobot_lvtg.tactile.calibration import CalibrationError
    from lerobot_lvtg.tactile.enhance import TactileEnhancer

    try:
        calibrations, camera_errors = load_dataset_calibrations_by_camera(dataset.root)
        calib_error = None
    except CalibrationError as e:  # the index itself: no finger's calibration can be used
        calibrations, camera_errors, calib_error = {}, {}, str(e)
    camera_keys = list(dataset.meta.camera_keys)
    tactile_keys = [k for k in camera_keys if is_tactile_key(k)]
    summaries = []
    for key in tactile_keys:
        feature = dataset.features[key]
        camera = key[len(OBS_IMAGES) + 1 :]
        storage, lossless = _storage(feature)
        calib = calibrations.get(camera)
        error = str(camera_errors[camera]) if camera in camera_errors else calib_error
        status = "present" if calib is not None else (f"invalid: {error}" if error else "missing")
        summary = TactileSummary(key, camera, tuple(feature["shape"]), storage, lossless, status)
        if calib is not None:
            h, w = feature["shape"][:2]
            summary.calibration_hash = calib.content_hash()
            summary.calibration_size_matches = (w, h) == tuple(calib.roi_size)
            summary.has_reference = calib.reference is not None
        if calib is not None and calib.reference is not None and summary.calibration_size_matches:
            enhancer = TactileEnhancer(calib.reference, calib.alpha, calib.gain)
            summary.contact_frames = {}
            for ep in range(dataset.meta.total_episodes):
                start, stop = _episode_range(dataset, ep)
                energy = [mean_darkening(enhancer, f) for f in _frames(dataset, key, start, stop)]
                summary.contact_energy[ep] = energy
                summary.contact_frames[ep] = int(sum(e > contact_threshold for e in energy))
                summary.episode_frames[ep] = stop - start
        else:
            for ep in range(dataset.meta.total_episodes):
                start, stop = _episode_range(dataset, ep)
                summary.episode_frames[ep] = stop - start
        summaries.append(summary)
    return DatasetSummary(
        repo_id=dataset.repo_id,
        root=Path(dataset.root),
        fps=int(dataset.fps),
        num_episodes=int(dataset.meta.total_episodes),
        num_frames=int(dataset.meta.total_frames),
        rgb_keys=[k for k in camera_keys if k not in tactile_keys],
        tactile=summaries,
        contact_threshold=float(contact_threshold),
    )


def _tile(image: np.ndarray, label: str) -> np.ndarray:
    h, w = image.shape[:2]
    scale = max(1, round(SHEET_TILE_HEIGHT / h))
    body = cv2.resize(image, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    header = np.full((SHEET_LABEL_HEIGHT, body.shape[1], 3), 255, np.uint8)
    cv2.putText(
        header, label, (2, SHEET_LABEL_HEIGHT - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA
    )
    return np.concatenate([header, body], axis=0)


def _hstack(tiles: list[np.ndarray], gap: int = 4) -> np.ndarray:
    height = max(t.shape[0] for t in tiles)
    padded = []
    for t in tiles:
        pad = np.full((height - t.shape[0], t.shape[1], 3), 255, np.uint8)
        padded += [np.concatenate([t, pad], axis=0), np.full((height, gap, 3), 255, np.uint8)]
    return np.concatenate(padded[:-1], axis=1)


def contact_sheet(dataset, episode: int = 0, num_timestamps: int = 4) -> tuple[np.ndarray, list[int]]:
    """RGB uint8 contact sheet of one episode and the frame indices shown (rows = timestamps).

    Columns: every RGB camera, then per tactile camera the stored frame and (with a calibration that has
    a reference) its enhanced image [dark, bright, corrected reference] as RGB.
    """
    from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations_by_camera
    from lerobot_lvtg.tactile.calibration import CalibrationError
    from lerobot_lvtg.tactile.enhance import TactileEnhancer

    if not 0 <= episode < dataset.meta.total_episodes:
        raise UsageError(
            f"`episode` {episode} is out of range (the dataset has {dataset.meta.total_episodes})"
        )
    if int(num_timestamps) < 1:
        raise UsageError(f"`num_timestamps` must be >= 1, got {num_timestamps}")
    try:
        calibrations, _ = load_dataset_calibrations_by_camera(dataset.root)  # the fingers that load
    except CalibrationError:
        calibrations = {}
    start, stop = _episode_range(dataset, episode)
    n = max(1, min(int(num_timestamps), stop - start))
    picks = sorted({int(round(x)) for x in np.linspace(start, stop - 1, n)})
    keys = list(dataset.meta.camera_keys)
    enhancers = {}
    for key in keys:
        calib = calibrations.get(key[len(OBS_IMAGES) + 1 :])
        shape = tuple(dataset.features[key]["shape"][:2])
        if (
            is_tactile_key(key)
            and calib is not None
            and calib.reference is not None
            and calib.reference.shape[:2] == shape
        ):
            enhancers[key] = TactileEnhancer(calib.reference, calib.alpha, calib.gain)
    rows = []
    for idx in picks:
        item = dataset[idx]
        tiles = []
        for key in keys:
            name = key[len(OBS_IMAGES) + 1 :]
            image = _to_uint8(item[key])
            if is_tactile_key(key):
                tiles.append(_tile(image, f"{name} raw"))
                if key in enhancers:
                    tiles.append(_tile(enhancers[key](image), f"{name} enhanced"))
                else:
                    blank = np.full_like(image, 128)
                    tiles.append(_tile(blank, f"{name}: no reference"))
            else:
                tiles.append(_tile(image, name))
        t = float(item["timestamp"])
        label = _tile(np.full((SHEET_TILE_HEIGHT, 90, 3), 255, np.uint8), f"t={t:.2f}s #{idx - start}")
        rows.append(_hstack([label] + tiles))
    width = max(r.shape[1] for r in rows)
    rows = [
        np.concatenate([r, np.full((r.shape[0], width - r.shape[1], 3), 255, np.uint8)], axis=1) for r in rows
    ]
    spacer = np.full((4, width, 3), 255, np.uint8)
    sheet = np.concatenate([part for r in rows for part in (r, spacer)][:-1], axis=0)
    return sheet, [p - start for p in picks]
