"""How much of the tactile contact signal survives LeRobot's default video encoding, versus lossless PNG.

Tactile frames with a known synthetic press (`lerobot_lvtg.datasets.synthetic`, rectified gel frames
with an LED gradient, sensor noise and a pressed blob, here at 240x320) go through each storage round
trip exactly as a LeRobot dataset stores them:

* `png`: LeRobot's image storage (PIL PNG, what `dtype: image` features write) -- the baseline;
* `av1_default`: LeRobot's default video encoder (`rgb_encoder_defaults()`: libsvtav1, crf 30, g 2,
  yuv420p) through LeRobot's own `encode_video_frames` / `decode_video_frames` (pyav);
* other encoder settings that `--dataset.rgb_encoder.*` accepts, to look for a tactile-safe video setting.

For each, the frames are enhanced against the no-contact reference (dark / bright channels, gain 3, as
the policy sees them) and compared with the enhancement of the original frames. Two press depths: the
synthetic default (45 grey levels at the centre) and a light touch (8 grey levels).

    python benchmarks/bench_tactile_storage.py            # ~1 min on 2 cores
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from lerobot.configs.video import RGBEncoderConfig, rgb_encoder_defaults
from lerobot.datasets.video_utils import decode_video_frames, encode_video_frames
from PIL import Image

from lerobot_lvtg.datasets.synthetic import (
    TACTILE_LEFT_KEY,
    SyntheticLVTGSpec,
    generate_episode,
    tactile_reference,
)
from lerobot_lvtg.tactile.enhance import TactileEnhancer, grey_levels
from lerobot_lvtg.utils.io import write_json_atomic

RESULTS = Path(__file__).parent / "results" / "tactile_storage.json"


def video_settings() -> dict[str, RGBEncoderConfig]:
    """LeRobot's default plus candidate settings (only those this machine's PyAV can encode)."""
    settings = {"av1_default (crf30, yuv420p)": rgb_encoder_defaults()}
    candidates = {
        "av1 crf10 yuv420p": {"vcodec": "libsvtav1", "crf": 10},
        "h264 crf0 yuv444p": {"vcodec": "h264", "crf": 0, "pix_fmt": "yuv444p", "preset": "ultrafast"},
    }
    for name, kwargs in candidates.items():
        try:
            settings[name] = RGBEncoderConfig(**kwargs)
        except (ValueError, ImportError) as e:  # codec or pixel format not available here
            print(f"skipping {name}: {e}")
    return settings


def roundtrip_png(frames: np.ndarray, tmp: Path) -> tuple[np.ndarray, int]:
    out, size = [], 0
    for i, frame in enumerate(frames):
        path = tmp / f"frame-{i:06d}.png"
        Image.fromarray(frame).save(path)
        size += path.stat().st_size
        out.append(np.asarray(Image.open(path).convert("RGB")))
    return np.stack(out), size


def roundtrip_video(
    frames: np.ndarray, tmp: Path, encoder: RGBEncoderConfig, fps: int
) -> tuple[np.ndarray, int]:
    imgs = tmp / "imgs"
    imgs.mkdir(exist_ok=True)
    for i, frame in enumerate(frames):
        Image.fromarray(frame).save(imgs / f"frame-{i:06d}.png")
    video = tmp / "video.mp4"
    encode_video_frames(imgs, video, fps, video_encoder=encoder, encoder_threads=2, overwrite=True)
    timestamps = [i / fps for i in range(len(frames))]
    decoded = decode_video_frames(video, timestamps, tolerance_s=1e-3, backend="pyav", return_uint8=True)
    return decoded.permute(0, 2, 3, 1).numpy(), video.stat().st_size


def contact_metrics(
    original: np.ndarray, stored: np.ndarray, enhancer: TactileEnhancer, contact: np.ndarray
) -> dict:
    """Errors of the stored frames, in grey levels, against the original frames."""
    raw_err = np.abs(
        grey_levels(stored.reshape(-1, *stored.shape[2:]))
        - grey_levels(original.reshape(-1, *original.shape[2:]))
    )
    enh_o = np.stack([enhancer(f) for f in original]).astype(np.float64)
    enh_s = np.stack([enhancer(f) for f in stored]).astype(np.float64)
    err = np.abs(enh_s - enh_o)
    touching = contact > 0.5
    dark_o, dark_s = enh_o[touching, ..., 0], enh_s[touching, ..., 0]
    return {
        "raw_grey_mae": float(raw_err.mean()),
        "raw_grey_max": float(raw_err.max()),
        "dark_mae": float(err[..., 0].mean()),
        "bright_mae": float(err[..., 1].mean()),
        "dark_max": float(err[..., 0].max()),
        # Contact "image" the policy sees: correlation of the dark channel with the original's, in contact.
        "dark_corr_in_contact": float(np.corrcoef(dark_o.ravel(), dark_s.ravel())[0, 1]),
        # Spurious signal without contact (noise or codec artefacts amplified by the gain).
        "dark_bright_mean_no_contact": float(enh_s[~touching][..., :2].mean()),
        "dark_bright_mean_no_contact_original": float(enh_o[~touching][..., :2].mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=40, help="frames per press depth")
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--width", type=int, default=320)
    args = parser.parse_args()

    base = SyntheticLVTGSpec(
        num_episodes=1, episode_length=args.frames, tactile_size=(args.height, args.width)
    )
    results = {"frames": args.frames, "size": [args.width, args.height], "rows": []}
    settings = video_settings()
    for depth in (base.press_depth, 8.0):
        spec = replace(base, press_depth=depth)
        episode = generate_episode(spec, 0)
        frames, contact = episode[TACTILE_LEFT_KEY], episode["contact"]
        reference = tactile_reference(spec, 0)
        enhancer = TactileEnhancer(reference, alpha=spec.led_alpha, gain=3.0)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            stored, size = roundtrip_png(frames, Path(tmp))
            rows = [("png (lossless, LeRobot image)", stored, size, time.perf_counter() - t0)]
        for name, encoder in settings.items():
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                stored, size = roundtrip_video(frames, Path(tmp), encoder, spec.fps)
                rows.append((name, stored, size, time.perf_counter() - t0))
        for name, stored, size, seconds in rows:
            metrics = contact_metrics(frames, stored, enhancer, contact)
            results["rows"].append(
                {"press_depth": depth, "storage": name, "kib_per_frame": size / 1024 / len(frames),
                 "roundtrip_s": seconds, **metrics}
            )  # fmt: skip

    header = (
        f"{'press':>5} | {'storage':<30} | {'KiB/frame':>9} | {'raw MAE':>7} | {'raw max':>7} | "
        f"{'dark MAE':>8} | {'bright MAE':>10} | {'dark max':>8} | {'dark corr':>9} | {'no-contact d+b':>14}"
    )
    print(f"\nTactile storage round trip, {args.width}x{args.height}, {args.frames} frames per press depth "
          "(errors in grey levels; enhanced channels with gain 3)")  # fmt: skip
    print(header)
    print("-" * len(header))
    for r in results["rows"]:
        print(
            f"{r['press_depth']:>5.0f} | {r['storage']:<30} | {r['kib_per_frame']:>9.2f} | {r['raw_grey_mae']:>7.2f} | "
            f"{r['raw_grey_max']:>7.1f} | {r['dark_mae']:>8.2f} | {r['bright_mae']:>10.2f} | {r['dark_max']:>8.1f} | "
            f"{r['dark_corr_in_contact']:>9.3f} | {r['dark_bright_mean_no_contact']:>6.2f} (orig {r['dark_bright_mean_no_contact_original']:.2f})"
        )
    write_json_atomic(RESULTS, results)
    print(f"\nwrote {RESULTS}")


if __name__ == "__main__":
    main()
