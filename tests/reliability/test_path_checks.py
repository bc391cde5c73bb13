"""The shared path checks the policy loaders and `lvtg-sim-eval` call before `from_pretrained`."""

import json
import struct

import pytest
import torch
from safetensors.torch import save_file

from lerobot_lvtg.utils.errors import InputNotFoundError, UsageError
from lerobot_lvtg.utils.paths import require_local_or_hub_path, require_safetensors_file


def test_local_or_hub_path(tmp_path, monkeypatch):
    assert require_local_or_hub_path(str(tmp_path), "policy.path") == str(tmp_path)
    for missing in (tmp_path / "nope", "./outputs/x", "outputs/train/ckpt/pretrained_model"):
        with pytest.raises(InputNotFoundError, match=r"^`policy.path`: folder .* does not exist$"):
            require_local_or_hub_path(str(missing), "policy.path")
    (tmp_path / "f.json").write_text("{}")
    with pytest.raises(UsageError, match="is a file"):
        require_local_or_hub_path(str(tmp_path / "f.json"), "tactile_encoder_path")
    with pytest.raises(InputNotFoundError, match="neither an existing folder nor a Hub repo id"):
        require_local_or_hub_path("a b/c", "tactile_encoder_path")
    # A Hub id: accepted online; offline only when it is in the Hub cache.
    monkeypatch.setattr("huggingface_hub.constants.HF_HUB_OFFLINE", False)
    assert require_local_or_hub_path("someone/lvtg-enc", "tactile_encoder_path") == "someone/lvtg-enc"
    monkeypatch.setattr("huggingface_hub.constants.HF_HUB_OFFLINE", True)
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "empty_cache"))
    with pytest.raises(InputNotFoundError, match="HF_HUB_OFFLINE is set"):
        require_local_or_hub_path("someone/lvtg-enc-not-cached", "tactile_encoder_path")


def test_safetensors_check(tmp_path):
    good = tmp_path / "model.safetensors"
    save_file({"w": torch.zeros(4, 4)}, str(good))
    assert require_safetensors_file(good, "encoder") == good
    data = good.read_bytes()
    cases = {
        "short": data[:5],
        "header": struct.pack("<Q", 10**9) + data[8:],
        "json": struct.pack("<Q", 4) + b"{{{{",
        "tensor": data[:-10],
    }
    for name, content in cases.items():
        bad = tmp_path / f"{name}.safetensors"
        bad.write_bytes(content)
        with pytest.raises(UsageError, match=rf"^encoder: {bad} is not a valid safetensors file"):
            require_safetensors_file(bad, "encoder")
    with pytest.raises(InputNotFoundError, match="does not exist"):
        require_safetensors_file(tmp_path / "none.safetensors", "encoder")
    assert json.loads(data[8 : 8 + struct.unpack("<Q", data[:8])[0]])["w"]["shape"] == [4, 4]
