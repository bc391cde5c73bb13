"""Import throughput: ROS bag and HDF5 episodes at the paper's 640x480 resolution.

Baselines, measured in the same run: just reading and deserialising every message of the bag with
`rosbags` (what any converter has to do), and just reading every frame of the HDF5 file with h5py. The
table gives the median over repeats of the wall time, frames per second and the ratio to the baseline.
The import itself also encodes PNG frames (tactile, lossless) and, with video, AV1 (RGB); profiling shows
that LeRobot's PNG encoding and episode statistics are nearly all of it, hence the image-writer-thread
comparison.

Run: `.venv/bin/python benchmarks/bench_import.py [--seconds 2] [--repeats 3]`.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "data_import"))

from lvtg_bag_fixtures import stream, write_bag  # noqa: E402

from lerobot_lvtg.data_import.hdf5 import HDF5ImportConfig, import_hdf5  # noqa: E402
from lerobot_lvtg.data_import.rosbag import RosbagImportConfig, TopicsConfig, import_rosbags  # noqa: E402
from lerobot_lvtg.data_import.writer import ImportDatasetConfig  # noqa: E402
from lerobot_lvtg.utils.io import write_json_atomic  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "import.json"
H, W = 480, 640


def _frames(rng, n):
    """Smooth images (random images compress unrealistically badly)."""
    base = rng.integers(0, 256, size=(H // 16, W // 16, 3), dtype=np.uint8)
    big = np.repeat(np.repeat(base, 16, 0), 16, 1)
    return [np.roll(big, i, axis=1) for i in range(n)]


def _scene(seconds: float, rng):
    cam = stream(rng, 0.0, seconds, 30, jitter_s=0.003, image_shape=(2, 2))
    left = stream(rng, 0.0, seconds, 30, jitter_s=0.003, image_shape=(2, 2))
    right = stream(rng, 0.0, seconds, 30, jitter_s=0.003, image_shape=(2, 2))
    for msgs in (cam, left, right):
        for m, img in zip(msgs, _frames(rng, len(msgs)), strict=True):
            m.payload["rgb"] = img
    joints = stream(rng, 0.0, seconds, 100, joints=[f"j{i}" for i in range(7)])
    return {"/cam": ("bgr8", cam), "/tl": ("jpeg", left), "/tr": ("jpeg", right), "/js": ("joints", joints)}


def _read_bag(bag: Path) -> int:
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return n


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    tmp = Path(tempfile.mkdtemp(prefix="lvtg_bench_import_"))
    rows = {}
    try:
        bag = write_bag(tmp / "bench.bag", _scene(args.seconds, rng))
        topics = TopicsConfig(rgb="/cam", tactile_left="/tl", tactile_right="/tr", state="/js", action="/js")
        cases = {
            "rosbag import, PNG, 0 threads": (False, 0),
            "rosbag import, PNG, 4 threads": (False, 4),
            "rosbag import, AV1 RGB, 4 threads": (True, 4),
        }
        times = {"bag read (baseline)": []} | {name: [] for name in cases}
        frames = 0
        for r in range(args.repeats):
            times["bag read (baseline)"].append(_timed(lambda: _read_bag(bag))[0])
            for name, (video, threads) in cases.items():
                root = tmp / f"bag_{video}_{threads}_{r}"
                dataset = ImportDatasetConfig(
                    repo_id="bench/bag", single_task="t", root=root, video=video, image_writer_threads=threads
                )
                cfg = RosbagImportConfig(bags=[bag], topics=topics, dataset=dataset, fps=30, progress=False)
                elapsed, result = _timed(lambda cfg=cfg: import_rosbags(cfg))
                times[name].append(elapsed)
                frames = result.num_frames
                shutil.rmtree(root)
        baseline = statistics.median(times["bag read (baseline)"])
        for name, ts in times.items():
            med = statistics.median(ts)
            rows[name] = {
                "median_s": med,
                "frames": frames,
                "fps": frames / med,
                "ratio_to_baseline": med / baseline,
            }

        import h5py

        n = int(args.seconds * 50)
        with h5py.File(tmp / "episode_0.hdf5", "w") as f:
            f.create_dataset("/observations/qpos", data=rng.normal(size=(n, 14)))
            f.create_dataset("/action", data=rng.normal(size=(n, 14)))
            for cam in ("cam_high", "tactile_left", "tactile_right"):
                f.create_dataset(f"/observations/images/{cam}", data=np.stack(_frames(rng, n)))

        def read_h5():
            with h5py.File(tmp / "episode_0.hdf5") as f:
                for cam in ("cam_high", "tactile_left", "tactile_right"):
                    for t in range(n):
                        f[f"/observations/images/{cam}"][t]

        h5_times = {"hdf5 read (baseline)": [], "hdf5 import, PNG, 4 threads": []}
        for r in range(args.repeats):
            h5_times["hdf5 read (baseline)"].append(_timed(read_h5)[0])
            root = tmp / f"h5_{r}"
            cfg = HDF5ImportConfig(
                files=[tmp / "episode_0.hdf5"],
                dataset=ImportDatasetConfig(repo_id="bench/h5", single_task="t", root=root, video=False),
                progress=False,
            )
            h5_times["hdf5 import, PNG, 4 threads"].append(_timed(lambda cfg=cfg: import_hdf5(cfg))[0])
            shutil.rmtree(root)
        baseline = statistics.median(h5_times["hdf5 read (baseline)"])
        for name, ts in h5_times.items():
            med = statistics.median(ts)
            rows[name] = {"median_s": med, "frames": n, "fps": n / med, "ratio_to_baseline": med / baseline}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    print(f"{'case':<34} {'frames':>6} {'median s':>9} {'frames/s':>9} {'x baseline':>10}")
    for name, row in rows.items():
        print(
            f"{name:<34} {row['frames']:>6} {row['median_s']:>9.3f} {row['fps']:>9.1f} {row['ratio_to_baseline']:>10.1f}"
        )
    meta = {"image_size": [W, H], "cameras": 3, "seconds": args.seconds, "repeats": args.repeats}
    write_json_atomic(RESULTS, {"config": meta, "results": rows})


if __name__ == "__main__":
    main()
