"""Config of the scripted sim teleoperator (``--teleop.type=lvtg_sim_scripted``): the expert or the blind baseline."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators.config import TeleoperatorConfig

CONTROLLERS = ("expert", "blind")


@TeleoperatorConfig.register_subclass("lvtg_sim_scripted")
@dataclass
class LVTGSimScriptedConfig(TeleoperatorConfig):
    """The scripted controller of the `lvtg_sim` robot with the same `id` (they share one sim instance).

    Args:
        controller: "expert" (reads touch) or "blind" (the fixed-squeeze / fixed-depth baseline).
        blind_value: The blind baseline's squeeze or pressing depth (m); None = the middle of its grid.

    The controller's own randomness (the expert's force targets) is seeded by the robot's episode seed, so a
    recorded episode is the one `lvtg-sim-generate` writes for that seed.
    """

    controller: str = "expert"
    blind_value: float | None = None

    def __post_init__(self):
        if self.controller not in CONTROLLERS:
            raise ValueError(f"`controller` must be one of {list(CONTROLLERS)}, got {self.controller!r}")
