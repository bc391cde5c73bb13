"""`reactive_action_joints`: under temporal ensembling, the named dimensions act on the newest chunk alone."""

import pytest
import torch
from act_lvtg_helpers import unbatched_observation
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors
from tiny_act import TINY_ACT

from lerobot_lvtg.datasets.synthetic import JOINT_NAMES
from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig
from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import ACTLVTGPolicy

ENSEMBLED = {"chunk_size": 4, "n_action_steps": 1, "temporal_ensemble_coeff": 0.01}


def _policy(meta, **overrides):
    cfg = ACTLVTGConfig(**{**TINY_ACT, **ENSEMBLED, **overrides})
    return make_policy(cfg, ds_meta=meta), cfg


def test_reactive_joints_take_the_newest_chunk_and_the_rest_lerobots_ensemble(synthetic_dataset, tmp_path):
    meta = LeRobotDatasetMetadata(synthetic_dataset.repo_id, root=synthetic_dataset.root)
    torch.manual_seed(0)
    plain, cfg = _policy(meta)
    plain.save_pretrained(tmp_path / "plain")
    # The same weights, executed with the gripper reactive: a checkpoint's config overridden, as
    # `--policy.reactive_action_joints` after `--policy.path` does.
    override = PreTrainedConfig.from_pretrained(tmp_path / "plain")
    override.reactive_action_joints = ["gripper"]
    reactive = ACTLVTGPolicy.from_pretrained(tmp_path / "plain", config=override)
    grip = JOINT_NAMES.index("gripper")
    assert reactive.reactive_dims == [grip]
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    plain.reset(), reactive.reset()
    others = [i for i in range(len(JOINT_NAMES)) if i != grip]
    ensemble_differs = []
    for obs in (unbatched_observation(meta, seed) for seed in range(6)):
        batch = pre(obs)
        newest = reactive.predict_action_chunk(batch)[:, 0]
        ensembled = plain.select_action(batch)  # LeRobot's ACT temporal ensembling
        action = reactive.select_action(batch)
        torch.testing.assert_close(action[:, others], ensembled[:, others])
        torch.testing.assert_close(action[:, grip], newest[:, grip])
        ensemble_differs.append(not torch.allclose(ensembled[:, grip], newest[:, grip], atol=1e-4))
    assert ensemble_differs[0] is False and any(ensemble_differs[1:])  # the first step has one chunk only
    # The setting is the checkpoint's own once saved.
    reactive.save_pretrained(tmp_path / "reactive")
    assert ACTLVTGPolicy.from_pretrained(tmp_path / "reactive").reactive_dims == [grip]


def test_reactive_joints_are_refused_without_ensembling_or_by_an_unknown_name(synthetic_dataset):
    meta = LeRobotDatasetMetadata(synthetic_dataset.repo_id, root=synthetic_dataset.root)
    with pytest.raises(ValueError, match=r"reactive_action_joints.*temporal_ensemble_coeff"):
        _policy(meta, temporal_ensemble_coeff=None, n_action_steps=4, reactive_action_joints=["gripper"])
    with pytest.raises(ValueError, match=r"`reactive_action_joints` entry 'wrist_yaw'"):
        _policy(meta, reactive_action_joints=["wrist_yaw"])
