"""LVTGEncoder: frozen f_v, fusion, input checks, save/load and the Hub (patched)."""

import json
from pathlib import Path
from types import SimpleNamespace

import huggingface_hub
import pytest
import torch
import torchvision
from safetensors.torch import load_file, save_file

from lerobot_lvtg.encoder import modeling_lvtg_encoder
from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig
from lerobot_lvtg.encoder.modeling_lvtg_encoder import LVTGEncoder

LEFT, RIGHT = "observation.images.tactile_left", "observation.images.tactile_right"
FRONT, STATE = "observation.images.front", "observation.state"


def _batch(batch: int = 4, seed: int = 0, size=(16, 16)) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return {
        FRONT: torch.rand(batch, 3, *size, generator=gen),
        LEFT: torch.rand(batch, 3, *size, generator=gen),
        RIGHT: torch.rand(batch, 3, *size, generator=gen),
        STATE: torch.randn(batch, 7, generator=gen),
    }


def _snapshot(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


@pytest.mark.parametrize("bn_mode", ["frozen", "batch"])
def test_visual_tower_is_bit_identical_after_training_steps(bn_mode):
    torch.manual_seed(0)
    model = LVTGEncoder(LVTGEncoderConfig(embed_dim=16, tactile_batchnorm=bn_mode))
    fv0, ft0 = _snapshot(model.f_v), _snapshot(model.f_t)
    assert any("running_mean" in k for k in fv0)  # the buffers are part of what must not move
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    for seed in range(3):
        model.train()
        assert not model.f_v.training
        loss, _ = model(_batch(seed=seed))
        opt.zero_grad()
        loss.backward()
        opt.step()
    for k, v in model.f_v.state_dict().items():
        assert torch.equal(v, fv0[k]), f"f_v {k} changed"
    ft1 = model.f_t.state_dict()
    assert not torch.equal(ft1["conv1.weight"], ft0["conv1.weight"])  # f_t is fine-tuned
    stats_moved = not torch.equal(ft1["bn1.running_mean"], ft0["bn1.running_mean"])
    assert stats_moved == (bn_mode == "batch")


def test_towers_start_from_the_same_weights_file_and_loading_never_reads_it(tmp_path, monkeypatch):
    torch.manual_seed(3)
    reference = dict(torchvision.models.resnet18().state_dict())
    weights = tmp_path / "resnet18.safetensors"
    save_file(reference, str(weights))
    cfg = LVTGEncoderConfig(embed_dim=16, pretrained_backbone_weights=str(weights))
    model = LVTGEncoder(cfg)
    for k, v in model.f_v.state_dict().items():
        assert torch.equal(v, reference[k]) and torch.equal(model.f_t.state_dict()[k], reference[k]), k

    # .pth files are read with weights_only=True.
    pth = tmp_path / "resnet18.pth"
    torch.save(reference, pth)
    assert torch.equal(
        modeling_lvtg_encoder.load_backbone_state_dict(str(pth))["conv1.weight"], reference["conv1.weight"]
    )

    with pytest.raises(FileNotFoundError, match="does not exist"):
        modeling_lvtg_encoder.load_backbone_state_dict(str(tmp_path / "missing.safetensors"))

    model.save_pretrained(tmp_path / "ckpt")
    weights.unlink()

    def no_download(*args, **kwargs):
        raise AssertionError("from_pretrained must not load backbone weights")

    monkeypatch.setattr(modeling_lvtg_encoder, "load_backbone_state_dict", no_download)
    loaded = LVTGEncoder.from_pretrained(tmp_path / "ckpt")
    assert torch.equal(loaded.f_t.conv1.weight, reference["conv1.weight"])


def test_save_load_gives_bit_identical_embeddings(tmp_path):
    torch.manual_seed(0)
    cfg = LVTGEncoderConfig(embed_dim=16, visual_image_size=(16, 16), tactile_fusion="mean")
    model = LVTGEncoder(cfg)
    model.set_normalization(
        state_mean=torch.arange(7.0),
        state_std=torch.full((7,), 2.0),
        tactile_mean=[0.1, 0.2, 0.3],
        tactile_std=[0.5] * 3,
    )
    with torch.no_grad():
        model.logit_scale.fill_(3.0)
    model.eval()
    batch = _batch(size=(24, 24))
    v, t = model.encode_visual(batch[FRONT]), model.encode_tactile(batch, batch[STATE])
    model.save_pretrained(tmp_path / "enc")
    assert sorted(p.name for p in (tmp_path / "enc").iterdir()) == [
        "README.md",
        "config.json",
        "model.safetensors",
    ]
    loaded = LVTGEncoder.from_pretrained(tmp_path / "enc")
    assert loaded.config == cfg and not loaded.training
    assert torch.equal(loaded.encode_visual(batch[FRONT]), v)
    assert torch.equal(loaded.encode_tactile(batch, batch[STATE]), t)
    assert torch.equal(loaded.state_mean, torch.arange(7.0)) and loaded.logit_scale.item() == 3.0
    assert "f_v.bn1.running_var" in load_file(str(tmp_path / "enc" / "model.safetensors"))


def test_tactile_fusion_and_feature_maps():
    torch.manual_seed(0)
    batch = _batch(size=(32, 32))
    concat = LVTGEncoder(LVTGEncoderConfig(embed_dim=16, tactile_fusion="concat")).eval()
    mean = LVTGEncoder(LVTGEncoderConfig(embed_dim=16, tactile_fusion="mean")).eval()
    mean.load_state_dict(
        {k: v for k, v in concat.state_dict().items() if not k.startswith("g_t")}, strict=False
    )
    with torch.no_grad():
        x = (batch[LEFT] - concat.tactile_mean) / concat.tactile_std
        y = (batch[RIGHT] - concat.tactile_mean) / concat.tactile_std
        left, right = concat.f_t(x), concat.f_t(y)  # the same (shared) f_t for both fingers
        torch.testing.assert_close(concat.tactile_features(batch), torch.cat([left, right], dim=1))
        torch.testing.assert_close(mean.tactile_features(batch), (left + right) / 2)
        maps = concat.tactile_feature_maps(batch)
    assert set(maps) == {LEFT, RIGHT} and maps[LEFT].shape == (4, 512, 1, 1)
    assert concat.g_t.in_features == 2 * 512 + 7 and mean.g_t.in_features == 512 + 7
    assert concat.visual_features(batch[FRONT]).shape == (4, 512)
    v = concat.encode_visual(batch[FRONT])
    torch.testing.assert_close(v.norm(dim=1), torch.ones(4))


def test_bad_inputs_name_the_key():
    model = LVTGEncoder(LVTGEncoderConfig(embed_dim=16, input_shapes={FRONT: [3, 16, 16], LEFT: [3, 16, 16]}))
    batch = _batch()
    with pytest.raises(ValueError, match=r"observation\.images\.front.*\(3, 20, 16\).*\(3, 16, 16\)"):
        model.encode_visual(torch.rand(2, 3, 20, 16))
    with pytest.raises(KeyError, match="tactile_right"):
        model.encode_tactile({LEFT: batch[LEFT]}, batch[STATE])
    with pytest.raises(ValueError, match=r"observation\.state.*\(B, 7\)"):
        model.encode_tactile(batch, torch.zeros(4, 6))
    with pytest.raises(ValueError, match="tactile_left"):
        model.tactile_features({LEFT: torch.rand(4, 1, 16, 16), RIGHT: batch[RIGHT]})
    with pytest.raises(ValueError, match="tactile_fusion"):
        LVTGEncoderConfig(tactile_fusion="sum")
    with pytest.raises(ValueError, match="visual_image_size"):
        LVTGEncoderConfig(visual_image_size=(8, 8))


def test_push_to_hub_uploads_weights_config_and_card(tmp_path, monkeypatch):
    uploaded = {}

    def fake_create_repo(self, repo_id, **kwargs):
        return SimpleNamespace(repo_id=repo_id)

    def fake_upload_folder(self, *, repo_id, folder_path, **kwargs):
        uploaded["repo_id"] = repo_id
        uploaded["files"] = {p.name: p.read_bytes() for p in sorted(Path(folder_path).iterdir())}
        return "https://huggingface.co/fake/commit"

    monkeypatch.setattr(huggingface_hub.HfApi, "create_repo", fake_create_repo)
    monkeypatch.setattr(huggingface_hub.HfApi, "upload_folder", fake_upload_folder)
    torch.manual_seed(0)
    model = LVTGEncoder(LVTGEncoderConfig(embed_dim=16))
    model.model_card_info = {
        "dataset_repo_id": "someone/lvtg_cups",
        "training_config": {"batch_size": 128, "steps": 5000},
        "metrics": {"trained": {"rgb_to_tactile_top1": 0.42}},
    }
    model.push_to_hub("someone/lvtg-encoder")
    assert uploaded["repo_id"] == "someone/lvtg-encoder"
    assert set(uploaded["files"]) == {"README.md", "config.json", "model.safetensors"}
    card = uploaded["files"]["README.md"].decode()
    assert "someone/lvtg_cups" in card and '"batch_size": 128' in card and "0.42" in card
    config = LVTGEncoderConfig.from_dict(json.loads(uploaded["files"]["config.json"]))
    assert config == model.config
    (tmp_path / "model.safetensors").write_bytes(uploaded["files"]["model.safetensors"])
    state = load_file(str(tmp_path / "model.safetensors"))
    assert torch.equal(state["g_v.weight"], model.g_v.weight)


def test_visual_feature_standardisation_is_stored_and_applied(tmp_path):
    """Pooled f_v features are standardised with the training rows' statistics before g_v (and the
    statistics travel with the weights); near-constant features are only centred."""
    from lerobot_lvtg.encoder.training import visual_feature_stats

    torch.manual_seed(0)
    model = LVTGEncoder(LVTGEncoderConfig(embed_dim=16), load_backbone_weights=False).eval()
    gen = torch.Generator().manual_seed(1)
    # A large shared component + small per-row differences, like a frozen random trunk's pooled features.
    cache = 5.0 + 0.05 * torch.randn(10, model.visual_dim, generator=gen)
    cache[:, 0] = 2.0  # a dead unit
    rows = [1, 3, 4, 8]
    stats = visual_feature_stats(model, None, rows, cache, num_workers=0, device=torch.device("cpu"))
    expected_mean = cache[rows].double().mean(0)
    assert torch.allclose(stats["visual_feature_mean"].double(), expected_mean, atol=1e-6)
    assert stats["visual_feature_std"][0] == 1.0
    assert torch.allclose(
        stats["visual_feature_std"][1:].double(), cache[rows, 1:].double().std(0), atol=1e-6
    )
    model.set_normalization(**stats)
    feats = cache[rows]
    by_hand = torch.nn.functional.normalize(
        model.g_v((feats - stats["visual_feature_mean"]) / stats["visual_feature_std"]), dim=-1
    )
    assert torch.allclose(model.project_visual(feats), by_hand, atol=1e-6)
    # After standardisation the rows are far from collinear, unlike the raw features.
    raw = torch.nn.functional.normalize(feats, dim=-1)
    assert (raw @ raw.T).min() > 0.99
    v = model.project_visual(feats)
    assert (v @ v.T).fill_diagonal_(0).max() < 0.9
    model.save_pretrained(tmp_path / "enc")
    loaded = LVTGEncoder.from_pretrained(tmp_path / "enc")
    assert torch.equal(loaded.visual_feature_mean, model.visual_feature_mean)
    assert torch.equal(loaded.project_visual(feats), model.project_visual(feats))


def test_folded_inference_copy_computes_the_same_embeddings():
    torch.manual_seed(0)
    model = LVTGEncoder(LVTGEncoderConfig(embed_dim=16), load_backbone_weights=False).eval()
    # Non-trivial batch-norm statistics and affine terms, as after training (fresh ones are the identity).
    gen = torch.Generator().manual_seed(1)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.randn(m.num_features, generator=gen) * 0.3)
            m.running_var.copy_(torch.rand(m.num_features, generator=gen) + 0.5)
            m.weight.data.copy_(torch.rand(m.num_features, generator=gen) + 0.5)
            m.bias.data.copy_(torch.randn(m.num_features, generator=gen) * 0.1)
    before = _snapshot(model)
    folded = model.folded_for_inference()
    batch = _batch()
    tactile = {LEFT: batch[LEFT], RIGHT: batch[RIGHT]}
    torch.testing.assert_close(
        folded.encode_visual(batch[FRONT]), model.encode_visual(batch[FRONT]), atol=1e-5, rtol=1e-4
    )
    torch.testing.assert_close(
        folded.encode_tactile(tactile, batch[STATE]),
        model.encode_tactile(tactile, batch[STATE]),
        atol=1e-5,
        rtol=1e-4,
    )
    for key, fmap in model.tactile_feature_maps(tactile).items():
        torch.testing.assert_close(folded.tactile_feature_maps(tactile)[key], fmap, atol=1e-4, rtol=1e-4)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    # The original keeps its batch norms and every tensor of its state dict.
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules()) == 40  # 2 ResNet-18 trunks
    after = model.state_dict()
    assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before)
