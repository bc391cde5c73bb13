"""Config of the scripted sim expert teleoperator (``--teleop.type=lvtg_sim_expert``)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators.config import TeleoperatorConfig

CONTROLLERS = ("expert", "blind")


@TeleoperatorConfig.register_subclass("lvtg_sim_expert")
@dataclass
class LVTGSimExpertConfig(TeleoperatorConfig):
    """The scripted controller of the `lvtg_sim` robot with the same `id` (they share one sim instance).

    Args:
        controller: "expert" (reads touch) or "blind" (the fixed-squeeze / fixed-depth baseline).
        blind_value: The blind baseline's squeeze or pressing depth (m); None = the middle of its grid.
        seed: Seed of the expert's own randomness (its force targets).
    """

    controller: str = "expert"
    blind_value: float | None = None
    seed: int = 0

    def __post_init__(self):
        if self.controller not in CONTROLLERS:
            raise ValueError(f"`controller` must be one of {list(CONTROLLERS)}, got {self.controller!r}")
