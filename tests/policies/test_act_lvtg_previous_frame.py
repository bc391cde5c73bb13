"""`tactile_previous_frame`: the "raw" tactile backbone also sees each frame's change since the previous step.

Checked against LeRobot's own dataset reads (the previous frame of the same episode, read on its own) and
against explicit predictions with a known previous frame.
"""

import copy

import pytest
import torch
import torchvision
from act_lvtg_helpers import TACTILE_KEYS, unbatched_observation
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.constants import ACTION
from tiny_act import TINY_ACT
from torchvision.models._utils import IntermediateLayerGetter

from lerobot_lvtg.benchmark.sim_protocol import ProtocolBudget
from lerobot_lvtg.datasets.in_memory import InMemoryLeRobotDataset
from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig
from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import (
    ACTLVTGPolicy,
    _widen_first_convolution,
    previous_frame_key,
)

RAW_PREVIOUS = {"tactile_mode": "raw", "tactile_previous_frame": True}


def _meta(dataset) -> LeRobotDatasetMetadata:
    return LeRobotDatasetMetadata(dataset.repo_id, root=dataset.root)


def _policy(meta, **overrides):
    cfg = ACTLVTGConfig(**{**TINY_ACT, **RAW_PREVIOUS, "use_vae": False, **overrides})
    torch.manual_seed(0)
    return make_policy(cfg, ds_meta=meta), cfg


def test_the_option_asks_for_the_previous_observation_and_needs_raw_mode():
    assert ACTLVTGConfig(**TINY_ACT, **RAW_PREVIOUS).observation_delta_indices == [-1, 0]
    assert ACTLVTGConfig(**TINY_ACT, tactile_mode="raw").observation_delta_indices is None
    for mode in ("none", "pretrained"):
        with pytest.raises(ValueError, match=rf"`tactile_previous_frame=true`.*got '{mode}'"):
            ACTLVTGConfig(**TINY_ACT, tactile_mode=mode, tactile_previous_frame=True)


def test_lerobot_yields_the_episodes_previous_frame_and_memory_serves_the_same(synthetic_dataset):
    """LeRobot's read with the policy's delta indices: index -1 is the previous frame of the same episode,
    the first frame its own predecessor; the in-memory dataset returns exactly the same samples."""
    meta = _meta(synthetic_dataset)
    cfg = ACTLVTGConfig(**TINY_ACT, **RAW_PREVIOUS)
    from lerobot.utils.feature_utils import dataset_to_policy_features

    features = dataset_to_policy_features(meta.features)
    cfg.input_features = {k: f for k, f in features.items() if k != ACTION}
    cfg.output_features = {ACTION: features[ACTION]}
    history = LeRobotDataset(
        meta.repo_id, root=meta.root, delta_timestamps=resolve_delta_timestamps(cfg, meta)
    )
    plain = LeRobotDataset(meta.repo_id, root=meta.root)
    in_memory = InMemoryLeRobotDataset(history)
    first_of_episode = set(meta.episodes["dataset_from_index"])
    for idx in (0, 1, 2, 39, 40, 41):
        item = history[idx]
        previous = idx if idx in first_of_episode else idx - 1
        for key in TACTILE_KEYS:
            assert item[key].shape[0] == 2
            torch.testing.assert_close(item[key][0], plain[previous][key], rtol=0, atol=0)
            torch.testing.assert_close(item[key][1], plain[idx][key], rtol=0, atol=0)
        assert item[f"{TACTILE_KEYS[0]}_is_pad"].tolist() == [idx in first_of_episode, False]
        memory_item = in_memory[idx]
        for key, value in item.items():
            if isinstance(value, torch.Tensor):
                torch.testing.assert_close(memory_item[key], value, rtol=0, atol=0)


def test_the_loss_on_a_history_batch_is_that_of_the_current_frames_with_their_predecessors(synthetic_dataset):
    meta = _meta(synthetic_dataset)
    policy, cfg = _policy(meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    fps = meta.fps
    history = LeRobotDataset(
        meta.repo_id, root=meta.root, delta_timestamps=resolve_delta_timestamps(cfg, meta)
    )
    chunked = LeRobotDataset(  # the same samples without the observation history
        meta.repo_id, root=meta.root, delta_timestamps={ACTION: [i / fps for i in cfg.action_delta_indices]}
    )
    plain = LeRobotDataset(meta.repo_id, root=meta.root)
    rows = [0, 5, 41, 77]  # 0 and 40 start episodes

    def collate(items):
        return {
            k: torch.stack([it[k] for it in items])
            for k, v in items[0].items()
            if isinstance(v, torch.Tensor)
        }

    with_history = pre(collate([history[i] for i in rows]))
    current = pre(collate([chunked[i] for i in rows]))
    previous = pre(collate([plain[i if i in (0, 40) else i - 1] for i in rows]))
    explicit = dict(current, **{previous_frame_key(k): previous[k] for k in TACTILE_KEYS})
    policy.eval()  # dropout off, batch-norm statistics fixed: both calls compute the same function
    loss, _ = policy.forward(with_history)
    expected, _ = policy.forward(explicit)
    torch.testing.assert_close(loss, expected)
    # The previous frame is read: with every frame its own predecessor (no change) the loss differs.
    unchanged, _ = policy.forward(dict(current, **{previous_frame_key(k): current[k] for k in TACTILE_KEYS}))
    assert not torch.allclose(unchanged, expected)


def test_select_action_remembers_the_last_steps_frames_until_reset(synthetic_dataset, tmp_path):
    """ACT's action queue (3 actions per chunk): the chunk predicted at step 4 reads step 3's tactile frames,
    also though steps 2 and 3 predicted nothing; after `reset()` the first frame is its own predecessor."""
    meta = _meta(synthetic_dataset)
    policy, cfg = _policy(meta, n_action_steps=3)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    obs = [pre(unbatched_observation(meta, seed)) for seed in range(4)]
    policy.save_pretrained(tmp_path / "ckpt")
    policy = ACTLVTGPolicy.from_pretrained(tmp_path / "ckpt").eval()
    assert policy.config.tactile_previous_frame
    reference = copy.deepcopy(policy)

    def chunk(o, previous):
        return reference.predict_action_chunk(
            dict(o, **{previous_frame_key(k): previous[k] for k in TACTILE_KEYS})
        )

    policy.reset()
    first = chunk(obs[0], obs[0])
    for step in range(3):
        torch.testing.assert_close(policy.select_action(obs[step]), first[:, step])
    fourth = policy.select_action(obs[3])
    torch.testing.assert_close(fourth, chunk(obs[3], obs[2])[:, 0])
    assert not torch.allclose(fourth, chunk(obs[3], obs[3])[:, 0])
    policy.reset()
    torch.testing.assert_close(policy.select_action(obs[3]), chunk(obs[3], obs[3])[:, 0])


def test_widening_keeps_the_frame_channels_and_zero_new_channels_change_nothing():
    torch.manual_seed(0)
    trunk = IntermediateLayerGetter(
        torchvision.models.resnet18(weights=None), {"layer4": "feature_map"}
    ).eval()
    x, change = torch.rand(2, 3, 48, 64), torch.rand(2, 3, 48, 64)
    before = trunk(x)["feature_map"]
    widened = copy.deepcopy(trunk)
    _widen_first_convolution(widened, 6, zero_new=True)
    assert widened.conv1.in_channels == 6
    torch.testing.assert_close(widened(torch.cat([x, change], 1))["feature_map"], before)
    _widen_first_convolution(trunk, 6, zero_new=False)
    old_weight = widened.conv1.weight[:, :3]
    torch.testing.assert_close(trunk.conv1.weight[:, :3], old_weight)
    assert trunk.conv1.weight[:, 3:].abs().sum() > 0


def test_the_protocol_gives_the_option_to_the_raw_variant_only():
    budget = ProtocolBudget(tactile_previous_frame=True)
    assert "--policy.tactile_previous_frame=true" in budget.variant_args("raw")
    for variant in ("none", "pretrained"):
        assert not any("tactile_previous_frame" in a for a in budget.variant_args(variant))
    assert not any("tactile_previous_frame" in a for a in ProtocolBudget().variant_args("raw"))
