"""Contact enhancement: a press lights up the dark channel, a brightening the bright one; alpha recovery."""

import numpy as np
import pytest

from lerobot_lvtg.tactile.enhance import TactileEnhancer, attenuation_mask, enhance, grey_levels
from lerobot_lvtg.tactile.reference import average_frames, fit_alpha, row_flatness

H, W = 48, 64


def _lit_gel(alpha: float, level: float = 50.0, seed: int = 0) -> np.ndarray:
    """A gel lit from the bottom: grey level * exp(alpha * y / H), with a faint texture."""
    y = np.arange(H)[:, None, None]
    x = np.arange(W)[None, :, None]
    # Pigment texture: varies across each row (mean ~1 per row), and a per-channel tint.
    texture = 1.0 + 0.2 * np.sin(0.7 * x + seed) * np.cos(0.3 * y) + np.array([0.0, -0.05, 0.05])
    return np.clip(level * np.exp(alpha * y / H) * texture, 0, 255).astype(np.uint8)


def _disc(cy=24, cx=30, r=8):
    yy, xx = np.mgrid[0:H, 0:W]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r**2


def test_attenuation_mask_formula():
    mask = attenuation_mask(H, 0.8)
    assert mask.shape == (H, 1)
    np.testing.assert_allclose(mask[:, 0], np.exp(-0.8 * np.arange(H) / H), rtol=1e-6)


def test_press_lights_dark_channel_inside_disc_only():
    ref = _lit_gel(0.8)
    cur = ref.astype(np.float64)
    disc = _disc()
    cur[disc] -= 15.0  # a press darkens the gel by 15 grey levels
    out = enhance(np.clip(cur, 0, 255).astype(np.uint8), ref, alpha=0.8, gain=3.0)
    assert out.dtype == np.uint8 and out.shape == (H, W, 3)
    w = attenuation_mask(H, 0.8)[:, 0]
    expected_dark = np.rint(3.0 * 15.0 * np.broadcast_to(w[:, None], (H, W)))
    assert np.abs(out[..., 0][disc].astype(float) - expected_dark[disc]).max() <= 1
    assert out[..., 0][~disc].max() == 0
    assert out[..., 1].max() == 0  # nothing got brighter


def test_brightening_lights_bright_channel_only():
    ref = _lit_gel(0.8)
    disc = _disc(cy=10, cx=50, r=6)
    cur = ref.astype(np.int32)
    cur[disc] += 20
    out = enhance(np.clip(cur, 0, 255).astype(np.uint8), ref, alpha=0.8, gain=3.0)
    assert out[..., 1][disc].min() >= 20  # 3 * 20 * W(y) with W >= 0.8 in the top rows
    assert out[..., 1][~disc].max() == 0
    assert out[..., 0].max() == 0


def test_third_channel_is_corrected_reference_and_flat():
    ref = _lit_gel(0.8)
    out = enhance(ref, ref, alpha=0.8, gain=3.0)
    expected = np.rint(grey_levels(ref) * attenuation_mask(H, 0.8))
    assert np.abs(out[..., 2].astype(float) - expected).max() <= 1
    assert out[..., 0].max() == 0 and out[..., 1].max() == 0
    assert row_flatness(ref, 0.8) < 0.5 * row_flatness(ref, 0.0)
    fitted = fit_alpha(ref)
    assert row_flatness(ref, fitted) < min(row_flatness(ref, fitted - 0.3), row_flatness(ref, fitted + 0.3))


def test_no_uint8_wraparound_and_gain_saturates():
    ref = np.full((H, W, 3), 10, np.uint8)
    cur = np.full((H, W, 3), 200, np.uint8)
    out = enhance(cur, ref, alpha=0.0, gain=3.0)
    assert out[..., 0].max() == 0  # uint8 10 - 200 would wrap to 66
    assert out[..., 1].min() == 255  # 3 * 190 saturates at 255


@pytest.mark.parametrize("alpha", [0.0, 0.8, -0.4])
def test_enhancer_matches_definition(alpha):
    ref = _lit_gel(0.5, seed=1)
    rng = np.random.default_rng(0)
    frames = [
        np.clip(ref.astype(int) + rng.integers(-30, 30, ref.shape), 0, 255).astype(np.uint8) for _ in range(3)
    ]
    enhancer = TactileEnhancer(ref, alpha=alpha, gain=3.0)
    for frame in frames:
        diff = np.abs(enhancer(frame).astype(int) - enhance(frame, ref, alpha, 3.0).astype(int))
        assert diff.max() <= 1 and (diff > 0).mean() < 0.01


def test_shape_errors_name_the_argument():
    ref = _lit_gel(0.8)
    with pytest.raises(ValueError, match="reference"):
        enhance(ref, ref[:10], 0.8, 3.0)
    with pytest.raises(ValueError, match="current"):
        TactileEnhancer(ref, 0.8, 3.0)(ref[..., :1])


@pytest.mark.parametrize("alpha", [0.4, 0.8, 1.5])
def test_alpha_is_recovered_from_a_known_gradient(alpha):
    rng = np.random.default_rng(1)
    clean = _lit_gel(alpha, level=40.0, seed=2).astype(np.float64)
    frames = [
        np.clip(np.rint(clean + rng.normal(0, 2.0, clean.shape)), 0, 255).astype(np.uint8) for _ in range(10)
    ]
    reference = average_frames(frames)
    assert fit_alpha(reference) == pytest.approx(alpha, rel=0.05)


def test_average_frames_checks_shapes():
    with pytest.raises(ValueError, match="frame 1"):
        average_frames([np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8)])
    with pytest.raises(ValueError, match="no frames"):
        average_frames([])
    with pytest.raises(ValueError, match="alpha"):
        fit_alpha(np.zeros((H, W, 3), np.uint8))
