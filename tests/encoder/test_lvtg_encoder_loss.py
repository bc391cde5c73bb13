"""The contrastive loss against a direct evaluation of the paper's equation, and the learned temperature."""

import math

import pytest
import torch
import torch.nn.functional as F

from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig
from lerobot_lvtg.encoder.loss import ClipLoss
from lerobot_lvtg.encoder.modeling_lvtg_encoder import LVTGEncoder


def paper_loss(v: torch.Tensor, t: torch.Tensor, tau: float) -> float:
    """L_con of the paper written out term by term with Python floats (no matrix code shared with ClipLoss)."""
    v, t = v.tolist(), t.tolist()
    b = len(v)

    def dot(a, c):
        return sum(x * y for x, y in zip(a, c, strict=True))

    total = 0.0
    for i in range(b):
        num = math.exp(dot(v[i], t[i]) / tau)
        total += math.log(num / sum(math.exp(dot(v[i], t[k]) / tau) for k in range(b)))
        total += math.log(
            math.exp(dot(t[i], v[i]) / tau) / sum(math.exp(dot(t[i], v[k]) / tau) for k in range(b))
        )
    return -total / (2 * b)


def test_clip_loss_equals_paper_equation():
    gen = torch.Generator().manual_seed(0)
    v = F.normalize(torch.randn(5, 8, generator=gen, dtype=torch.float64), dim=1)
    t = F.normalize(torch.randn(5, 8, generator=gen, dtype=torch.float64), dim=1)
    for tau in (0.07, 0.5):
        loss, parts = ClipLoss()(v, t, torch.tensor(1 / tau, dtype=torch.float64))
        assert loss.item() == pytest.approx(paper_loss(v, t, tau), rel=1e-12)
        assert loss.item() == pytest.approx((parts["loss_v2t"] + parts["loss_t2v"]).item() / 2, rel=1e-12)
    # Perfectly aligned pairs with orthogonal negatives at a tiny tau: loss -> 0.
    eye = torch.eye(4, dtype=torch.float64)
    assert ClipLoss()(eye, eye, torch.tensor(100.0, dtype=torch.float64))[0].item() < 1e-40


def _tiny_batch(batch: int = 4, seed: int = 0) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return {
        "observation.images.front": torch.rand(batch, 3, 16, 16, generator=gen),
        "observation.images.tactile_left": torch.rand(batch, 3, 16, 16, generator=gen),
        "observation.images.tactile_right": torch.rand(batch, 3, 16, 16, generator=gen),
        "observation.state": torch.randn(batch, 7, generator=gen),
    }


def test_model_loss_is_paper_loss_of_its_embeddings_and_tau_is_learned():
    torch.manual_seed(0)
    model = LVTGEncoder(LVTGEncoderConfig(embed_dim=16)).double()
    batch = {k: x.double() for k, x in _tiny_batch().items()}
    loss, info = model(batch)
    v = model.encode_visual(batch["observation.images.front"])
    t = model.encode_tactile(batch, batch["observation.state"])
    assert loss.item() == pytest.approx(paper_loss(v, t, math.exp(-model.logit_scale.item())), rel=1e-10)
    assert info["temperature"] == pytest.approx(0.07, rel=1e-6)  # CLIP's initialisation
    loss.backward()
    assert model.logit_scale.grad is not None and model.logit_scale.grad.abs().item() > 0


def test_temperature_stays_within_its_clamp():
    torch.manual_seed(0)
    cfg = LVTGEncoderConfig(embed_dim=16)
    model = LVTGEncoder(cfg)
    opt = torch.optim.SGD([model.logit_scale], lr=1e4)  # huge steps: would leave the range at once
    seen = []
    for seed in range(3):
        loss, _ = model(_tiny_batch(seed=seed))
        opt.zero_grad()
        loss.backward()
        opt.step()
        model.clamp_logit_scale_()
        seen.append(model.logit_scale.item())
        # float32 parameter: the bound itself is representable only to ~1e-7.
        assert cfg.min_logit_scale - 1e-6 <= model.logit_scale.item() <= cfg.max_logit_scale + 1e-6
    assert any(s in (cfg.min_logit_scale, pytest.approx(cfg.max_logit_scale)) for s in seen)
    assert 1 / 100 - 1e-6 <= model.temperature <= 1.0 + 1e-6
