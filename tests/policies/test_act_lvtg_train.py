"""End to end with stock LeRobot: `lerobot-train --policy.type=act_lvtg` offline, checkpoints, resume,
`--policy.path` fine-tuning, and loading in a fresh process through LeRobot's factory and processors.

One training run (a module fixture) is shared by every check; all dims are tiny.
"""

import json
import re
import shutil
import subprocess
import sys
import textwrap

import pytest
import torch
from act_lvtg_helpers import lerobot_train, tiny_raw_train_args, train_env
from safetensors.torch import load_file

from lerobot_lvtg.datasets.synthetic import TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY


@pytest.fixture(scope="module")
def trained(tmp_path_factory, synthetic_dataset):
    """4 steps of `lerobot-train --policy.type=act_lvtg --policy.tactile_mode=raw`, checkpoints at 2 and 4."""
    tmp = tmp_path_factory.mktemp("act_lvtg_train")
    out_dir = tmp / "run"
    args = [
        *tiny_raw_train_args(synthetic_dataset.root),
        "--steps=4",
        "--save_freq=2",
        f"--output_dir={out_dir}",
    ]
    lerobot_train(args, tmp)
    return {"tmp": tmp, "out": out_dir, "root": synthetic_dataset.root, "dataset": synthetic_dataset}


def test_train_writes_act_lvtg_checkpoints(trained):
    ckpts = trained["out"] / "checkpoints"
    assert sorted(p.name for p in ckpts.iterdir()) == ["000002", "000004", "last"]
    model_dir = ckpts / "last" / "pretrained_model"
    config = json.loads((model_dir / "config.json").read_text())
    assert config["type"] == "act_lvtg" and config["tactile_mode"] == "raw"
    assert config["pretrained_backbone_weights"] is None
    weights = load_file(model_dir / "model.safetensors")
    assert any(k.startswith("model.tactile_branch.backbones.0.") for k in weights)
    # The enhancement rides in the checkpoint; tactile keys are not normalised.
    pre = json.loads((model_dir / "policy_preprocessor.json").read_text())
    names = [step.get("registry_name") for step in pre["steps"]]
    assert "lvtg_tactile_enhance" in names
    enhance = pre["steps"][names.index("lvtg_tactile_enhance")]
    assert set(enhance["config"]["calibrations"]) == {TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY}
    assert (model_dir / enhance["state_file"]).is_file()
    normalizer = pre["steps"][names.index("normalizer_processor")]["config"]
    assert TACTILE_LEFT_KEY not in normalizer["normalize_observation_keys"]


def test_resume_continues_from_the_checkpoint(trained):
    # Resume a copy of the run from its step-2 checkpoint up to step 4.
    tmp = trained["tmp"]
    copy_dir = tmp / "resumed"
    shutil.copytree(trained["out"], copy_dir, symlinks=True)
    shutil.rmtree(copy_dir / "checkpoints" / "000004")
    (copy_dir / "checkpoints" / "last").unlink()
    config = copy_dir / "checkpoints" / "000002" / "pretrained_model" / "train_config.json"
    out = lerobot_train(
        [f"--config_path={config}", "--resume=true", f"--output_dir={copy_dir}", "--steps=4"], tmp
    )
    logged_steps = {int(m) for m in re.findall(r"step:(\d+) ", out.stdout + out.stderr)}
    assert logged_steps == {3, 4}  # continued at step 3, did not start over
    step_file = copy_dir / "checkpoints" / "000004" / "training_state" / "training_step.json"
    assert json.loads(step_file.read_text())["step"] == 4
    start = load_file(copy_dir / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors")
    resumed = load_file(copy_dir / "checkpoints" / "000004" / "pretrained_model" / "model.safetensors")
    assert resumed.keys() == start.keys()
    assert not torch.equal(resumed["model.action_head.weight"], start["model.action_head.weight"])


def test_finetune_from_policy_path(trained):
    tmp = trained["tmp"]
    ckpt = trained["out"] / "checkpoints" / "last" / "pretrained_model"
    out_dir = tmp / "finetuned"
    lerobot_train(
        [
            f"--policy.path={ckpt}",
            "--dataset.repo_id=local/lvtg_synthetic",
            f"--dataset.root={trained['root']}",
            "--steps=1",
            "--batch_size=4",
            "--num_workers=0",
            f"--output_dir={out_dir}",
        ],
        tmp,
    )
    model_dir = out_dir / "checkpoints" / "last" / "pretrained_model"
    before, after = load_file(ckpt / "model.safetensors"), load_file(model_dir / "model.safetensors")
    assert before.keys() == after.keys()
    # Started from the checkpoint (frozen-BN-free params moved by one small step, not re-initialised).
    key = "model.action_head.weight"
    assert 0 < (after[key] - before[key]).abs().max() < 0.05
    pre = json.loads((model_dir / "policy_preprocessor.json").read_text())
    assert "lvtg_tactile_enhance" in [s.get("registry_name") for s in pre["steps"]]


def test_fresh_process_loads_through_lerobot_factory(trained):
    ckpt = trained["out"] / "checkpoints" / "last" / "pretrained_model"
    code = textwrap.dedent(
        f"""
        import json, sys
        import torch
        from lerobot.utils.import_utils import register_third_party_plugins
        assert "lerobot_lvtg" not in sys.modules
        register_third_party_plugins()  # what lerobot-record / lerobot-eval do
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
        from lerobot.policies.factory import make_policy, make_pre_post_processors
        ckpt = {str(ckpt)!r}
        dataset = LeRobotDataset("local/lvtg_synthetic", root={str(trained["root"])!r})
        cfg = PreTrainedConfig.from_pretrained(ckpt)
        cfg.pretrained_path = ckpt
        policy = make_policy(cfg, ds_meta=dataset.meta)
        pre, post = make_pre_post_processors(cfg, pretrained_path=ckpt)
        item = dataset[50]
        obs = {{k: v for k, v in item.items() if k.startswith("observation.")}}
        normalised = policy.select_action(pre(obs))
        action = post(normalised)
        print(json.dumps({{"type": type(policy).__name__, "normalised": normalised.tolist(),
                           "action": action.tolist()}}))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=train_env(trained["tmp"]),
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-4000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["type"] == "ACTLVTGPolicy"
    # Dataset units: the postprocessor undoes the dataset's action normalisation (independent: the stats).
    stats = trained["dataset"].meta.stats["action"]
    mean, std = torch.as_tensor(stats["mean"]).float(), torch.as_tensor(stats["std"]).float()
    normalised, action = torch.tensor(result["normalised"]), torch.tensor(result["action"])
    assert action.shape == (1, 7)
    torch.testing.assert_close(action, normalised * std + mean)
    # Same numbers as loading the checkpoint here: the fresh process rebuilt the same model.
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import ACTLVTGPolicy

    policy = ACTLVTGPolicy.from_pretrained(ckpt)
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))
    item = trained["dataset"][50]
    obs = {k: v for k, v in item.items() if k.startswith("observation.")}
    torch.testing.assert_close(policy.select_action(pre(obs)), normalised)


def test_offline_evaluation_matches_a_frame_by_frame_computation(trained):
    """`evaluate_policy_offline` (shuffled batches, padding masked, actions un-normalised) equals the error
    computed here one frame at a time with LeRobot's factory and processors."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.utils.constants import ACTION

    from lerobot_lvtg.policies.act_lvtg.evaluation import evaluate_policy_offline

    ckpt = trained["out"] / "checkpoints" / "last" / "pretrained_model"
    cfg = PreTrainedConfig.from_pretrained(ckpt)
    cfg.pretrained_path = ckpt
    fps = trained["dataset"].meta.fps
    dataset = LeRobotDataset(
        "local/lvtg_synthetic",
        root=trained["root"],
        episodes=[1],
        delta_timestamps={ACTION: [i / fps for i in range(cfg.chunk_size)]},
    )
    n = len(dataset)
    result = evaluate_policy_offline(ckpt, "local/lvtg_synthetic", trained["root"], [1], batch_size=n)
    assert result["frames"] == n

    policy = make_policy(cfg, ds_meta=dataset.meta).eval()
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(ckpt))
    total, count = torch.zeros(dataset.meta.features[ACTION]["shape"][0], dtype=torch.float64), 0
    with torch.no_grad():
        for i in range(n):
            item = dataset[i]
            batch = {k: v.unsqueeze(0) for k, v in item.items() if isinstance(v, torch.Tensor)}
            chunk = policy.predict_action_chunk(pre(dict(batch)))[0]
            actions = post(chunk)
            valid = ~item["action_is_pad"]
            total += (actions - item[ACTION]).abs()[valid].sum(dim=0).double()
            count += int(valid.sum())
    expected = (total / count).tolist()
    assert result["action_mae_per_dim"] == pytest.approx(expected, rel=1e-4, abs=1e-6)
    assert result["action_mae"] == pytest.approx(sum(expected) / len(expected), rel=1e-4)
    # raw mode has touch to shuffle; the shuffled error is a different number for this policy.
    assert result["action_mae_touch_shuffled"] is not None
    assert len(result["action_mae_per_dim_touch_shuffled"]) == len(expected)


def test_offline_evaluation_checks_its_config_overrides(trained):
    """Overrides must name fields of the checkpoint's config and pass its checks, before any evaluation."""
    from lerobot_lvtg.policies.act_lvtg.evaluation import evaluate_policy_offline

    ckpt = trained["out"] / "checkpoints" / "last" / "pretrained_model"
    args = (ckpt, "local/lvtg_synthetic", trained["root"], [1])
    with pytest.raises(ValueError, match=r"names no field of ACTLVTGConfig: \['not_a_field'\]"):
        evaluate_policy_offline(*args, config_overrides={"not_a_field": 1})
    with pytest.raises(ValueError, match="only `tactile_mode='pretrained'` has"):  # a raw checkpoint
        evaluate_policy_offline(*args, config_overrides={"inference_int8_encoder": "tactile"})
