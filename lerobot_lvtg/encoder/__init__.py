"""The LVTG contrastive visuo-tactile encoder: config, model, loss, training and evaluation.

Only the config is imported eagerly (cheap); `LVTGEncoder` and the rest load on first access.
"""

from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig

_LAZY = {
    "LVTGEncoder": "lerobot_lvtg.encoder.modeling_lvtg_encoder",
    "ClipLoss": "lerobot_lvtg.encoder.loss",
    "LVTGPretrainConfig": "lerobot_lvtg.encoder.training",
    "pretrain": "lerobot_lvtg.encoder.training",
    "evaluate_encoder": "lerobot_lvtg.encoder.evaluation",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'lerobot_lvtg.encoder' has no attribute {name!r}")


__all__ = ["LVTGEncoderConfig", *_LAZY]
