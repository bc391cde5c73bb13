"""`lvtg-pretrain` / `lvtg-eval-encoder` on the shared synthetic dataset: learning, outputs, resume, errors."""

import json
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from lerobot.utils.constants import CHECKPOINTS_DIR, LAST_CHECKPOINT_LINK, PRETRAINED_MODEL_DIR
from tiny_pretrain import tiny_pretrain_config

from lerobot_lvtg.datasets.synthetic import generate_episode
from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations
from lerobot_lvtg.encoder import training
from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig
from lerobot_lvtg.encoder.data import AugmentationConfig, episode_rows, make_tactile_input
from lerobot_lvtg.encoder.evaluation import RetrievalEvalConfig, evaluate_encoder
from lerobot_lvtg.encoder.modeling_lvtg_encoder import LVTGEncoder
from lerobot_lvtg.encoder.training import pretrain
from lerobot_lvtg.tactile.enhance import TactileEnhancer

LEFT, RIGHT = "observation.images.tactile_left", "observation.images.tactile_right"
# Fixed margin: mean top-1 retrieval (both directions) of the trained encoder over the untrained one.
RETRIEVAL_MARGIN = 0.15


def _mean_top1(result: dict) -> float:
    return (result["rgb_to_tactile_top1"] + result["tactile_to_rgb_top1"]) / 2


def test_short_training_beats_untrained_retrieval_by_a_fixed_margin(trained_run):
    m = trained_run.metrics
    assert m["num_candidates"] == 16 and m["chance_top1"] == pytest.approx(1 / 16) and m["num_queries"] == 80
    assert _mean_top1(m["trained"]) >= _mean_top1(m["untrained"]) + RETRIEVAL_MARGIN
    assert _mean_top1(m["trained"]) >= 2 * m["chance_top1"]
    assert m["trained"]["rgb_to_tactile_top5"] > m["untrained"]["rgb_to_tactile_top5"]


def test_run_records_representation_stats_split_and_card(trained_run, synthetic_dataset):
    ckpt = trained_run.checkpoint_dir
    assert ckpt.name == "000100" and (ckpt.parent / LAST_CHECKPOINT_LINK).resolve() == ckpt
    model = LVTGEncoder.from_pretrained(ckpt / PRETRAINED_MODEL_DIR)
    cfg = model.config
    calibrations = load_dataset_calibrations(synthetic_dataset.root)
    assert cfg.tactile_representation == "enhanced"
    assert cfg.tactile_calibration_hashes == {
        LEFT: calibrations["tactile_left"].content_hash(),
        RIGHT: calibrations["tactile_right"].content_hash(),
    }
    assert cfg.input_shapes == {
        "observation.images.front": [3, 64, 64],
        LEFT: [3, 48, 64],
        RIGHT: [3, 48, 64],
    }
    stats = synthetic_dataset.meta.stats["observation.state"]
    np.testing.assert_allclose(model.state_mean.numpy(), stats["mean"], rtol=1e-6)
    np.testing.assert_allclose(model.state_std.numpy(), stats["std"], rtol=1e-6)
    split = json.loads((ckpt / PRETRAINED_MODEL_DIR / "split.json").read_text())
    assert split == {"train_episodes": [0, 1, 2, 3], "val_episodes": [4, 5]}
    card = (ckpt / PRETRAINED_MODEL_DIR / "README.md").read_text()
    assert "local/lvtg_synthetic" in card and "rgb_to_tactile_top1" in card and '"batch_size": 16' in card
    eval_dir = trained_run.output_dir / "eval"
    assert (
        json.loads((eval_dir / "eval_encoder.json").read_text())["trained"] == trained_run.metrics["trained"]
    )
    assert (eval_dir / "embedding_map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_tactile_input_is_the_enhanced_image(synthetic_dataset):
    """The pipeline's tactile input equals TACTILE's NumPy enhancement of the stored frame (/255)."""
    tactile = make_tactile_input(synthetic_dataset.root, [LEFT, RIGHT], "auto")
    assert tactile.representation == "enhanced"
    row = synthetic_dataset.hf_dataset[25]
    out = tactile({k: row[k][None] for k in (LEFT, RIGHT)})
    for key, name in ((LEFT, "tactile_left"), (RIGHT, "tactile_right")):
        cal = load_dataset_calibrations(synthetic_dataset.root)[name]
        frame = np.rint(row[key].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
        expected = TactileEnhancer(cal.reference, cal.alpha, cal.gain)(frame)
        np.testing.assert_allclose(out[key][0].permute(1, 2, 0).numpy() * 255, expected, atol=1.0)
    as_stored = make_tactile_input(synthetic_dataset.root, [LEFT], "never")
    assert as_stored.representation == "as_stored" and torch.equal(
        as_stored({LEFT: row[LEFT]})[LEFT], row[LEFT]
    )


def test_contact_linear_probe(trained_run, synthetic_dataset, synthetic_spec):
    contact = np.concatenate([generate_episode(synthetic_spec, e)["contact"] for e in range(6)])
    model = LVTGEncoder.from_pretrained(trained_run.checkpoint_dir / PRETRAINED_MODEL_DIR)
    tactile = make_tactile_input(synthetic_dataset.root, model.config.tactile_keys)
    res = evaluate_encoder(
        model,
        synthetic_dataset,
        episode_rows(synthetic_dataset, [4, 5]),
        tactile,
        RetrievalEvalConfig(num_candidates=16, plot=False),
        train_rows=episode_rows(synthetic_dataset, [0, 1, 2, 3]),
        contact_labels=torch.from_numpy(contact),
    )
    held_out = contact[episode_rows(synthetic_dataset, [4, 5])] > 0.5
    majority = max(held_out.mean(), 1 - held_out.mean())
    for which in ("v", "t"):
        probe = res["trained"][f"contact_probe_{which}"]
        assert probe["majority_baseline"] == pytest.approx(majority)
        assert 0.0 <= probe["accuracy"] <= 1.0
    # The tactile embedding sees the pressed gel: contact is linearly readable from it.
    assert res["trained"]["contact_probe_t"]["accuracy"] >= majority


@pytest.fixture(scope="module")
def reference_run(synthetic_dataset, tmp_path_factory):
    """An uninterrupted 4-step run (augmentation on, RGB decoded from video), checkpoint every 2 steps."""
    return pretrain(tiny_pretrain_config(synthetic_dataset, tmp_path_factory.mktemp("ref") / "run"))


def test_resume_reproduces_the_uninterrupted_next_step_loss(reference_run, synthetic_dataset, tmp_path):
    out = tmp_path / "run"
    first = pretrain(tiny_pretrain_config(synthetic_dataset, out), stop_after_step=2)
    assert sorted(first.losses) == [1, 2] and first.losses == {k: reference_run.losses[k] for k in (1, 2)}
    resumed = pretrain(tiny_pretrain_config(synthetic_dataset, out, resume=True))
    assert sorted(resumed.losses) == [3, 4]
    assert resumed.losses == {k: reference_run.losses[k] for k in (3, 4)}  # bit-exact


def test_kill_during_checkpoint_write_keeps_last_complete(
    reference_run, synthetic_dataset, tmp_path, monkeypatch
):
    out = tmp_path / "run"
    real_save = training.save_training_state
    calls = []

    def dying_save(*args, **kwargs):
        calls.append(args)
        if len(calls) == 2:  # the second checkpoint dies half-written (weights saved, state not)
            raise KeyboardInterrupt
        return real_save(*args, **kwargs)

    monkeypatch.setattr(training, "save_training_state", dying_save)
    with pytest.raises(KeyboardInterrupt):
        pretrain(tiny_pretrain_config(synthetic_dataset, out))
    ckpts = out / CHECKPOINTS_DIR
    assert (ckpts / LAST_CHECKPOINT_LINK).resolve().name == "000002"
    assert sorted(p.name for p in ckpts.iterdir() if not p.name.startswith(".")) == [
        "000002",
        LAST_CHECKPOINT_LINK,
    ]
    monkeypatch.setattr(training, "save_training_state", real_save)
    resumed = pretrain(tiny_pretrain_config(synthetic_dataset, out, resume=True))
    assert resumed.losses == {k: reference_run.losses[k] for k in (3, 4)}
    assert (ckpts / LAST_CHECKPOINT_LINK).resolve().name == "000004"


def test_bad_dataset_and_config_errors(synthetic_dataset, tmp_path):
    def cfg(**kw):
        return tiny_pretrain_config(synthetic_dataset, tmp_path / "x", **kw)

    with pytest.raises(KeyError, match="tactile_middle"):
        pretrain(cfg(encoder=LVTGEncoderConfig(tactile_keys=["observation.images.tactile_middle"])))
    with pytest.raises(KeyError, match="observation.joints"):
        pretrain(cfg(encoder=LVTGEncoderConfig(state_key="observation.joints")))
    with pytest.raises(ValueError, match=r"observation\.state.*\(7,\).*state_dim.*6"):
        pretrain(cfg(encoder=LVTGEncoderConfig(state_dim=6)))
    with pytest.raises(
        ValueError, match=r"`batch_size` 500 is larger than the training split: 160 frames in 4"
    ):
        pretrain(cfg(batch_size=500))
    with pytest.raises(ValueError, match="augmentation.visual=false"):
        cfg(cache_visual_features=True, augmentation=AugmentationConfig(visual=True))
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "f").write_text("")
    with pytest.raises(FileExistsError, match="resume"):
        pretrain(cfg())
    with pytest.raises(FileNotFoundError, match="No checkpoint"):
        pretrain(tiny_pretrain_config(synthetic_dataset, tmp_path / "y", resume=True))


def test_cli_pretrain_then_eval_encoder(synthetic_dataset, tmp_path, monkeypatch):
    import huggingface_hub

    from lerobot_lvtg.scripts import lvtg_eval_encoder, lvtg_pretrain

    uploaded = {}

    def fake_upload_folder(self, *, repo_id, folder_path, **kwargs):
        uploaded.update(
            {p.name: p.read_text() for p in Path(folder_path).iterdir() if p.suffix in (".md", ".json")}
        )
        uploaded["repo_id"] = repo_id

    monkeypatch.setattr(
        huggingface_hub.HfApi, "create_repo", lambda self, repo_id, **kw: SimpleNamespace(repo_id=repo_id)
    )
    monkeypatch.setattr(huggingface_hub.HfApi, "upload_folder", fake_upload_folder)

    out = tmp_path / "cli"
    common = [f"--dataset.repo_id={synthetic_dataset.repo_id}", f"--dataset.root={synthetic_dataset.root}"]
    monkeypatch.setattr(
        sys,
        "argv",
        ["lvtg-pretrain", *common, f"--output_dir={out}", "--steps=2", "--batch_size=8", "--num_workers=0",
         "--optimizer.lr=1e-4", "--seed=3", "--save_freq=1", "--val_episodes=[5]", "--wandb.enable=false",
         "--encoder.visual_image_size=[16,16]", "--encoder.tactile_image_size=[16,16]", "--encoder.embed_dim=16",
         "--encoder.tactile_fusion=mean", "--scheduler.type=constant_with_warmup", "--scheduler.num_warmup_steps=1",
         "--eval.num_candidates=8", "--progress_bar=false", "--push_to_hub=true", "--repo_id=someone/lvtg-enc"],
    )  # fmt: skip
    lvtg_pretrain.main()
    # The pushed card carries the dataset, the training config and the held-out metrics.
    assert uploaded["repo_id"] == "someone/lvtg-enc" and "config.json" in uploaded
    assert "local/lvtg_synthetic" in uploaded["README.md"] and "rgb_to_tactile_top1" in uploaded["README.md"]
    ckpt = out / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK / PRETRAINED_MODEL_DIR
    assert LVTGEncoder.from_pretrained(ckpt).config.tactile_fusion == "mean"
    train_cfg = json.loads((ckpt / "train_config.json").read_text())
    assert train_cfg["optimizer"]["lr"] == 1e-4 and train_cfg["batch_size"] == 8 and train_cfg["seed"] == 3
    assert sorted(p.name for p in (out / CHECKPOINTS_DIR).iterdir()) == ["000001", "000002", "last"]

    monkeypatch.setattr(
        sys,
        "argv",
        ["lvtg-eval-encoder", *common, f"--encoder_path={ckpt}", f"--output_dir={tmp_path / 'ev'}",
         "--eval.num_candidates=8", "--eval.plot=false"],
    )  # fmt: skip
    lvtg_eval_encoder.main()
    result = json.loads((tmp_path / "ev" / "eval_encoder.json").read_text())
    # Same held-out episode as training (from split.json) and the same numbers as the end-of-training eval.
    assert result["num_candidates"] == 8 and result["num_queries"] == 40
    trained_eval = json.loads((out / "eval" / "eval_encoder.json").read_text())
    assert result["trained"] == trained_eval["trained"]
