"""Packaging and discovery: stock LeRobot must find everything this package registers."""

import json
import subprocess
import sys
import textwrap
from importlib.metadata import distribution

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_lvtg.datasets.synthetic import (
    FRONT_KEY,
    TACTILE_LEFT_KEY,
    TACTILE_RIGHT_KEY,
    generate_episode,
    tactile_reference,
)

# Every type this package registers, per LeRobot registry.
EXPECTED_REGISTRATIONS: dict[str, set[str]] = {
    "policy": {"act_lvtg"},
    "camera": {"lvtg"},
    "robot": {"so101_follower_lvtg", "lvtg_sim"},
    "teleop": {"lvtg_sim_scripted"},
    "env": {"lvtg_sim"},
    "processor": {"lvtg_tactile_enhance", "lvtg_tactile_frame_check"},
    "optimizer": {"adamw_fused"},
}


# Python run in a fresh interpreter: LeRobot's own discovery, then `registries` holds every registry's names.
STOCK_DISCOVERY_CODE = textwrap.dedent(
    """
    import json, sys
    from lerobot.utils.import_utils import register_third_party_plugins
    from lerobot.cameras.configs import CameraConfig
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.configs import EnvConfig
    from lerobot.optim.optimizers import OptimizerConfig
    from lerobot.processor.pipeline import ProcessorStepRegistry
    from lerobot.robots.config import RobotConfig
    from lerobot.teleoperators.config import TeleoperatorConfig
    assert "lerobot_lvtg" not in sys.modules
    register_third_party_plugins()
    registries = {
        "policy": sorted(PreTrainedConfig.get_known_choices()),
        "camera": sorted(CameraConfig.get_known_choices()),
        "robot": sorted(RobotConfig.get_known_choices()),
        "teleop": sorted(TeleoperatorConfig.get_known_choices()),
        "env": sorted(EnvConfig.get_known_choices()),
        "processor": sorted(ProcessorStepRegistry.list()),
        "optimizer": sorted(OptimizerConfig.get_known_choices()),
    }
    """
)


def _registries_after_stock_discovery() -> dict[str, list[str]]:
    """Run LeRobot's own `register_third_party_plugins()` in a fresh interpreter, never importing us."""
    code = (
        STOCK_DISCOVERY_CODE
        + 'print(json.dumps({"imported": "lerobot_lvtg" in sys.modules, **registries}))\n'
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_distribution_name_is_discoverable():
    # LeRobot matches the raw METADATA Name against `lerobot_policy_` (underscores, verbatim).
    assert distribution("lerobot_policy_lvtg").metadata["Name"] == "lerobot_policy_lvtg"


def test_stock_discovery_registers_everything():
    registries = _registries_after_stock_discovery()
    assert registries["imported"], "register_third_party_plugins() did not import lerobot_lvtg"
    for registry, names in EXPECTED_REGISTRATIONS.items():
        missing = names - set(registries[registry])
        assert not missing, f"{registry} registry lacks {sorted(missing)}"


def test_import_without_lerobot_fails_with_one_clear_message():
    code = textwrap.dedent(
        """
        import sys
        sys.modules["lerobot"] = None  # what Python does for a package that is not installed
        try:
            import lerobot_lvtg
        except ImportError as e:
            print(str(e))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "needs `lerobot`" in out.stdout


def test_synthetic_dataset_layout(synthetic_dataset, synthetic_spec):
    features = synthetic_dataset.meta.features
    assert features[FRONT_KEY]["dtype"] == "video"
    assert features[TACTILE_LEFT_KEY]["dtype"] == "image"
    assert features[TACTILE_RIGHT_KEY]["dtype"] == "image"
    assert tuple(features["observation.state"]["shape"]) == (7,)
    assert synthetic_dataset.meta.total_episodes == synthetic_spec.num_episodes
    assert synthetic_dataset.num_frames == synthetic_spec.num_episodes * synthetic_spec.episode_length

    # Reopen from disk as training would, and check the lossless tactile frames bit for bit.
    reopened = LeRobotDataset("local/lvtg_synthetic", root=synthetic_dataset.root)
    episode = generate_episode(synthetic_spec, 1)
    t = synthetic_spec.episode_length - 1
    item = reopened[synthetic_spec.episode_length + t]
    stored = (item[TACTILE_LEFT_KEY].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    np.testing.assert_array_equal(stored, episode[TACTILE_LEFT_KEY][t])
    np.testing.assert_allclose(item["observation.state"].numpy(), episode["observation.state"][t])
    assert item["task"] == "grasp the object and lift it"


def test_synthetic_tactile_carries_a_contact_signal(synthetic_spec):
    episode = generate_episode(synthetic_spec, 0)
    ref = tactile_reference(synthetic_spec).astype(float)
    darkening = (ref - episode[TACTILE_LEFT_KEY].astype(float)).mean(axis=(1, 2, 3))
    contact = episode["contact"] > 0.5
    assert contact.any() and (~contact).any()
    # No contact: only sensor noise (zero mean); contact: the blob removes several grey levels on average.
    assert abs(darkening[~contact].mean()) < 0.5
    assert darkening[contact].mean() > 3.0
    assert np.corrcoef(darkening, episode["contact"])[0, 1] > 0.95
