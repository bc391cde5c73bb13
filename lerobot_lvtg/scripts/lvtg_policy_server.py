"""Serve `act_lvtg` to LeRobot's async robot client: LeRobot's policy server, with our plugin registered.

LeRobot's `lerobot.async_inference.policy_server` refuses every policy type outside its fixed
`SUPPORTED_POLICIES` list and never registers third-party plugins, so a policy on a GPU machine and the
arm on a laptop cannot run `act_lvtg` with it. `lvtg-policy-server` runs LeRobot's own `serve()` (same
flags, `PolicyServerConfig`, same gRPC service), with

1. the plugins registered (`register_third_party_plugins`, which imports `lerobot_lvtg`) and `act_lvtg`
   added to the types it serves, in every `tactile_mode`;
2. `LVTGPolicyServer` as the servicer: it refuses an unknown `policy_type` or a missing
   `pretrained_name_or_path` by name, and a robot whose tactile cameras do not match the checkpoint's
   training frames (size at connection, representation at the first observation) before any action;
3. `--host=127.0.0.1` by default. LeRobot's server unpickles what clients send: anyone who can reach the
   port can run code on this machine. Bind another interface only on a network you trust.

Server (GPU machine):

```shell
lvtg-policy-server --host=127.0.0.1 --port=8080 --fps=25
```

Client (the robot's machine; LeRobot's own client):

```shell
python -m lerobot.async_inference.robot_client --robot.type=lvtg_sim --server_address=127.0.0.1:8080 \\
    --policy_type=act_lvtg --pretrained_name_or_path=outputs/train/checkpoints/last/pretrained_model \\
    --policy_device=cuda --actions_per_chunk=20 --fps=25 --task="grasp the box"
```
"""

import contextlib
import pickle  # nosec - LeRobot's wire format; see the module docstring
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, fields
from typing import Any

import draccus
from lerobot.configs import FeatureType, PreTrainedConfig
from lerobot.utils.import_utils import register_third_party_plugins

from lerobot_lvtg.utils.errors import UsageError, command
from lerobot_lvtg.utils.paths import require_local_or_hub_path

try:
    import grpc
    from lerobot.async_inference import policy_server
    from lerobot.async_inference.configs import PolicyServerConfig
    from lerobot.async_inference.helpers import RemotePolicyConfig
except ImportError as e:  # grpcio and protobuf come with LeRobot's `async` extra
    raise ImportError(
        "lvtg-policy-server needs LeRobot's async inference extra (grpcio, protobuf): "
        "pip install 'lerobot_policy_lvtg[async]'"
    ) from e

import lerobot_lvtg  # noqa: F401  (registers act_lvtg and its processor steps)
from lerobot_lvtg.tactile.frame_check import TactileFrameCheckStep, TactileFrameMismatchError

POLICY_TYPE = "act_lvtg"
DEFAULT_HOST = "127.0.0.1"


@dataclass
class LVTGPolicyServerConfig(PolicyServerConfig):
    """LeRobot's `PolicyServerConfig`, bound to the loopback interface unless told otherwise."""

    host: str = field(
        default=DEFAULT_HOST,
        metadata={
            "help": "Interface to bind. Clients' pickles run code here: expose it only on a trusted network"
        },
    )


def served_policy_types() -> list[str]:
    """The types LeRobot's server accepts, plus `act_lvtg`."""
    return list(dict.fromkeys([*policy_server.SUPPORTED_POLICIES, POLICY_TYPE]))


def _image_shapes(
    lerobot_features: dict[str, dict], rename_map: dict[str, str]
) -> dict[str, tuple[int, ...]]:
    """(H, W, C) of each camera the client's robot declares, under the policy's key names."""
    return {
        rename_map.get(key, key): tuple(ft["shape"])
        for key, ft in lerobot_features.items()
        if isinstance(ft, dict) and ft.get("dtype") in ("image", "video")
    }


class LVTGPolicyServer(policy_server.PolicyServer):
    """LeRobot's `PolicyServer` that names bad policy instructions and checks tactile cameras.

    A refusal is sent to the client as a gRPC error (`FAILED_PRECONDITION` or `INVALID_ARGUMENT`) whose
    details are the message; LeRobot's client logs it and, when it comes from `SendPolicyInstructions`,
    stops before its control loop starts. Serve it within `lvtg_policy_server_patches()`, which also lets
    LeRobot's handler accept `act_lvtg`.
    """

    def __init__(self, config: PolicyServerConfig):
        super().__init__(config)
        self.refusal: str | None = None

    @property
    def policy_image_features(self):
        # LeRobot resizes each camera of an observation to the size this property gives for it
        # (`prepare_raw_observation`); `act_lvtg` keeps tactile keys out of `image_features` (they bypass
        # ACT's RGB backbone), so list every visual input. Tactile sizes were checked at connection, so
        # their resize is the identity.
        return {k: ft for k, ft in self.policy.config.input_features.items() if ft.type is FeatureType.VISUAL}

    def _check_instructions(self, specs: Any) -> None:
        """Refuse an unknown policy type or checkpoint before LeRobot tries to load it."""
        if not isinstance(specs, RemotePolicyConfig):
            raise UsageError(f"policy instructions must be a RemotePolicyConfig, got {type(specs).__name__}")
        served = served_policy_types()
        if specs.policy_type not in served:
            raise UsageError(f"`policy_type`: {specs.policy_type!r} is not served; choose one of {served}")
        path = require_local_or_hub_path(specs.pretrained_name_or_path, "pretrained_name_or_path")
        try:
            saved = PreTrainedConfig.from_pretrained(path)
        except Exception as e:  # noqa: BLE001 - no readable policy config, whatever the reason
            raise UsageError(
                f"`pretrained_name_or_path`: {path} holds no readable policy config ({e})"
            ) from e
        if saved.type != specs.policy_type:
            raise UsageError(
                f"`policy_type`: the checkpoint {path} is a {saved.type!r} policy, not {specs.policy_type!r}"
            )
        if getattr(saved, "uses_previous_action", False):
            # Chunks are predicted from observations alone here; the client merges them as it likes.
            raise UsageError(
                f"`pretrained_name_or_path`: the checkpoint {path} reads the previous command "
                "(`relative_action_anchor='previous_action'` or `previous_action_token=true`), which LeRobot's "
                "async inference does not send with an observation; run it with lerobot-rollout or "
                "lerobot-record, or train it with `relative_action_anchor=state` and no previous-action token"
            )
        if getattr(saved, "tactile_previous_frame", False):
            # Async inference sends observations as the client chooses, not every control step.
            raise UsageError(
                f"`pretrained_name_or_path`: the checkpoint {path} reads the previous control step's tactile "
                "frames (`tactile_previous_frame=true`), which LeRobot's async inference does not send every "
                "step; run it with lerobot-rollout or lerobot-record"
            )

    def _frame_check(self) -> TactileFrameCheckStep | None:
        """The checkpoint's `lvtg_tactile_frame_check` step, else a size-only check of its tactile keys."""
        for step in getattr(self.preprocessor, "steps", ()):
            if isinstance(step, TactileFrameCheckStep):
                return step
        tactile = getattr(self.policy.config, "tactile_features", None)
        if self.policy_type != POLICY_TYPE or not tactile or self.policy.config.tactile_mode == "none":
            return None
        return TactileFrameCheckStep.for_features(tactile)

    def SendPolicyInstructions(self, request, context):  # noqa: N802 - gRPC method name
        """LeRobot's handler, after checking the instructions and before accepting the robot's cameras."""
        self.refusal = None
        try:
            specs = pickle.loads(request.data)  # nosec - what LeRobot's handler unpickles next
            self._check_instructions(specs)
        except UsageError as e:
            self.logger.error(f"Refused policy instructions: {e}")
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(e))
        response = super().SendPolicyInstructions(request, context)
        check = self._frame_check() if self.policy is not None else None
        if check is not None:
            try:
                check.check_shapes(_image_shapes(self.lerobot_features or {}, specs.rename_map or {}))
            except TactileFrameMismatchError as e:
                self._refuse(str(e))
                context.abort(grpc.StatusCode.FAILED_PRECONDITION, str(e))
        return response

    def _refuse(self, reason: str) -> None:
        self.refusal = reason
        self.logger.error(f"Refusing the robot: {reason}")

    def _predict_action_chunk(self, observation_t):
        refusal = self.refusal
        if refusal is not None:
            raise TactileFrameMismatchError(refusal)
        try:
            return super()._predict_action_chunk(observation_t)
        except TactileFrameMismatchError as e:
            self._refuse(str(e))
            raise

    def GetActions(self, request, context):  # noqa: N802 - gRPC method name
        """LeRobot's handler; once the robot is refused, every call ends in that refusal.

        LeRobot's client retries at once after an error, so a refused call first waits the observation
        timeout, as an unanswered one does.
        """
        refusal = self.refusal  # read once: a new client's instructions clear it from another thread
        if refusal is None:
            response = super().GetActions(request, context)
            refusal = self.refusal
            if refusal is None:
                return response
        else:
            time.sleep(self.config.obs_queue_timeout)
        context.abort(grpc.StatusCode.FAILED_PRECONDITION, refusal)


@contextlib.contextmanager
def lvtg_policy_server_patches() -> Iterator[None]:
    """Within the block, LeRobot's `serve()` builds `LVTGPolicyServer` and accepts `act_lvtg`.

    `serve()` instantiates the `PolicyServer` name of its module, and `SendPolicyInstructions` reads that
    module's `SUPPORTED_POLICIES` on each call: swapping both names (not copying the server) keeps all of
    LeRobot's serving, loading and inference code.
    """
    saved = policy_server.PolicyServer, policy_server.SUPPORTED_POLICIES
    policy_server.PolicyServer = LVTGPolicyServer
    policy_server.SUPPORTED_POLICIES = served_policy_types()
    try:
        yield
    finally:
        policy_server.PolicyServer, policy_server.SUPPORTED_POLICIES = saved


@draccus.wrap()
def lvtg_policy_server(cfg: LVTGPolicyServerConfig) -> None:
    """Run LeRobot's `serve()` with `LVTGPolicyServer` until the process is stopped."""
    # `serve()` (draccus.wrap) takes only its own config type as an argument; it re-parses the CLI otherwise.
    lerobot_cfg = PolicyServerConfig(
        **{f.name: getattr(cfg, f.name) for f in fields(PolicyServerConfig) if f.init}
    )
    with lvtg_policy_server_patches():
        policy_server.serve(lerobot_cfg)


@command("lvtg-policy-server")
def main() -> None:
    register_third_party_plugins()  # other plugins' policies, as LeRobot's robot client does
    lvtg_policy_server()


if __name__ == "__main__":
    main()
