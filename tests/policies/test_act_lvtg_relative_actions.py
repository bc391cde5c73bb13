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
from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import ACTLVTGPolicy, split_previous_action
from lerobot_lvtg.policies.act_lvtg.relative_actions import (
    RelativeActionCodec,
    command_lead_statistics,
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
    encoded = codec.encode(a_n, codec.anchor(s_n))
    expected = (
        raw_actions[..., 1] - raw_state[:, None, 1] - torch.tensor([0.01, 0.02, 0.03])
    ) / torch.tensor([0.1, 0.2, 0.3])
    torch.testing.assert_close(encoded[..., 1], expected, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(encoded[..., 0], a_n[..., 0])  # the absolute dimension is untouched
    torch.testing.assert_close(codec.decode(encoded, codec.anchor(s_n)), a_n, atol=1e-5, rtol=1e-5)


def _relative_policy(synthetic_dataset, **overrides):
    meta = LeRobotDatasetMetadata(synthetic_dataset.repo_id, root=synthetic_dataset.root)
    cfg = ACTLVTGConfig(
        **{
            **TINY_ACT,
            "chunk_size": 4,
            "n_action_steps": 4,
            "relative_action_joints": ["gripper"],
            **overrides,
        }
    )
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


def _predict_zero_offset(policy, dim: int) -> None:
    """Make the network output a standardised offset of 0 for action dimension `dim` (ACT's own output
    for the others)."""
    original = policy.model.forward

    def zero_offset(batch):
        actions, latent = original(batch)
        actions = actions.clone()
        actions[..., dim] = 0.0
        return actions, latent

    policy.model.forward = zero_offset


def test_a_zero_offset_prediction_holds_the_current_state(synthetic_dataset):
    """If the network predicts a standardised offset of 0, the robot receives state + mean offset of step k:
    the policy's output (after LeRobot's postprocessor) is an absolute target anchored at the chunk's start."""
    policy, pre, post, meta = _relative_policy(synthetic_dataset)
    policy.eval()
    grip = JOINT_NAMES.index("gripper")
    obs = unbatched_observation(meta)
    batch = pre(obs)
    _predict_zero_offset(policy, grip)
    chunk = post(policy.predict_action_chunk(batch))  # (1, 4, 7), dataset units
    expected = obs[OBS_STATE][grip] + policy.relative_actions.offset_mean[:, 0]
    torch.testing.assert_close(chunk[0, :, grip], expected, atol=1e-5, rtol=1e-5)
    # select_action executes the same chunk, action by action, each anchored at the chunk's start state.
    policy.reset()
    executed = [post(policy.select_action(batch))[0, grip] for _ in range(4)]
    torch.testing.assert_close(torch.stack(executed), expected, atol=1e-5, rtol=1e-5)


def test_uncentred_offset_statistics_are_zero_and_the_root_mean_square():
    rng = np.random.default_rng(1)
    states = [rng.normal(size=(n, 2)) for n in (6, 3, 8)]
    actions = [rng.normal(loc=0.5, size=(len(s), 2)) for s in states]
    mean, rms = offset_statistics(states, actions, dims=[1], horizon=4, centred=False)
    np.testing.assert_array_equal(mean, np.zeros((4, 1)))
    for k in range(4):
        diffs = [
            a[t + k, 1] - s[t, 1] for s, a in zip(states, actions, strict=True) for t in range(len(a) - k)
        ]
        np.testing.assert_allclose(rms[k, 0], np.sqrt(np.mean(np.square(diffs))), atol=1e-12)


def test_an_uncentred_policy_holds_the_state_on_a_zero_output(synthetic_dataset):
    """`relative_action_centred=false`: offsets are standardised about zero by their dataset RMS, so a
    network output of 0 is a hold at the chunk's start state, at every chunk step."""
    policy, pre, post, meta = _relative_policy(synthetic_dataset, relative_action_centred=False)
    grip = JOINT_NAMES.index("gripper")
    states, actions = read_episode_columns(synthetic_dataset.root, OBS_STATE, ACTION)
    _, rms = offset_statistics(states, actions, [grip], 4, centred=False)
    assert not np.allclose(offset_statistics(states, actions, [grip], 4)[0], 0.0)  # the centred mean is not
    torch.testing.assert_close(policy.relative_actions.offset_mean, torch.zeros(4, 1))
    torch.testing.assert_close(policy.relative_actions.offset_std, torch.tensor(rms, dtype=torch.float32))
    policy.eval()
    obs = unbatched_observation(meta)
    _predict_zero_offset(policy, grip)
    chunk = post(policy.predict_action_chunk(pre(obs)))
    torch.testing.assert_close(chunk[0, :, grip], obs[OBS_STATE][grip].expand(4), atol=1e-5, rtol=1e-5)


def test_uncentred_offsets_need_relative_joints():
    with pytest.raises(ValueError, match="`relative_action_centred=false` standardises"):
        ACTLVTGConfig(**TINY_ACT, relative_action_centred=False)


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
    target = policy.relative_actions.encode(batch[ACTION], policy.relative_actions.anchor(batch[OBS_STATE]))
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


def test_fine_tuning_converts_with_the_new_datasets_normalisation(synthetic_dataset, tmp_path):
    """`lerobot-train --policy.path=<checkpoint>` on another dataset re-normalises actions and states with
    that dataset's statistics; the relative targets the policy then trains on must still be the raw
    offsets action - state, standardised by the checkpoint's own offset statistics."""
    import copy

    from lerobot.configs.policies import PreTrainedConfig

    policy, _, _, meta = _relative_policy(synthetic_dataset)
    policy.save_pretrained(tmp_path)
    new_meta = LeRobotDatasetMetadata(synthetic_dataset.repo_id, root=synthetic_dataset.root)
    new_meta.stats = copy.deepcopy(meta.stats)
    for key, shift in ((ACTION, 0.01), (OBS_STATE, -0.02)):
        new_meta.stats[key]["mean"] = np.asarray(new_meta.stats[key]["mean"]) + shift
        new_meta.stats[key]["std"] = np.asarray(new_meta.stats[key]["std"]) * 2.0
    cfg = PreTrainedConfig.from_pretrained(tmp_path)
    cfg.pretrained_path = tmp_path
    tuned = make_policy(cfg, ds_meta=new_meta)  # what `lerobot-train` builds for a fine-tuning run

    grip = JOINT_NAMES.index("gripper")
    rng = np.random.default_rng(0)
    raw_actions = rng.normal(0.03, 0.01, (1, 4, 7))
    raw_state = rng.normal(0.03, 0.01, (1, 7))

    def normalised(x, key):  # LeRobot's MEAN_STD normalisation with the new dataset's statistics
        stats = new_meta.stats[key]
        return torch.as_tensor((x - stats["mean"]) / (stats["std"] + 1e-8), dtype=torch.float32)

    codec = tuned.relative_actions
    encoded = codec.encode(normalised(raw_actions, ACTION), codec.anchor(normalised(raw_state, OBS_STATE)))
    offsets = raw_actions[0, :, grip] - raw_state[0, grip]
    expected = (
        offsets - policy.relative_actions.offset_mean[:, 0].numpy()
    ) / policy.relative_actions.offset_std[:, 0].numpy()
    np.testing.assert_allclose(encoded[0, :, grip].numpy(), expected, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(codec.offset_mean, policy.relative_actions.offset_mean)
    # Loaded for inference (no dataset), the checkpoint's own normalisation stays.
    loaded = ACTLVTGPolicy.from_pretrained(tmp_path)
    torch.testing.assert_close(loaded.relative_actions.action_offset, policy.relative_actions.action_offset)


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
    target = policy.relative_actions.encode(batch[ACTION], policy.relative_actions.anchor(batch[OBS_STATE]))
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


# --- Offsets from the previous command (`relative_action_anchor="previous_action"`) ---


@pytest.fixture(scope="module")
def commanded_dataset(synthetic_dataset, tmp_path_factory):
    """The synthetic dataset with gripper commands that differ from the next state (a servo that lags its
    target), so that the previous command and the state are different anchors."""
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    root = tmp_path_factory.mktemp("commanded") / "dataset"
    shutil.copytree(synthetic_dataset.root, root)
    grip = JOINT_NAMES.index("gripper")
    for path in sorted((root / "data").glob("*/*.parquet")):
        table = pq.read_table(path)
        actions = np.stack(table.column(ACTION).to_numpy(zero_copy_only=False)).astype(np.float32)
        index = table.column("index").to_numpy()
        actions[:, grip] += 0.004 * np.sin(0.7 * index)
        column = pa.FixedSizeListArray.from_arrays(pa.array(actions.reshape(-1)), actions.shape[1])
        table = table.set_column(table.schema.get_field_index(ACTION), table.schema.field(ACTION), column)
        pq.write_table(table, path)
    return LeRobotDatasetMetadata(synthetic_dataset.repo_id, root=root)


def test_offset_statistics_from_the_previous_action_match_a_direct_computation():
    rng = np.random.default_rng(1)
    states = [rng.normal(size=(n, 2)) for n in (6, 3, 8)]
    actions = [rng.normal(size=(len(s), 2)) for s in states]
    mean, std = offset_statistics(states, actions, dims=[1], horizon=4, anchor="previous_action")
    for k in range(4):
        diffs = [
            a[t + k, 1] - (a[t - 1, 1] if t > 0 else s[0, 1])  # the state at an episode's first frame
            for s, a in zip(states, actions, strict=True)
            for t in range(len(a) - k)
        ]
        np.testing.assert_allclose(mean[k, 0], np.mean(diffs), atol=1e-12)
        np.testing.assert_allclose(std[k, 0], np.std(diffs), atol=1e-12)


def test_codec_anchor_takes_the_previous_command_where_valid():
    codec = RelativeActionCodec(dims=[1], horizon=2)
    stats_a = {"mean": [0.0, 1.0], "std": [1.0, 2.0]}
    stats_s = {"mean": [0.0, -1.0], "std": [1.0, 0.5]}
    codec.set_statistics(stats_a, stats_s, NormalizationMode.MEAN_STD, NormalizationMode.MEAN_STD,
                         np.zeros((2, 1)), np.ones((2, 1)))  # fmt: skip
    state_n = torch.tensor([[0.0, 2.0], [0.0, 4.0]])
    previous_n = torch.tensor([[0.0, 3.0], [0.0, 5.0]])
    anchor = codec.anchor(state_n, previous_n, torch.tensor([True, False]))
    # Raw values: the previous command 3 * 2 + 1 = 7 in row 0; the state 4 * 0.5 - 1 = 1 in row 1.
    torch.testing.assert_close(anchor, torch.tensor([[7.0], [1.0]]), atol=1e-6, rtol=0)
    torch.testing.assert_close(codec.anchor(state_n), torch.tensor([[0.0], [1.0]]), atol=1e-6, rtol=0)


def test_previous_action_anchor_is_validated():
    with pytest.raises(ValueError, match="`relative_action_anchor='previous_action'` anchors"):
        ACTLVTGConfig(**TINY_ACT, relative_action_anchor="previous_action")
    with pytest.raises(ValueError, match="`relative_action_anchor` must be one of"):
        ACTLVTGConfig(**TINY_ACT, relative_action_joints=["gripper"], relative_action_anchor="last")
    cfg = ACTLVTGConfig(**{**TINY_ACT, "chunk_size": 4, "n_action_steps": 4},
                        relative_action_joints=["gripper"], relative_action_anchor="previous_action")  # fmt: skip
    assert cfg.action_delta_indices == [-1, 0, 1, 2, 3]
    assert ACTLVTGConfig(**{**TINY_ACT, "chunk_size": 4, "n_action_steps": 4}).action_delta_indices == [
        0,
        1,
        2,
        3,
    ]
    chunk_only = {ACTION: torch.zeros(1, 4, 7), "action_is_pad": torch.zeros(1, 4, dtype=torch.bool)}
    with pytest.raises(ValueError, match="needs 'action' with the previous step and the chunk"):
        split_previous_action(chunk_only, chunk_size=4)


def test_a_zero_offset_from_the_previous_command_holds_it(commanded_dataset):
    """With a standardised offset of 0 the gripper target is the previous command + the mean offset of
    step k: executed step by step, the targets walk by mean[0] from the state; `reset` starts over."""
    policy, pre, post, meta = _relative_policy(
        commanded_dataset, n_action_steps=1, relative_action_anchor="previous_action"
    )
    policy.eval()
    grip = JOINT_NAMES.index("gripper")
    obs = unbatched_observation(meta)
    batch = pre(obs)
    _predict_zero_offset(policy, grip)
    mean = policy.relative_actions.offset_mean[:, 0]
    chunk = post(policy.predict_action_chunk(batch))  # no previous command yet: the state anchors
    torch.testing.assert_close(chunk[0, :, grip], obs[OBS_STATE][grip] + mean, atol=1e-5, rtol=1e-5)
    for _ in range(2):
        policy.reset()
        executed = torch.stack([post(policy.select_action(batch))[0, grip] for _ in range(3)])
        expected = obs[OBS_STATE][grip] + mean[0] * torch.arange(1, 4)
        torch.testing.assert_close(executed, expected, atol=1e-5, rtol=1e-5)


def test_training_on_dataset_frames_is_anchored_at_the_previous_action(commanded_dataset):
    """The loss on LeRobotDataset batches (built with the policy's `action_delta_indices`) equals the L1 to
    targets encoded here from the dataset's own rows: action[t - 1], or the state at an episode's start."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    policy, pre, _, meta = _relative_policy(
        commanded_dataset, use_vae=False, relative_action_anchor="previous_action"
    )
    chunk, fps = policy.config.chunk_size, meta.fps
    windows = LeRobotDataset(
        meta.repo_id,
        root=meta.root,
        delta_timestamps={ACTION: [i / fps for i in policy.config.action_delta_indices]},
    )
    rows = LeRobotDataset(meta.repo_id, root=meta.root)  # one frame per item: the independent reference
    first = int(meta.episodes["dataset_from_index"][1])
    frames = [first, first + 3]  # an episode's first frame (no previous command) and a later one
    items = [windows[i] for i in frames]
    assert items[0]["action_is_pad"][0] and not items[1]["action_is_pad"][0]
    batch = {
        k: torch.stack([it[k] for it in items]) for k in items[0] if isinstance(items[0][k], torch.Tensor)
    }
    processed = pre(dict(batch))
    policy.train()
    torch.manual_seed(0)
    loss, _ = policy.forward(processed)

    grip = JOINT_NAMES.index("gripper")
    codec = policy.relative_actions
    expected_target = processed[ACTION][:, 1:].clone()
    for b, i in enumerate(frames):
        anchor = rows[i][OBS_STATE][grip] if i == first else rows[i - 1][ACTION][grip]
        for k in range(chunk):
            raw = rows[i + k][ACTION][grip]
            expected_target[b, k, grip] = (raw - anchor - codec.offset_mean[k, 0]) / codec.offset_std[k, 0]
    torch.manual_seed(0)
    inputs = dict(processed, **{ACTION: expected_target, "action_is_pad": processed["action_is_pad"][:, 1:]})
    inputs["observation.images"] = [processed[k] for k in policy.config.image_features]
    predicted, _ = policy.model(inputs)
    torch.testing.assert_close(loss, (predicted - expected_target).abs().mean(), atol=1e-5, rtol=1e-5)


def test_offline_evaluation_anchors_each_frame_at_its_previous_action(commanded_dataset, tmp_path):
    """`evaluate_policy_offline` on a "previous_action" checkpoint equals the error computed here frame by
    frame, each prediction anchored at the dataset's previous command (the state at the episode's start)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_lvtg.policies.act_lvtg.evaluation import evaluate_policy_offline

    policy, pre, post, meta = _relative_policy(commanded_dataset, relative_action_anchor="previous_action")
    checkpoint = tmp_path / "pretrained_model"
    policy.save_pretrained(checkpoint)
    pre.save_pretrained(checkpoint)
    post.save_pretrained(checkpoint)
    first, end = (int(meta.episodes[k][1]) for k in ("dataset_from_index", "dataset_to_index"))
    result = evaluate_policy_offline(checkpoint, meta.repo_id, meta.root, [1], batch_size=end - first)

    rows = LeRobotDataset(meta.repo_id, root=meta.root)
    stats = meta.stats[ACTION]
    mean, std = torch.as_tensor(stats["mean"]).float(), torch.as_tensor(stats["std"]).float()
    chunk = policy.config.chunk_size
    policy.eval()
    total, count = torch.zeros(len(JOINT_NAMES), dtype=torch.float64), 0
    with torch.no_grad():
        for i in range(first, end):
            obs = {k: v.unsqueeze(0) for k, v in rows[i].items() if k.startswith("observation.")}
            processed = pre(obs)
            policy.reset()
            if i > first:
                policy.set_previous_action(((rows[i - 1][ACTION] - mean) / (std + 1e-8)).unsqueeze(0))
            predicted = post(policy.predict_action_chunk(processed))[0]
            for k in range(min(chunk, end - i)):
                total += (predicted[k] - rows[i + k][ACTION]).abs().double()
                count += 1
    expected = (total / count).tolist()
    assert result["frames"] == end - first
    assert result["action_mae_per_dim"] == pytest.approx(expected, rel=1e-4, abs=1e-6)


# --- The previous command as an encoder token (`previous_action_token`) ---


def _record_leads(policy) -> list:
    """The raw leads the policy's previous-command token receives, one (B, n) tensor per call."""
    seen = []
    policy.model.command_token.register_forward_pre_hook(lambda module, args: seen.append(args[0].clone()))
    return seen


def test_command_lead_statistics_match_a_direct_computation():
    rng = np.random.default_rng(2)
    states = [rng.normal(size=(n, 3)) for n in (5, 1, 7)]
    actions = [rng.normal(size=(len(s), 3)) for s in states]
    mean, std = command_lead_statistics(states, actions, dims=[0, 2])
    leads = [
        (a[t - 1, [0, 2]] if t > 0 else s[0, [0, 2]]) - s[t, [0, 2]]  # zero at an episode's first frame
        for s, a in zip(states, actions, strict=True)
        for t in range(len(a))
    ]
    np.testing.assert_allclose(mean, np.mean(leads, 0), atol=1e-12)
    np.testing.assert_allclose(std, np.std(leads, 0), atol=1e-12)


def test_previous_action_token_is_validated():
    with pytest.raises(ValueError, match="`previous_action_token=true` encodes the previous command"):
        ACTLVTGConfig(**TINY_ACT, previous_action_token=True)
    cfg = ACTLVTGConfig(**{**TINY_ACT, "chunk_size": 4, "n_action_steps": 4},
                        relative_action_joints=["gripper"], previous_action_token=True)  # fmt: skip
    assert cfg.relative_action_anchor == "state" and cfg.action_delta_indices == [-1, 0, 1, 2, 3]


def test_token_training_reads_the_dataset_lead_and_keeps_the_state_anchor(commanded_dataset):
    """Under the state anchor with the token, a LeRobotDataset batch trains on targets anchored at the state
    (computed here from the dataset's rows) while the token receives action[t - 1] - state[t] (zero at an
    episode's first frame); its statistics are the dataset's."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    policy, pre, _, meta = _relative_policy(commanded_dataset, use_vae=False, previous_action_token=True)
    grip = JOINT_NAMES.index("gripper")
    states, actions = read_episode_columns(meta.root, OBS_STATE, ACTION)
    lead_mean, lead_std = command_lead_statistics(states, actions, [grip])
    token = policy.model.command_token
    torch.testing.assert_close(token.lead_mean, torch.tensor(lead_mean, dtype=torch.float32))
    torch.testing.assert_close(token.lead_std, torch.tensor(lead_std, dtype=torch.float32))

    chunk, fps = policy.config.chunk_size, meta.fps
    windows = LeRobotDataset(
        meta.repo_id,
        root=meta.root,
        delta_timestamps={ACTION: [i / fps for i in policy.config.action_delta_indices]},
    )
    rows = LeRobotDataset(meta.repo_id, root=meta.root)
    first = int(meta.episodes["dataset_from_index"][1])
    frames = [first, first + 3]
    items = [windows[i] for i in frames]
    batch = {
        k: torch.stack([it[k] for it in items]) for k in items[0] if isinstance(items[0][k], torch.Tensor)
    }
    processed = pre(dict(batch))
    seen = _record_leads(policy)
    policy.train()
    torch.manual_seed(0)  # the same dropout masks in both forward passes
    loss, _ = policy.forward(processed)

    expected_lead = torch.stack(
        [
            (rows[i][OBS_STATE][grip] if i == first else rows[i - 1][ACTION][grip]) - rows[i][OBS_STATE][grip]
            for i in frames
        ]
    )[:, None]
    assert len(seen) == 1 and float(expected_lead[1].abs()) > 1e-4  # the later frame's lead is not zero
    torch.testing.assert_close(seen[0], expected_lead, atol=1e-5, rtol=0)

    codec = policy.relative_actions
    expected_target = processed[ACTION][:, 1:].clone()
    for b, i in enumerate(frames):
        for k in range(chunk):
            raw = rows[i + k][ACTION][grip] - rows[i][OBS_STATE][grip]
            expected_target[b, k, grip] = (raw - codec.offset_mean[k, 0]) / codec.offset_std[k, 0]
    inputs = dict(processed, **{ACTION: expected_target, "action_is_pad": processed["action_is_pad"][:, 1:]})
    inputs["observation.images"] = [processed[k] for k in policy.config.image_features]
    inputs["action.previous_lead"] = expected_lead
    torch.manual_seed(0)
    predicted, _ = policy.model(inputs)
    torch.testing.assert_close(loss, (predicted - expected_target).abs().mean(), atol=1e-5, rtol=1e-5)


def test_token_at_inference_reads_the_command_select_action_returned(commanded_dataset, tmp_path):
    """Step by step, the token receives the lead of the command the policy returned one step before over the
    current state (zero after `reset`); a saved and reloaded checkpoint predicts the same chunks."""
    policy, pre, post, meta = _relative_policy(
        commanded_dataset,
        n_action_steps=1,
        relative_action_anchor="previous_action",
        previous_action_token=True,
    )
    policy.eval()
    grip = JOINT_NAMES.index("gripper")
    seen = _record_leads(policy)
    observations = [unbatched_observation(meta, seed=s) for s in range(3)]
    returned = [post(policy.select_action(pre(obs)))[0, grip] for obs in observations]
    expected = [0.0] + [float(returned[t - 1] - observations[t][OBS_STATE][grip]) for t in (1, 2)]
    assert [round(float(lead), 6) for lead in torch.cat(seen)[:, 0]] == pytest.approx(expected, abs=1e-5)

    policy.save_pretrained(tmp_path / "checkpoint")
    reloaded = ACTLVTGPolicy.from_pretrained(tmp_path / "checkpoint")
    for p in (policy, reloaded):
        p.reset()
        p.set_previous_action(pre(observations[0])[OBS_STATE].new_full((1, len(JOINT_NAMES)), 0.5))
    batch = pre(observations[1])
    torch.testing.assert_close(reloaded.predict_action_chunk(batch), policy.predict_action_chunk(batch))
    torch.testing.assert_close(reloaded.model.command_token.lead_std, policy.model.command_token.lead_std)
