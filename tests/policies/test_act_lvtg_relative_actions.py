"""State-relative action targets of act_lvtg: statistics, the codec, and a policy whose outputs stay absolute."""

import numpy as np
import pytest
import torch
from act_lvtg_helpers import unbatched_observation
from lerobot.configs.types import NormalizationMode
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.constants import ACTION, OBS_STATE
from tiny_act import TINY_ACT

from lerobot_lvtg.datasets.synthetic import JOINT_NAMES
from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig
from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import ACTLVTGPolicy
from lerobot_lvtg.policies.act_lvtg.relative_actions import (
    RelativeActionCodec,
    offset_statistics,
    read_episode_columns,
    resolve_action_dims,
)


def test_offset_statistics_match_a_direct_computation():
    rng = np.random.default_rng(0)
    states = [rng.normal(size=(n, 3)) for n in (7, 4, 9)]
    actions = [rng.normal(size=(len(s), 3)) for s in states]
    horizon = 5
    mean, std = offset_statistics(states, actions, dims=[0, 2], horizon=horizon)
    for k in range(horizon):
        diffs = [
            a[t + k, [0, 2]] - s[t, [0, 2]]
            for s, a in zip(states, actions, strict=True)
            for t in range(len(a) - k)
        ]
        np.testing.assert_allclose(mean[k], np.mean(diffs, 0), atol=1e-12)
        np.testing.assert_allclose(std[k], np.std(diffs, 0), atol=1e-12)


def test_resolve_action_dims_by_name_and_errors():
    names = ["shoulder_pan.pos", "elbow.pos", "gripper.pos"]
    assert resolve_action_dims(["gripper"], names, 3) == [2]
    assert resolve_action_dims(["GRIPPER", "elbow.pos"], names, 3) == [1, 2]
    assert resolve_action_dims([], None, 3) == []
    with pytest.raises(ValueError, match="'wrist' matches no action dimension"):
        resolve_action_dims(["wrist"], names, 3)
    with pytest.raises(ValueError, match="has no names"):
        resolve_action_dims(["gripper"], None, 3)


@pytest.mark.parametrize("mode", [NormalizationMode.MEAN_STD, NormalizationMode.MIN_MAX])
def test_codec_encodes_offsets_from_the_chunk_start_and_inverts(mode):
    g = torch.Generator().manual_seed(0)
    action_stats = {"mean": [0.1, 2.0], "std": [0.5, 3.0], "min": [-1.0, -4.0], "max": [1.0, 8.0]}
    state_stats = {"mean": [0.0, 1.0], "std": [0.2, 2.0], "min": [-0.5, -3.0], "max": [0.5, 6.0]}
    offset_mean = np.array([[0.01], [0.02], [0.03]])
    offset_std = np.array([[0.1], [0.2], [0.3]])
    codec = RelativeActionCodec(dims=[1], horizon=3)
    codec.set_statistics(action_stats, state_stats, mode, mode, offset_mean, offset_std)

    def normalise(x, st):  # the normaliser's formulas, written out
        if mode is NormalizationMode.MEAN_STD:
            return (x - torch.tensor(st["mean"])) / (torch.tensor(st["std"]) + 1e-8)
        lo, hi = torch.tensor(st["min"]), torch.tensor(st["max"])
        return 2 * (x - lo) / (hi - lo) - 1

    raw_actions = torch.randn(4, 3, 2, generator=g)
    raw_state = torch.randn(4, 2, generator=g)
    a_n, s_n = normalise(raw_actions, action_stats), normalise(raw_state, state_stats)
    encoded = codec.encode(a_n, s_n)
    expected = (
        raw_actions[..., 1] - raw_state[:, None, 1] - torch.tensor([0.01, 0.02, 0.03])
    ) / torch.tensor([0.1, 0.2, 0.3])
    torch.testing.assert_close(encoded[..., 1], expected, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(encoded[..., 0], a_n[..., 0])  # the absolute dimension is untouched
    torch.testing.assert_close(codec.decode(encoded, s_n), a_n, atol=1e-5, rtol=1e-5)


def _relative_policy(synthetic_dataset, **overrides):
    meta = LeRobotDatasetMetadata(synthetic_dataset.repo_id, root=synthetic_dataset.root)
    cfg = ACTLVTGConfig(**{**TINY_ACT, "chunk_size": 4, "n_action_steps": 4, **overrides})
    cfg.relative_action_joints = ["gripper"]
    policy = make_policy(cfg, ds_meta=meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    return policy, pre, post, meta


def test_policy_statistics_come_from_the_dataset_episodes(synthetic_dataset):
    policy, _, _, _ = _relative_policy(synthetic_dataset)
    grip = JOINT_NAMES.index("gripper")
    assert policy.relative_actions.dims.tolist() == [grip]
    states, actions = read_episode_columns(synthetic_dataset.root, OBS_STATE, ACTION)
    mean, std = offset_statistics(states, actions, [grip], 4)
    torch.testing.assert_close(policy.relative_actions.offset_mean, torch.tensor(mean, dtype=torch.float32))
    torch.testing.assert_close(policy.relative_actions.offset_std, torch.tensor(std, dtype=torch.float32))


def test_a_zero_offset_prediction_holds_the_current_state(synthetic_dataset):
    """If the network predicts a standardised offset of 0, the robot receives state + mean offset of step k:
    the policy's output (after LeRobot's postprocessor) is an absolute target anchored at the chunk's start."""
    policy, pre, post, meta = _relative_policy(synthetic_dataset)
    policy.eval()
    grip = JOINT_NAMES.index("gripper")
    obs = unbatched_observation(meta)
    batch = pre(obs)
    original = policy.model.forward

    def zero_gripper(b):
        actions, latent = original(b)
        actions = actions.clone()
        actions[..., grip] = 0.0
        return actions, latent

    policy.model.forward = zero_gripper
    chunk = post(policy.predict_action_chunk(batch))  # (1, 4, 7), dataset units
    expected = obs[OBS_STATE][grip] + policy.relative_actions.offset_mean[:, 0]
    torch.testing.assert_close(chunk[0, :, grip], expected, atol=1e-5, rtol=1e-5)
    # select_action executes the same chunk, action by action, each anchored at the chunk's start state.
    policy.reset()
    executed = [post(policy.select_action(batch))[0, grip] for _ in range(4)]
    torch.testing.assert_close(torch.stack(executed), expected, atol=1e-5, rtol=1e-5)


def test_training_loss_is_on_standardised_offsets(synthetic_dataset):
    policy, pre, _, meta = _relative_policy(synthetic_dataset, use_vae=False)
    policy.train()
    batch = pre(unbatched_observation(meta, seed=1))
    batch[ACTION] = torch.randn(1, 4, 7, generator=torch.Generator().manual_seed(3))  # normalised targets
    batch["action_is_pad"] = torch.zeros(1, 4, dtype=torch.bool)
    torch.manual_seed(0)
    loss, _ = policy.forward(batch)
    # The same loss by hand: L1 between the model's output and the encoded targets.
    torch.manual_seed(0)
    images = dict(batch, **{"observation.images": [batch[k] for k in policy.config.image_features]})
    predicted, _ = policy.model(images)
    target = policy.relative_actions.encode(batch[ACTION], batch[OBS_STATE])
    torch.testing.assert_close(loss, (predicted - target).abs().mean())


def test_relative_codec_survives_a_checkpoint_round_trip(synthetic_dataset, tmp_path):
    policy, pre, _, meta = _relative_policy(synthetic_dataset)
    policy.save_pretrained(tmp_path)
    loaded = ACTLVTGPolicy.from_pretrained(tmp_path)
    for name, buffer in policy.relative_actions.named_buffers():
        torch.testing.assert_close(getattr(loaded.relative_actions, name), buffer)
    batch = pre(unbatched_observation(meta, seed=2))
    policy.eval()
    loaded.eval()
    torch.testing.assert_close(loaded.predict_action_chunk(batch), policy.predict_action_chunk(batch))


@pytest.mark.parametrize("use_vae", [False, True])
def test_action_loss_weights_weigh_acts_l1_per_dimension(synthetic_dataset, use_vae):
    """The weighted loss equals w * |target - prediction| averaged by hand, with the network's own
    (unweighted) prediction, plus ACT's KL term."""
    policy, pre, _, meta = _relative_policy(
        synthetic_dataset, use_vae=use_vae, action_loss_weights={"gripper": 4.0}
    )
    grip = JOINT_NAMES.index("gripper")
    expected_weights = torch.ones(len(JOINT_NAMES))
    expected_weights[grip] = 4.0
    torch.testing.assert_close(policy.loss_weights, expected_weights)
    policy.train()
    batch = pre(unbatched_observation(meta, seed=4))
    batch[ACTION] = torch.randn(1, 4, 7, generator=torch.Generator().manual_seed(5))
    batch["action_is_pad"] = torch.tensor([[False, False, False, True]])
    torch.manual_seed(0)
    loss, info = policy.forward(batch)
    torch.manual_seed(0)
    target = policy.relative_actions.encode(batch[ACTION], batch[OBS_STATE])
    images = dict(
        batch, **{ACTION: target, "observation.images": [batch[k] for k in policy.config.image_features]}
    )
    predicted, (mu, log_sigma_x2) = policy.model(images)
    weighted = ((predicted - target).abs() * expected_weights)[:, :3]  # the padded step is masked
    expected = weighted.mean()
    if use_vae:
        kld = (-0.5 * (1 + log_sigma_x2 - mu.pow(2) - log_sigma_x2.exp())).sum(-1).mean()
        expected = expected + policy.config.kl_weight * kld
    torch.testing.assert_close(loss, expected)
    assert info["l1_loss"] == pytest.approx(weighted.mean().item(), rel=1e-5)
    with pytest.raises(ValueError, match=r"`action_loss_weights` entry 'wrist'"):
        _relative_policy(synthetic_dataset, action_loss_weights={"wrist": 2.0})
