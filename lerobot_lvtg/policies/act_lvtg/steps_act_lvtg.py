"""Light processor steps of `act_lvtg`, registered on `import lerobot_lvtg` so that checkpoints load.

Kept apart from `processor_act_lvtg.py` (which LeRobot's factory imports lazily) because a saved pipeline
names its steps by registry name, and the registry fills only on import.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor.pipeline import ObservationProcessorStep, ProcessorStepRegistry
from lerobot.utils.constants import OBS_PREFIX

# Where `KeepRawInputsStep` leaves un-normalised aliases of the LVTG encoder's inputs: the encoder owns its
# input normalisation, while ACT's backbone and state projection need the normalised ones.
RAW_INPUT_PREFIX = f"{OBS_PREFIX}lvtg_raw."


def raw_input_key(key: str) -> str:
    """Key of the un-normalised alias of `key` (`observation.state` -> `observation.lvtg_raw.state`)."""
    return RAW_INPUT_PREFIX + key.removeprefix(OBS_PREFIX)


@ProcessorStepRegistry.register("lvtg_keep_raw_inputs")
@dataclass
class KeepRawInputsStep(ObservationProcessorStep):
    """Keep an un-normalised alias of some observation keys under `observation.lvtg_raw.*`.

    The alias shares the tensor (no copy); the normaliser later replaces the original key by a new tensor.

    Args:
        keys: Observation keys to keep, e.g. ["observation.images.front", "observation.state"].
    """

    keys: list[str] = field(default_factory=list)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        out = dict(observation)
        for key in self.keys:
            if key not in observation:
                raise KeyError(f"lvtg_keep_raw_inputs: observation key {key!r} is missing.")
            out[raw_input_key(key)] = observation[key]
        return out

    def get_config(self) -> dict[str, Any]:
        return {"keys": list(self.keys)}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        obs = dict(features.get(PipelineFeatureType.OBSERVATION, {}))
        for key in self.keys:
            if key in obs:
                obs[raw_input_key(key)] = obs[key]
        return {**features, PipelineFeatureType.OBSERVATION: obs}
