"""Shared fixtures. Every test runs offline: the Hub is unreachable here, and a test that would download
weights or a dataset is a bug."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")
os.environ.setdefault("MUJOCO_GL", "osmesa")

import pytest  # noqa: E402

from lerobot_lvtg.datasets.synthetic import SyntheticLVTGSpec, build_synthetic_dataset  # noqa: E402
from lerobot_lvtg.utils.scheduling import demote_realtime_threads  # noqa: E402


@pytest.fixture(autouse=True)
def _normal_scheduling():
    """After each test, switch back any thread a video encoder made real-time (as root, SVT-AV1 does):
    the subprocesses of later tests would inherit it and starve the machine."""
    yield
    demote_realtime_threads()


@pytest.fixture(scope="session")
def synthetic_spec() -> SyntheticLVTGSpec:
    """The spec of the shared synthetic dataset (6 episodes x 40 frames, 64x64 RGB, 48x64 tactile)."""
    return SyntheticLVTGSpec()


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory, synthetic_spec):
    """A synthetic LVTG `LeRobotDataset` v3, built once per session with LeRobot's own writer.

    Treat it as read-only; tests that modify a dataset build their own with `build_synthetic_dataset`.
    """
    root = tmp_path_factory.mktemp("lvtg_synthetic") / "dataset"
    return build_synthetic_dataset(root, synthetic_spec)
