"""Fixtures of the importer tests: a recording stand-in for `rerun` and patched Hub calls."""

import sys
import types
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

# The bag/HDF5 writing helpers live beside the tests.
sys.path.insert(0, str(Path(__file__).parent))


class _Logged:
    """What LeRobot's dataset viz sent to rerun: entity path -> list of logged arrays."""

    def __init__(self):
        self.logged = defaultdict(list)
        self.saved = []


@pytest.fixture
def monitor_rerun(monkeypatch):
    """A minimal `rerun` module that records `rr.log` calls, so `lerobot-dataset-viz`'s own code path
    (dataset -> DataLoader -> per-frame logging -> `rr.save`) runs without the rerun-sdk installed."""
    state = _Logged()
    rr = types.ModuleType("rerun")
    bp = types.ModuleType("rerun.blueprint")

    class Image:
        def __init__(self, image):
            self.image = np.asarray(image)

        def compress(self):
            return self

    def log(path, entity=None, *args, **kwargs):
        value = entity.image if isinstance(entity, Image) else np.asarray(entity)
        state.logged[path].append(value)

    def save(path):
        Path(path).write_bytes(b"rrd")
        state.saved.append(Path(path))

    rr.Image = Image
    rr.Scalars = lambda values: np.asarray(values)
    rr.SeriesLines = lambda **kw: kw
    rr.DepthImage = lambda *a, **kw: np.asarray(a[0])
    rr.components = types.SimpleNamespace(Colormap=types.SimpleNamespace(Viridis="viridis"))
    rr.init = lambda *a, **kw: None
    rr.set_time = lambda *a, **kw: None
    rr.log = log
    rr.save = save
    for name in ("Spatial2DView", "TimeSeriesView", "Blueprint", "Grid"):
        setattr(bp, name, lambda *a, **kw: (a, kw))
    rr.blueprint = bp
    monkeypatch.setitem(sys.modules, "rerun", rr)
    monkeypatch.setitem(sys.modules, "rerun.blueprint", bp)
    monkeypatch.setattr("lerobot.utils.import_utils.require_package", lambda *a, **kw: None)
    return state


@pytest.fixture
def patched_hub(monkeypatch):
    """`HfApi` and `DatasetCard.push_to_hub` replaced by recorders (LEROBOT_NOTES §6); nothing leaves."""
    import huggingface_hub

    calls = defaultdict(list)

    def recorder(name, result=None):
        def method(self, *args, **kwargs):
            calls[name].append(kwargs | {"args": args})
            return result(kwargs) if result else None

        return method

    repo = lambda kw: types.SimpleNamespace(repo_id=kw.get("repo_id"))  # noqa: E731
    monkeypatch.setattr(huggingface_hub.HfApi, "create_repo", recorder("create_repo", repo))
    for name in ("upload_folder", "upload_large_folder", "create_tag", "delete_tag", "create_branch"):
        monkeypatch.setattr(huggingface_hub.HfApi, name, recorder(name))

    def push_card(self, *args, **kwargs):
        calls["card"].append(str(self))

    monkeypatch.setattr(huggingface_hub.DatasetCard, "push_to_hub", push_card)
    return calls
