"""The `lvtg_tactile_enhance` step: torch == NumPy within 1 grey level, and a real pipeline round trip."""

import json

import cv2
import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor.converters import batch_to_transition, transition_to_batch
from lerobot.processor.pipeline import PolicyProcessorPipeline, ProcessorStepRegistry
from safetensors.torch import load_file
from tactile_helpers import fisheye_calibration, smooth_gel

import lerobot_lvtg  # noqa: F401  (registers the step)
from lerobot_lvtg.tactile.calibration import CalibrationError, TactileCalibration
from lerobot_lvtg.tactile.enhance import TactileEnhancer
from lerobot_lvtg.tactile.processor_tactile import TactileEnhanceStep, _fixed_point_taps
from lerobot_lvtg.tactile.rectify import TactileRectifier

KEY_L, KEY_R = "observation.images.tactile_left", "observation.images.tactile_right"


def _pressed_frames(reference: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """n frames (n, H, W, 3) uint8: the reference with random dark and bright discs plus noise."""
    rng = np.random.default_rng(seed)
    h, w, _ = reference.shape
    yy, xx = np.mgrid[0:h, 0:w]
    frames = []
    for _ in range(n):
        f = reference.astype(np.float64) + rng.normal(0, 2, reference.shape)
        for sign in (-1, 1):
            cy, cx, r = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(3, 10)
            f += sign * rng.uniform(5, 40) * ((yy - cy) ** 2 + (xx - cx) ** 2 < r**2)[..., None]
        frames.append(np.clip(np.rint(f), 0, 255).astype(np.uint8))
    return np.stack(frames)


def _to_tensor(frames: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255


def _to_uint8(t: torch.Tensor) -> np.ndarray:
    return (t.permute(0, 2, 3, 1) * 255).round().to(torch.uint8).numpy()


@pytest.fixture
def two_fingers():
    left = TactileCalibration.identity((64, 48), smooth_gel(48, 64, 1), alpha=0.8)
    right = TactileCalibration.identity((64, 48), smooth_gel(48, 64, 2), alpha=0.5, gain=2.0)
    return {KEY_L: left, KEY_R: right}


def test_step_is_registered():
    assert ProcessorStepRegistry.get("lvtg_tactile_enhance") is TactileEnhanceStep


def test_torch_matches_numpy_within_one_grey_level(two_fingers):
    step = TactileEnhanceStep.from_calibrations(two_fingers)
    obs = {}
    expected = {}
    for i, (key, cal) in enumerate(two_fingers.items()):
        frames = _pressed_frames(cal.reference, 4, seed=i)
        obs[key] = _to_tensor(frames)
        enhancer = TactileEnhancer(cal.reference, cal.alpha, cal.gain)
        expected[key] = np.stack([enhancer(f) for f in frames])
    obs["observation.state"] = torch.zeros(4, 7)
    out = step.observation(dict(obs))
    for key in two_fingers:
        assert out[key].shape == (4, 3, 48, 64) and out[key].dtype == torch.float32
        got = _to_uint8(out[key])
        diff = np.abs(got.astype(int) - expected[key].astype(int))
        assert diff.max() <= 1, key
        assert (out[key] * 255 - torch.from_numpy(got).permute(0, 3, 1, 2)).abs().max() < 1e-3  # on the grid
        assert got[..., 0].max() > 50  # the presses do show up
    assert torch.equal(out["observation.state"], obs["observation.state"])


def test_fixed_point_remap_is_bit_exact_with_opencv():
    """Every one of OpenCV's 32 x 32 sub-pixel cells, plus taps that fall off the frame edges."""
    rng = np.random.default_rng(0)
    raw = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    fy, fx = np.meshgrid(np.arange(32), np.arange(32), indexing="ij")
    map_x = (rng.integers(-1, 50, fx.shape) + fx / 32).astype(np.float32)
    map_y = (rng.integers(-1, 40, fy.shape) + fy / 32).astype(np.float32)
    fixed_xy, fixed_frac = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)
    expected = cv2.remap(raw, fixed_xy, fixed_frac, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    taps = _fixed_point_taps(torch.from_numpy(np.stack([map_x, map_y], axis=-1)), 50, 40)
    grey = torch.from_numpy(raw).permute(2, 0, 1)[None].float()
    got = TactileEnhanceStep.remap_fixed_point(grey, taps, [32, 32])
    np.testing.assert_array_equal(got[0].permute(1, 2, 0).numpy(), expected)


def test_rectify_path_matches_opencv():
    cal = fisheye_calibration(reference=smooth_gel(40, 64, 4))
    step = TactileEnhanceStep.from_calibrations({KEY_L: cal}, rectify=True)
    rng = np.random.default_rng(0)
    raws = np.stack([smooth_gel(120, 160, seed=s) for s in range(3)])
    raws = np.clip(raws + rng.normal(0, 3, raws.shape), 0, 255).astype(np.uint8)
    rectifier = TactileRectifier(cal)
    enhancer = TactileEnhancer(cal.reference, cal.alpha, cal.gain)
    expected = np.stack([enhancer(rectifier(r)) for r in raws])
    out = step.observation({KEY_L: _to_tensor(raws)})[KEY_L]
    assert out.shape == (3, 3, 40, 64)
    diff = np.abs(_to_uint8(out).astype(int) - expected.astype(int))
    assert diff.max() <= 1 and (diff > 0).mean() < 0.01


def test_transform_features_reports_rectified_shape():
    cal = fisheye_calibration(reference=smooth_gel(40, 64, 4))
    features = {
        PipelineFeatureType.OBSERVATION: {
            KEY_L: PolicyFeature(type=FeatureType.VISUAL, shape=(3, 120, 160)),
            "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(7,)),
        },
        PipelineFeatureType.ACTION: {"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))},
    }
    out = TactileEnhanceStep.from_calibrations({KEY_L: cal}, rectify=True).transform_features(features)
    assert out[PipelineFeatureType.OBSERVATION][KEY_L] == PolicyFeature(
        type=FeatureType.VISUAL, shape=(3, 40, 64)
    )
    assert out[PipelineFeatureType.OBSERVATION]["observation.state"].shape == (7,)
    assert out[PipelineFeatureType.ACTION] == features[PipelineFeatureType.ACTION]


def test_pipeline_save_load_round_trip(tmp_path, two_fingers):
    pipeline = PolicyProcessorPipeline(
        steps=[TactileEnhanceStep.from_calibrations(two_fingers)],
        name="policy_preprocessor",
        to_transition=batch_to_transition,
        to_output=transition_to_batch,
    )
    batch = {key: _to_tensor(_pressed_frames(cal.reference, 2, seed=7)) for key, cal in two_fingers.items()}
    batch["observation.state"] = torch.randn(2, 7)
    batch["action"] = torch.randn(2, 7)
    before = pipeline(dict(batch))
    pipeline.save_pretrained(tmp_path)

    config = json.loads((tmp_path / "policy_preprocessor.json").read_text())
    entry = config["steps"][0]
    assert entry["registry_name"] == "lvtg_tactile_enhance"
    assert entry["config"]["calibrations"][KEY_L]["alpha"] == 0.8
    state = load_file(tmp_path / entry["state_file"])  # safetensors, not pickle
    assert torch.equal(state[f"{KEY_L}.reference"], torch.from_numpy(two_fingers[KEY_L].reference))

    reloaded = PolicyProcessorPipeline.from_pretrained(
        tmp_path,
        config_filename="policy_preprocessor.json",
        to_transition=batch_to_transition,
        to_output=transition_to_batch,
    )
    after = reloaded(dict(batch))
    for key in two_fingers:
        assert torch.equal(before[key], after[key])
    assert torch.equal(after["action"], batch["action"])


def test_step_without_state_or_with_wrong_input_fails_loudly(two_fingers):
    step = TactileEnhanceStep.from_calibrations(two_fingers)
    bare = TactileEnhanceStep(**step.get_config())
    with pytest.raises(CalibrationError, match="no reference"):
        bare.observation({KEY_L: torch.zeros(1, 3, 48, 64), KEY_R: torch.zeros(1, 3, 48, 64)})
    with pytest.raises(CalibrationError, match="roi_size"):
        step.observation({KEY_L: torch.zeros(1, 3, 96, 128), KEY_R: torch.zeros(1, 3, 48, 64)})
    with pytest.raises(KeyError, match="tactile_right"):
        step.observation({KEY_L: torch.zeros(1, 3, 48, 64)})
    with pytest.raises(CalibrationError, match="state has keys"):
        bare.load_state_dict({})
    with pytest.raises(CalibrationError, match="missing"):
        TactileEnhanceStep(calibrations={KEY_L: {"alpha": 0.8}})
    bad = step.state_dict()
    bad[f"{KEY_L}.reference"] = bad[f"{KEY_L}.reference"][:10]
    with pytest.raises(CalibrationError, match="reference"):
        bare.load_state_dict(bad)


def test_unbatched_and_uint8_inputs(two_fingers):
    step = TactileEnhanceStep.from_calibrations(two_fingers)
    frames = _pressed_frames(two_fingers[KEY_L].reference, 1)
    batched = step.enhance_tensor(KEY_L, _to_tensor(frames))
    single = step.enhance_tensor(KEY_L, _to_tensor(frames)[0])
    as_uint8 = step.enhance_tensor(KEY_L, torch.from_numpy(frames).permute(0, 3, 1, 2))
    assert torch.equal(batched[0], single)
    assert torch.equal(batched, as_uint8)


def test_a_history_of_frames_is_enhanced_frame_by_frame(two_fingers):
    """(B, T, 3, H, W), what a policy reading the previous frame gets from LeRobot's dataset."""
    step = TactileEnhanceStep.from_calibrations(two_fingers)
    frames = _to_tensor(_pressed_frames(two_fingers[KEY_L].reference, 6, seed=3))  # (6, 3, H, W)
    history = step.enhance_tensor(KEY_L, frames.reshape(3, 2, *frames.shape[1:]))
    assert history.shape == (3, 2, *frames.shape[1:])
    for b in range(3):
        for t in range(2):
            assert torch.equal(history[b, t], step.enhance_tensor(KEY_L, frames[2 * b + t]))
    with pytest.raises(ValueError, match="tactile_left must be"):
        step.enhance_tensor(KEY_L, frames[None, None])


def test_step_from_the_dataset_uses_stored_calibrations(synthetic_dataset, synthetic_spec):
    from lerobot_lvtg.datasets.synthetic import TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY, tactile_reference
    from lerobot_lvtg.datasets.tactile_enhancement import resolve_tactile_enhancement

    keys = [TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY]
    step = resolve_tactile_enhancement(synthetic_dataset.root, keys, "auto").step()
    assert set(step.calibrations) == {TACTILE_LEFT_KEY, "observation.images.tactile_right"}
    ref = tactile_reference(synthetic_spec, 0)
    out = step.enhance_tensor(TACTILE_LEFT_KEY, _to_tensor(ref[None]))
    assert out[:, :2].abs().max() == 0  # the reference against itself: no contact


def test_rectifying_step_round_trip_restores_the_maps(tmp_path):
    cal = fisheye_calibration(reference=smooth_gel(40, 64, 4))
    step = TactileEnhanceStep.from_calibrations({KEY_L: cal}, rectify=True)
    pipeline = PolicyProcessorPipeline(
        steps=[step], name="pre", to_transition=batch_to_transition, to_output=transition_to_batch
    )
    pipeline.save_pretrained(tmp_path)
    reloaded = PolicyProcessorPipeline.from_pretrained(
        tmp_path, config_filename="pre.json", to_transition=batch_to_transition, to_output=transition_to_batch
    )
    restored = reloaded.steps[0]
    assert restored.rectify and torch.equal(
        restored.state_dict()[f"{KEY_L}.map"], step.state_dict()[f"{KEY_L}.map"]
    )
    raw = _to_tensor(np.stack([smooth_gel(120, 160, seed=9)]))
    assert torch.equal(pipeline({KEY_L: raw})[KEY_L], reloaded({KEY_L: raw})[KEY_L])
    assert restored.calibrations[KEY_L]["content_hash"] == cal.content_hash()
