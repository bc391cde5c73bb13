"""`--policy.ema_decay`: a moving average of the trainable weights, predicted with in eval mode, saved and
resumed with the checkpoint, and moved by stock `lerobot-train` through `policy.update()`."""

import json
import shutil

import pytest
import torch
from act_lvtg_helpers import lerobot_train, random_batch, tiny_lvtg_config, tiny_raw_train_args
from safetensors.torch import load_file

from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import ACTLVTGPolicy
from lerobot_lvtg.policies.act_lvtg.weight_average import WeightAverage

DECAY = 0.6


def _trained_policy(steps: int = 4, history: list | None = None, **config) -> ACTLVTGPolicy:
    """A tiny raw-mode policy after `steps` AdamW steps, each followed by `update()` as lerobot-train does
    (the trainable weights after each step appended to `history`, if given)."""
    torch.manual_seed(0)
    policy = ACTLVTGPolicy(tiny_lvtg_config(tactile_mode="raw", **config))
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-2)
    for step in range(steps):
        policy.train()
        loss, _ = policy.forward(random_batch(seed=step))
        loss.backward()
        optimizer.step()
        optimizer.zero_grad()
        policy.update()
        if history is not None:
            history.append(_trainable(policy))
    return policy


def _trainable(policy: ACTLVTGPolicy) -> dict[str, torch.Tensor]:
    """The trainable weights and the trained batch norms' running statistics, copied."""
    tensors = {name: p.detach().clone() for name, p in policy.model.named_parameters() if p.requires_grad}
    for name, module in policy.model.named_modules():
        if isinstance(module, torch.nn.BatchNorm2d):  # not ACT's RGB trunk's FrozenBatchNorm2d
            tensors[f"{name}.running_mean"] = module.running_mean.clone()
            tensors[f"{name}.running_var"] = module.running_var.clone()
    return tensors


def test_average_follows_the_warm_up_schedule():
    weight = torch.nn.Parameter(torch.zeros(3, dtype=torch.float64))
    average = WeightAverage(lambda: {"w": weight}, max_decay=0.6, power=0.75)
    values = [torch.full((3,), float(v), dtype=torch.float64) for v in (4.0, -2.0, 7.0, 1.0, 3.0, 0.5)]
    expected = None
    for n, value in enumerate(values):
        with torch.no_grad():
            weight.copy_(value)
        average.update()
        decay = min(0.6, 1.0 - (1.0 + n) ** -0.75)  # 0 at the first update: the average starts at the weight
        expected = value.clone() if expected is None else decay * expected + (1.0 - decay) * value
        torch.testing.assert_close(average.w, expected)
    assert int(average.num_updates) == len(values)
    assert decay == 0.6  # the ceiling was reached within the six updates


def test_warm_up_power_one_averages_every_step_equally():
    history = []
    policy = _trained_policy(steps=4, history=history, ema_decay=0.99, ema_warmup_power=1.0)
    # Decay 1 - 1/(1 + n) at update n is a running mean; the 0.99 ceiling is not reached in four updates.
    # The raw tactile trunk's batch norms train: their running statistics are averaged with the weights.
    assert any(name.endswith("running_var") for name in history[0])
    for name in history[0]:
        mean = torch.stack([weights[name] for weights in history]).mean(dim=0)
        torch.testing.assert_close(getattr(policy.weight_average, name.replace(".", "__")), mean)
    with pytest.raises(ValueError, match="ema_warmup_power"):
        tiny_lvtg_config(ema_decay=0.99, ema_warmup_power=1.5)


def test_eval_mode_predicts_with_the_average_and_train_mode_restores_the_weights():
    policy = _trained_policy(ema_decay=DECAY)
    trained = _trainable(policy)
    averaged = {name: getattr(policy.weight_average, name.replace(".", "__")).clone() for name in trained}
    assert any(not torch.equal(trained[k], averaged[k]) for k in trained)

    # The same network without an average, given the averaged weights directly.
    reference = ACTLVTGPolicy(tiny_lvtg_config(tactile_mode="raw"))
    reference.load_state_dict(
        {k: v for k, v in policy.state_dict().items() if not k.startswith("weight_average.")}
    )
    with torch.no_grad():
        for name, tensor in [*reference.model.named_parameters(), *reference.model.named_buffers()]:
            if name in averaged:
                tensor.copy_(averaged[name])
    batch = random_batch(seed=11)
    observation = {k: v for k, v in batch.items() if k.startswith("observation.")}
    policy.eval()
    reference.eval()
    torch.testing.assert_close(
        policy.predict_action_chunk(observation), reference.predict_action_chunk(observation)
    )

    policy.train()
    for name, value in _trainable(policy).items():
        torch.testing.assert_close(value, trained[name], rtol=0, atol=0)
    with pytest.raises(RuntimeError, match="swapped"):
        policy.eval()
        policy.weight_average.update()


def test_checkpoint_holds_the_trained_weights_and_their_average(tmp_path):
    policy = _trained_policy(ema_decay=DECAY)
    trained = _trainable(policy)
    policy.eval()  # saved from eval mode: the file is written the same way as from train mode
    batch = random_batch(seed=5)
    observation = {k: v for k, v in batch.items() if k.startswith("observation.")}
    expected_chunk = policy.predict_action_chunk(observation)
    policy.save_pretrained(tmp_path)

    saved = load_file(tmp_path / "model.safetensors")
    assert int(saved["weight_average.num_updates"]) == 4
    for name, value in trained.items():
        torch.testing.assert_close(saved[f"model.{name}"], value, rtol=0, atol=0)
    assert json.loads((tmp_path / "config.json").read_text())["ema_decay"] == DECAY

    loaded = ACTLVTGPolicy.from_pretrained(tmp_path)  # LeRobot's loader ends in eval mode
    torch.testing.assert_close(loaded.predict_action_chunk(observation), expected_chunk)
    loaded.train()
    for name, value in _trainable(loaded).items():
        torch.testing.assert_close(value, trained[name], rtol=0, atol=0)


def test_without_a_decay_there_is_no_average():
    policy = _trained_policy(steps=1)
    assert policy.weight_average is None
    assert not any(k.startswith("weight_average.") for k in policy.state_dict())
    with pytest.raises(ValueError, match="ema_decay"):
        tiny_lvtg_config(ema_decay=1.0)


def test_lerobot_train_moves_the_average_every_step_and_resumes_it(tmp_path, synthetic_dataset):
    out_dir = tmp_path / "run"
    args = [
        *tiny_raw_train_args(synthetic_dataset.root),
        f"--policy.ema_decay={DECAY}",
        "--steps=3",
        "--save_freq=2",
        f"--output_dir={out_dir}",
    ]
    lerobot_train(args, tmp_path)
    ckpts = out_dir / "checkpoints"

    def updates(step: str) -> int:
        return int(
            load_file(ckpts / step / "pretrained_model" / "model.safetensors")["weight_average.num_updates"]
        )

    assert (updates("000002"), updates("000003")) == (2, 3)
    # The step-3 average is one update away from step 2's: decay d = min(DECAY, 1 - 3^(-3/4)) on the way.
    start = load_file(ckpts / "000002" / "pretrained_model" / "model.safetensors")
    end = load_file(ckpts / "000003" / "pretrained_model" / "model.safetensors")
    d = min(DECAY, 1.0 - 3.0**-0.75)
    key = "model.action_head.weight"
    torch.testing.assert_close(
        end["weight_average." + key.removeprefix("model.").replace(".", "__")],
        d * start["weight_average." + key.removeprefix("model.").replace(".", "__")] + (1 - d) * end[key],
    )

    # --resume from step 2 continues the count instead of restarting it.
    shutil.rmtree(ckpts / "000003")
    (ckpts / "last").unlink()
    config = ckpts / "000002" / "pretrained_model" / "train_config.json"
    lerobot_train(
        [f"--config_path={config}", "--resume=true", f"--output_dir={out_dir}", "--steps=3"], tmp_path
    )
    assert updates("000003") == 3


def test_average_follows_buffers_that_module_to_replaced():
    policy = _trained_policy(ema_decay=DECAY)
    averaged = {
        name: getattr(policy.weight_average, name.replace(".", "__")).clone() for name in _trainable(policy)
    }
    policy.to(torch.float64)  # replaces every buffer (the batch norms' statistics) by a new tensor
    policy.eval()
    for name, value in _trainable(policy).items():
        torch.testing.assert_close(value, averaged[name].double())
