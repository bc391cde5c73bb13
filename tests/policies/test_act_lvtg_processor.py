"""`act_lvtg` processors: tactile keys skip ImageNet normalisation, the enhancement rides in the checkpoint."""

import numpy as np
import pytest
import torch
from act_lvtg_helpers import TACTILE_KEYS, random_batch, tiny_lvtg_config
from lerobot.policies.factory import make_pre_post_processors
from lerobot.utils.constants import ACTION, IMAGENET_STATS, OBS_STATE

from lerobot_lvtg.datasets.synthetic import FRONT_KEY, TACTILE_LEFT_KEY
from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations
from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig
from lerobot_lvtg.policies.act_lvtg.processor_act_lvtg import make_act_lvtg_pre_post_processors
from lerobot_lvtg.policies.act_lvtg.steps_act_lvtg import raw_input_key
from lerobot_lvtg.tactile.enhance import enhance


def _imagenet_stats(dataset):
    """The dataset's stats after LeRobot's `use_imagenet_stats=True` (`lerobot.datasets.factory.make_dataset`)."""
    stats = {k: dict(v) for k, v in dataset.meta.stats.items()}
    for key in dataset.meta.camera_keys:
        for name, value in IMAGENET_STATS.items():
            stats[key][name] = torch.tensor(value, dtype=torch.float32)
    return stats


def _observation(batch):
    return {k: v for k, v in batch.items() if k != ACTION and k != "action_is_pad"}


def test_raw_mode_enhances_and_never_imagenet_normalises_touch(synthetic_dataset):
    cfg = tiny_lvtg_config(tactile_mode="raw")
    cfg._runtime_dataset_meta = synthetic_dataset.meta  # what make_policy leaves on the config
    stats = _imagenet_stats(synthetic_dataset)
    pre, _ = make_act_lvtg_pre_post_processors(cfg, dataset_stats=stats)
    names = [type(step).__name__ for step in pre.steps]
    assert names.index("TactileEnhanceStep") < names.index("NormalizerProcessorStep")
    item = synthetic_dataset[45]
    obs = {k: v for k, v in item.items() if k.startswith("observation.")}
    out = pre(obs)
    # Independent expectation: TACTILE's NumPy enhancement of the uint8 frame with the dataset's calibration.
    calibration = load_dataset_calibrations(synthetic_dataset.root)["tactile_left"]
    frame = (obs[TACTILE_LEFT_KEY].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    expected = enhance(frame, calibration.reference, calibration.alpha, calibration.gain) / 255.0
    got = out[TACTILE_LEFT_KEY][0].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(got, expected, atol=1.0 / 255 + 1e-6)
    # The RGB camera and the state are normalised as ACT would (ImageNet / dataset stats).
    mean, std = stats[FRONT_KEY]["mean"], stats[FRONT_KEY]["std"]
    torch.testing.assert_close(out[FRONT_KEY][0], (obs[FRONT_KEY] - mean) / (std + 1e-8))
    s_mean, s_std = torch.as_tensor(stats[OBS_STATE]["mean"]), torch.as_tensor(stats[OBS_STATE]["std"])
    torch.testing.assert_close(out[OBS_STATE][0], ((obs[OBS_STATE] - s_mean) / (s_std + 1e-8)).float())


def test_saved_pipeline_reapplies_the_enhancement(synthetic_dataset, tmp_path):
    cfg = tiny_lvtg_config(tactile_mode="raw", tactile_calibration_root=str(synthetic_dataset.root))
    pre, post = make_act_lvtg_pre_post_processors(cfg, dataset_stats=_imagenet_stats(synthetic_dataset))
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    # LeRobot's own loader, with no dataset around: the calibration comes from the step's safetensors.
    loaded_pre, loaded_post = make_pre_post_processors(cfg, pretrained_path=str(tmp_path))
    obs = _observation(random_batch(batch_size=2))
    expected, got = pre(dict(obs)), loaded_pre(dict(obs))
    for key in TACTILE_KEYS + [FRONT_KEY, OBS_STATE]:
        torch.testing.assert_close(got[key], expected[key])
    action = torch.randn(2, 7)
    torch.testing.assert_close(loaded_post(action), post(action))


def test_enhancement_can_be_required_or_disabled(synthetic_dataset, tmp_path):
    never = tiny_lvtg_config(tactile_mode="raw", tactile_enhance="never")
    never._runtime_dataset_meta = synthetic_dataset.meta
    pre, _ = make_act_lvtg_pre_post_processors(never, dataset_stats=_imagenet_stats(synthetic_dataset))
    assert "TactileEnhanceStep" not in [type(s).__name__ for s in pre.steps]
    obs = _observation(random_batch(batch_size=1))
    torch.testing.assert_close(pre(dict(obs))[TACTILE_LEFT_KEY], obs[TACTILE_LEFT_KEY])  # identity
    (tmp_path / "meta").mkdir()
    always = tiny_lvtg_config(
        tactile_mode="raw", tactile_enhance="always", tactile_calibration_root=str(tmp_path)
    )
    with pytest.raises(ValueError, match="observation.images.tactile_left"):
        make_act_lvtg_pre_post_processors(always)


def test_pretrained_mode_keeps_raw_inputs_for_the_encoder(synthetic_dataset):
    enc = LVTGEncoderConfig(
        visual_key=FRONT_KEY, tactile_keys=TACTILE_KEYS, tactile_representation="as_stored"
    )
    cfg = tiny_lvtg_config(tactile_mode="pretrained", tactile_encoder_config=enc.to_dict())
    cfg._runtime_dataset_meta = synthetic_dataset.meta
    stats = _imagenet_stats(synthetic_dataset)
    pre, _ = make_act_lvtg_pre_post_processors(cfg, dataset_stats=stats)
    # The encoder was trained on frames as stored: no enhancement even though the dataset is calibrated.
    assert "TactileEnhanceStep" not in [type(s).__name__ for s in pre.steps]
    obs = _observation(random_batch(batch_size=2))
    out = pre(dict(obs))
    torch.testing.assert_close(out[raw_input_key(FRONT_KEY)], obs[FRONT_KEY])
    torch.testing.assert_close(out[raw_input_key(OBS_STATE)], obs[OBS_STATE])
    assert not torch.allclose(out[FRONT_KEY], obs[FRONT_KEY])  # ACT's copy is normalised


def test_pretrained_mode_requires_the_encoders_calibration(tmp_path):
    enc = LVTGEncoderConfig(
        visual_key=FRONT_KEY, tactile_keys=TACTILE_KEYS, tactile_representation="enhanced"
    )
    (tmp_path / "meta").mkdir()
    cfg = tiny_lvtg_config(
        tactile_mode="pretrained",
        tactile_encoder_config=enc.to_dict(),
        tactile_calibration_root=str(tmp_path),
    )
    with pytest.raises(ValueError, match="trained on enhanced frames"):
        make_act_lvtg_pre_post_processors(cfg)


def test_stored_representation_decides_the_enhancement(synthetic_dataset, tmp_path):
    from lerobot_lvtg.datasets.convert import convert_dataset
    from lerobot_lvtg.datasets.tactile_calibration import save_dataset_calibrations
    from lerobot_lvtg.policies.act_lvtg.processor_act_lvtg import make_tactile_enhance_step

    # Frames that lvtg-convert-dataset already enhanced are never enhanced a second time.
    enhanced_root = convert_dataset(synthetic_dataset.root, tmp_path / "enhanced", show_progress=False)
    cfg = tiny_lvtg_config(tactile_mode="raw", tactile_calibration_root=str(enhanced_root))
    assert make_tactile_enhance_step(cfg) is None

    # Frames stored raw are rectified by the same step; mixed representations are refused by name.
    calibrations = load_dataset_calibrations(synthetic_dataset.root)
    raw_root, mixed_root = tmp_path / "raw", tmp_path / "mixed"
    (raw_root / "meta").mkdir(parents=True)
    (mixed_root / "meta").mkdir(parents=True)
    save_dataset_calibrations(raw_root, calibrations, representations=dict.fromkeys(calibrations, "raw"))
    cfg = tiny_lvtg_config(tactile_mode="raw", tactile_calibration_root=str(raw_root))
    assert make_tactile_enhance_step(cfg).rectify is True
    save_dataset_calibrations(
        mixed_root, calibrations, representations={"tactile_left": "raw", "tactile_right": "rectified"}
    )
    cfg = tiny_lvtg_config(tactile_mode="raw", tactile_calibration_root=str(mixed_root))
    with pytest.raises(ValueError, match="mixed representations"):
        make_tactile_enhance_step(cfg)
