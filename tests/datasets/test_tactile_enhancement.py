"""One resolver decides the tactile enhancement for the encoder and the policy: the rules, by stored calibration."""

import logging

import pytest

from lerobot_lvtg.datasets.synthetic import TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY
from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations, save_dataset_calibrations
from lerobot_lvtg.datasets.tactile_enhancement import resolve_tactile_enhancement
from lerobot_lvtg.encoder.data import make_tactile_input

KEYS = [TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY]


def _root_with(tmp_path, name, calibrations, representations=None):
    root = tmp_path / name
    (root / "meta").mkdir(parents=True)
    if calibrations:
        save_dataset_calibrations(root, calibrations, representations=representations)
    return root


def test_every_mode_against_the_stored_calibrations(synthetic_dataset, tmp_path, caplog):
    calibrations = load_dataset_calibrations(synthetic_dataset.root)
    full = resolve_tactile_enhancement(synthetic_dataset.root, KEYS, "auto")
    assert sorted(full.calibrations) == KEYS and not full.rectify and full.representation == "enhanced"
    assert full.hashes == {k: calibrations[k.rsplit(".")[-1]].content_hash() for k in KEYS}
    assert resolve_tactile_enhancement(synthetic_dataset.root, KEYS, "never").step() is None

    bare = _root_with(tmp_path, "bare", {})
    with caplog.at_level(logging.WARNING):
        as_stored = resolve_tactile_enhancement(bare, KEYS, "auto")
    assert as_stored.representation == "as_stored" and as_stored.step() is None
    assert "used as stored" in caplog.text
    with pytest.raises(ValueError, match=r"tactile_enhance=always.*tactile_left"):
        resolve_tactile_enhancement(bare, KEYS, "always")

    # Half-enhanced inputs are refused under "auto", naming the key without a calibration.
    half = _root_with(tmp_path, "half", {"tactile_left": calibrations["tactile_left"]})
    with pytest.raises(ValueError, match=r"tactile_right.*observation.images.tactile_left'\] are enhanced"):
        resolve_tactile_enhancement(half, KEYS, "auto")

    with pytest.raises(ValueError, match=r"`tactile_enhance` must be one of \['auto', 'always', 'never'\]"):
        resolve_tactile_enhancement(synthetic_dataset.root, KEYS, "enhance")


def test_already_enhanced_keys_are_skipped_and_raw_ones_rectified(synthetic_dataset, tmp_path):
    calibrations = load_dataset_calibrations(synthetic_dataset.root)
    partly = _root_with(
        tmp_path, "partly", calibrations, {"tactile_left": "enhanced", "tactile_right": "raw"}
    )
    resolved = resolve_tactile_enhancement(partly, KEYS, "always")
    assert resolved.already_enhanced == [TACTILE_LEFT_KEY]
    assert list(resolved.calibrations) == [TACTILE_RIGHT_KEY] and resolved.rectify
    roi_w, roi_h = calibrations["tactile_right"].roi_size
    assert resolved.output_shapes() == {TACTILE_RIGHT_KEY: [3, roi_h, roi_w]}
    assert set(resolved.step().calibrations) == {TACTILE_RIGHT_KEY}


def test_the_encoder_input_follows_the_resolver(synthetic_dataset, tmp_path):
    """`lvtg-pretrain` and `act_lvtg` read the same option values and reach the same decision."""
    enhanced = make_tactile_input(synthetic_dataset.root, KEYS, "auto")
    assert enhanced.representation == "enhanced" and enhanced.transform is not None
    bare = _root_with(tmp_path, "bare", {})
    assert make_tactile_input(bare, KEYS, "auto").representation == "as_stored"
    with pytest.raises(ValueError, match="tactile_left"):
        make_tactile_input(bare, KEYS, "always")
