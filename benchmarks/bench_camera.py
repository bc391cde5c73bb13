"""Delivered FPS and latency of the LVTG camera versus LeRobot's plain OpenCV camera, same source, one run.

The source is a simulated 640x480 camera at 90 FPS behind OpenCV's `VideoCapture` interface (patched
in, as LeRobot's own camera tests do): each `read()` blocks until the next frame is due, like a V4L2
device, and logs the time it returned the frame. Both cameras run LeRobot's read thread on it; a
consumer polls `read_latest()` every 0.5 ms. For every new frame it sees:

    latency = time seen by the consumer - time the source delivered that frame

(the frame's delivery time is the last source delivery before the camera published it, from the
camera's own `latest_timestamp`). Delivered fraction = distinct frames seen / frames the source
delivered. The LVTG camera runs with a 640x480 fisheye calibration (ROI 480x180, the paper's 80x30 mm
gel) in `rectified` (the recording default) and `enhanced` output. By default the process is pinned to
one CPU core ("90 FPS per finger on one core"), cameras run one after another, alternating, and medians
over the rounds are reported.

    python benchmarks/bench_camera.py              # ~1 min
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time
from bisect import bisect_right
from pathlib import Path

import cv2
import numpy as np

RESULTS = Path(__file__).parent / "results" / "camera.json"
WIDTH, HEIGHT, SOURCE_FPS = 640, 480, 90


class SimulatedDevice:
    """A 640x480 camera paced at `SOURCE_FPS`; logs when each frame is returned."""

    frames: list[np.ndarray] = []
    last: SimulatedDevice | None = None

    def __init__(self, index, backend=None):
        self.opened = True
        self.deliveries: list[float] = []
        self._next = None
        self._lock = threading.Lock()
        SimulatedDevice.last = self

    def isOpened(self):  # noqa: N802
        return self.opened

    def get(self, prop):
        return {
            cv2.CAP_PROP_FRAME_WIDTH: WIDTH,
            cv2.CAP_PROP_FRAME_HEIGHT: HEIGHT,
            cv2.CAP_PROP_FPS: SOURCE_FPS,
        }.get(prop, 0.0)

    def set(self, prop, value):
        return value == self.get(prop)

    def read(self):
        period = 1.0 / SOURCE_FPS
        now = time.perf_counter()
        if self._next is None or now - self._next > period:
            self._next = now  # a real sensor drops what the reader missed; it does not burst
        if self._next > now:
            time.sleep(self._next - now)
        self._next += period
        frame = self.frames[len(self.deliveries) % len(self.frames)]
        self.deliveries.append(time.perf_counter())
        return True, frame

    def release(self):
        self.opened = False

    def getBackendName(self):  # noqa: N802
        return "SIMULATED"


def make_source_frames(n: int = 8) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    y = np.arange(HEIGHT, dtype=np.float64)[:, None, None]
    base = 50 * np.exp(0.8 * y / HEIGHT) * np.ones((HEIGHT, WIDTH, 3))
    return [np.clip(base + rng.normal(0, 2, base.shape), 0, 255).astype(np.uint8) for _ in range(n)]


def make_calibration(path: Path, reference_raw: np.ndarray):
    from lerobot_lvtg.tactile.calibration import TactileCalibration
    from lerobot_lvtg.tactile.rectify import TactileRectifier

    cal = TactileCalibration(
        camera_matrix=np.array([[330.0, 0.0, 319.5], [0.0, 330.0, 239.5], [0.0, 0.0, 1.0]]),
        dist_coeffs=np.array([0.06, -0.02, 0.004, -0.001]),
        image_size=(WIDTH, HEIGHT),
        roi_corners=np.array([[90.0, 150.0], [550.0, 145.0], [555.0, 330.0], [85.0, 335.0]]),
        roi_size=(480, 180),
        alpha=0.8,
    )
    cal = cal.replace(reference=TactileRectifier(cal)(cv2.cvtColor(reference_raw, cv2.COLOR_BGR2RGB)))
    return cal.save(path)


def measure(camera, duration_s: float) -> dict:
    """Poll `read_latest()` for `duration_s`; latencies and delivered fraction of one connected camera."""
    device = SimulatedDevice.last
    latencies, seen = [], 0
    previous = None
    start_deliveries = len(device.deliveries)
    end = time.perf_counter() + duration_s
    while time.perf_counter() < end:
        with camera.frame_lock:
            frame, published = camera.latest_frame, camera.latest_timestamp
        now = time.perf_counter()
        if frame is not None and frame is not previous:
            previous = frame
            camera.read_latest()  # what a robot calls; checks age and thread health
            deliveries = device.deliveries
            k = bisect_right(deliveries, published) - 1
            if k >= start_deliveries:
                seen += 1
                latencies.append((now - deliveries[k]) * 1e3)
        time.sleep(0.0005)
    delivered = len(device.deliveries) - start_deliveries
    return {
        "source_frames": delivered,
        "frames_seen": seen,
        "delivered_fraction": seen / max(delivered, 1),
        "fps_seen": seen / duration_s,
        "latency_ms_median": statistics.median(latencies),
        "latency_ms_p95": float(np.percentile(latencies, 95)),
    }


def processing_ms(camera, frames: list[np.ndarray], repeats: int = 200) -> float:
    """Median time of the LVTG camera's per-frame processing (`_postprocess_image`), one thread."""
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        camera._postprocess_image(frames[i % len(frames)])
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--duration", type=float, default=4.0, help="seconds per camera and round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--all-cores", action="store_true", help="do not pin the process to one core")
    args = parser.parse_args()
    if not args.all_cores and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)

    from lerobot.cameras.opencv import OpenCVCamera, OpenCVCameraConfig

    from lerobot_lvtg.cameras.lvtg import LVTGCamera, LVTGCameraConfig

    SimulatedDevice.frames = make_source_frames()
    cv2.VideoCapture = SimulatedDevice  # what OpenCVCamera.connect and LVTGCamera.connect open
    import tempfile

    tmp = Path(tempfile.mkdtemp())
    cal_path = make_calibration(tmp / "bench_cal.json", SimulatedDevice.frames[0])
    common = {"index_or_path": 0, "fps": SOURCE_FPS, "width": WIDTH, "height": HEIGHT, "warmup_s": 0}
    cameras = {
        "opencv (baseline)": lambda: OpenCVCamera(OpenCVCameraConfig(**common)),
        "lvtg rectified": lambda: LVTGCamera(
            LVTGCameraConfig(**common, calibration_path=cal_path, drift_threshold=None)
        ),
        "lvtg enhanced": lambda: LVTGCamera(
            LVTGCameraConfig(**common, calibration_path=cal_path, output="enhanced", drift_threshold=None)
        ),
    }
    rounds: dict[str, list[dict]] = {name: [] for name in cameras}
    for _ in range(args.rounds):
        for name, make in cameras.items():
            camera = make()
            camera.connect()
            try:
                time.sleep(0.3)
                rounds[name].append(measure(camera, args.duration))
            finally:
                camera.disconnect()

    results = {
        "source": f"{WIDTH}x{HEIGHT} @ {SOURCE_FPS} FPS",
        "pinned_one_core": not args.all_cores,
        "cameras": {},
    }
    base_latency = statistics.median(r["latency_ms_median"] for r in rounds["opencv (baseline)"])
    for name, runs in rounds.items():
        summary = {
            key: statistics.median(r[key] for r in runs)
            for key in ("delivered_fraction", "fps_seen", "latency_ms_median", "latency_ms_p95")
        }
        summary["added_latency_ms_median"] = summary["latency_ms_median"] - base_latency
        summary["output_shape"] = None
        if name.startswith("lvtg"):
            camera = cameras[name]()
            summary["output_shape"] = list(camera._postprocess_image(SimulatedDevice.frames[0]).shape)
            summary["processing_ms_median"] = processing_ms(camera, SimulatedDevice.frames)
        results["cameras"][name] = summary

    header = f"{'camera':<18} | {'output':>12} | {'delivered':>9} | {'FPS':>6} | {'lat. med':>8} | {'lat. p95':>8} | {'added':>6} | {'proc.':>6}"
    print(f"\nSource {results['source']}, {args.rounds} rounds x {args.duration:.0f} s, "
          f"{'one core' if not args.all_cores else 'all cores'}; latency = delivery -> read_latest (ms)")  # fmt: skip
    print(header)
    print("-" * len(header))
    for name, s in results["cameras"].items():
        shape = "x".join(map(str, s["output_shape"][:2][::-1])) if s["output_shape"] else f"{WIDTH}x{HEIGHT}"
        proc = f"{s['processing_ms_median']:.2f}" if "processing_ms_median" in s else "-"
        print(
            f"{name:<18} | {shape:>12} | {100 * s['delivered_fraction']:>8.1f}% | {s['fps_seen']:>6.1f} | "
            f"{s['latency_ms_median']:>8.2f} | {s['latency_ms_p95']:>8.2f} | {s['added_latency_ms_median']:>6.2f} | {proc:>6}"
        )
    from lerobot_lvtg.utils.io import write_json_atomic

    write_json_atomic(RESULTS, results)
    print(f"\nwrote {RESULTS}")


if __name__ == "__main__":
    main()
