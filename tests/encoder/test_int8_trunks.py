"""int8 copies of the encoder's ResNet trunks and the activation ranges they are quantised with."""

import copy

import pytest
import torch
import torchvision

from lerobot_lvtg.encoder import int8_trunks
from lerobot_lvtg.encoder.int8_trunks import ActivationRanges, Int8Trunk
from lerobot_lvtg.encoder.modeling_lvtg_encoder import ResNetTrunk, fold_batch_norms_


def _trunk(seed: int = 0, arch: str = "resnet18") -> ResNetTrunk:
    torch.manual_seed(seed)
    trunk = ResNetTrunk(getattr(torchvision.models, arch)())
    # Non-trivial batch-norm statistics, so that folding them changes the convolutions.
    for module in trunk.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.2, 0.2)
            module.running_var.uniform_(0.5, 2.0)
    return trunk.eval()


def _images(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 3, 48, 64, generator=g)


@pytest.fixture(scope="module")
def calibrated():
    trunk = _trunk()
    ranges = ActivationRanges(trunk)
    observing = ranges.observing_trunk(trunk)
    for seed in range(3):
        observing(_images(4, seed))
    return trunk, ranges


def test_observing_trunk_computes_the_trunk_and_records_the_extremes_of_what_it_saw(calibrated):
    trunk, _ = calibrated
    ranges = ActivationRanges(trunk)
    assert not ranges.calibrated and torch.isinf(ranges.ranges).all()
    observing = ranges.observing_trunk(trunk)
    batches = [_images(2, 10), _images(3, 11) * 2.0]
    for x in batches:
        with torch.no_grad():
            torch.testing.assert_close(observing(x), trunk(x), atol=1e-4, rtol=1e-4)
    assert ranges.calibrated
    # Independent expectations: the first quantised activation is the input itself and the last the
    # layer-4 feature map, so their rows hold the extremes over both batches.
    inputs = torch.cat([x.flatten() for x in batches])
    with torch.no_grad():
        maps = torch.cat([trunk.feature_map(x).flatten() for x in batches])
    torch.testing.assert_close(ranges.ranges[0], torch.stack([inputs.min(), inputs.max()]))
    torch.testing.assert_close(ranges.ranges[-1], torch.stack([maps.min(), maps.max()]), atol=1e-4, rtol=1e-4)
    # The trunk itself is left as it was: batch norms in place, nothing folded into it.
    assert isinstance(trunk.bn1, torch.nn.BatchNorm2d)


def test_int8_trunk_stays_close_to_float_on_the_inputs_it_was_calibrated_for(calibrated):
    trunk, ranges = calibrated
    quantised = ranges.int8_trunk(trunk)
    x = _images(4, 99)
    with torch.no_grad():
        expected, got = trunk(x), quantised(x)
        expected_map, got_map = trunk.feature_map(x), quantised.feature_map(x)
    assert isinstance(quantised, Int8Trunk) and got.dtype == torch.float32
    assert got.shape == expected.shape and got_map.shape == expected_map.shape
    assert not torch.equal(got, expected)  # a different function...
    relative = (got - expected).norm(dim=1) / expected.norm(dim=1)
    assert relative.max() < 0.1  # ...within a few per cent of the features
    cosine = torch.nn.functional.cosine_similarity(got, expected)
    assert cosine.min() > 0.99


def test_int8_outputs_lie_on_the_grid_of_the_recorded_output_range(calibrated):
    """The int8 copy quantises with these ranges, not with ranges of its own: its feature map takes only
    values of the uint8 grid spanned by the last row (the range is widened to include 0, as PyTorch does)."""
    trunk, ranges = calibrated
    low, high = ranges.ranges[-1].tolist()
    levels = 127 if int8_trunks._reduce_range() else 255
    scale = (max(high, 0.0) - min(low, 0.0)) / levels
    with torch.no_grad():
        out = ranges.int8_trunk(trunk).feature_map(_images(2, 5))
    steps = out / scale
    torch.testing.assert_close(steps, steps.round(), atol=1e-3, rtol=0.0)
    assert steps.max() <= levels + 1e-3 and out.min() >= 0.0


def test_quantising_refuses_ranges_that_are_missing_or_from_another_architecture(calibrated):
    trunk, ranges = calibrated
    with pytest.raises(ValueError, match="not observed any input"):
        ActivationRanges(trunk).int8_trunk(trunk)
    other = _trunk(arch="resnet34")
    foreign = copy.deepcopy(ranges)
    with pytest.raises(ValueError, match=r"quantised activations but `ranges` holds 30"):
        foreign.int8_trunk(other)


def test_ranges_are_the_only_state_and_survive_a_state_dict_round_trip(calibrated):
    trunk, ranges = calibrated
    assert list(ranges.state_dict()) == ["ranges"]
    restored = ActivationRanges(_trunk(seed=1))
    restored.load_state_dict(ranges.state_dict())
    x = _images(2, 7)
    with torch.no_grad():
        torch.testing.assert_close(restored.int8_trunk(trunk)(x), ranges.int8_trunk(trunk)(x))


def test_a_folded_trunk_gives_the_same_ranges_as_the_unfolded_one(calibrated):
    trunk, ranges = calibrated
    folded = fold_batch_norms_(copy.deepcopy(trunk))
    again = ActivationRanges(folded)
    observing = again.observing_trunk(folded)
    for seed in range(3):
        observing(_images(4, seed))
    torch.testing.assert_close(again.ranges, ranges.ranges, atol=1e-4, rtol=1e-4)
