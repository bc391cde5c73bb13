"""Offline held-out evaluation of an `act_lvtg` checkpoint on dataset episodes.

Closed-loop success needs a policy good enough to finish a task; before that, the held-out action error
already tells whether a variant reads touch: its error per action dimension, and the same error with the
tactile tokens shuffled across the batch (`tactile_diagnostic="shuffle"`: right-looking touch from another
frame). Used by `lvtg-demo` and by the sim protocol (`lerobot_lvtg.benchmark.sim_protocol`).
"""

import dataclasses
from pathlib import Path
from typing import Any


def evaluate_policy_offline(
    checkpoint: Path,
    repo_id: str,
    root: Path,
    episodes: list[int],
    batch_size: int = 16,
    config_overrides: dict[str, Any] | None = None,
) -> dict:
    """Held-out metrics of one checkpoint, loaded with LeRobot's factory and processors.

    Args:
        checkpoint: A `pretrained_model` folder written by `lerobot-train`.
        repo_id: The dataset's repo id.
        root: The dataset's local root.
        episodes: Held-out episode indices to evaluate on (every full batch of their frames).
        batch_size: Evaluation batch size; must be >= 2 for the shuffle diagnostic.
        config_overrides: Policy config fields to change from the checkpoint's (e.g. an inference option,
            {"inference_int8_encoder": "all"}), validated as the config is.

    Returns:
        {"l1_loss": chunk L1 in normalised units (ACT's loss, eval mode), "action_mae": mean |a - a_hat|
        over the predicted chunk in the dataset's units, "action_mae_per_dim": the same per action
        dimension, and "action_mae_touch_shuffled" / "action_mae_per_dim_touch_shuffled" with the tactile
        tokens shuffled across the batch (None for vision-only), "action_names": the dataset's names of
        the action dimensions, "frames": frames evaluated}.
    """
    import torch
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.utils.constants import ACTION

    import lerobot_lvtg  # noqa: F401  (registers act_lvtg in this process)
    from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import (
        PREVIOUS_ACTION,
        PREVIOUS_ACTION_VALID,
        split_previous_action,
    )

    if batch_size < 2:
        raise ValueError(
            f"`batch_size` must be >= 2 (the shuffle diagnostic permutes the batch); got {batch_size}"
        )
    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    if config_overrides:
        unknown = sorted(set(config_overrides) - {f.name for f in dataclasses.fields(cfg)})
        if unknown:
            raise ValueError(f"`config_overrides` names no field of {type(cfg).__name__}: {unknown}")
        cfg = dataclasses.replace(cfg, **config_overrides)  # runs the config's checks again
    cfg.pretrained_path = checkpoint
    # The frames the policy trained on: its action chunk, and the previous observation where it reads one.
    delta_timestamps = resolve_delta_timestamps(cfg, LeRobotDatasetMetadata(repo_id, root=root))
    dataset = LeRobotDataset(repo_id, root=root, episodes=episodes, delta_timestamps=delta_timestamps)
    policy = make_policy(cfg, ds_meta=dataset.meta)
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(checkpoint))
    # Shuffled (seeded) so that a batch mixes episodes and "shuffle" swaps touch between unrelated frames.
    loader = torch.utils.data.DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=True,
        drop_last=True,
        generator=torch.Generator().manual_seed(0),
    )
    has_touch = cfg.tactile_mode != "none"
    diagnostics = ("none", "shuffle") if has_touch else ("none",)
    abs_sum = dict.fromkeys(diagnostics, 0.0)
    count = 0
    l1_sum, n_batches = 0.0, 0
    policy.eval()
    with torch.no_grad():
        for batch in loader:
            batch = {
                k: v
                for k, v in batch.items()
                if k.startswith("observation.") or k in (ACTION, "action_is_pad")
            }
            processed = pre(dict(batch))
            loss, _ = policy.forward(processed)
            l1_sum += float(loss)
            if cfg.uses_previous_action:  # the dataset's previous command, as select_action remembers it
                batch = dict(batch, **split_previous_action(batch, cfg.chunk_size))
                previous = split_previous_action(processed, cfg.chunk_size)
                policy.set_previous_action(previous[PREVIOUS_ACTION], previous[PREVIOUS_ACTION_VALID])
            target = batch[ACTION]
            valid = (~batch["action_is_pad"]).unsqueeze(-1).float()  # (B, H, 1)
            for diag in diagnostics:
                policy.config.tactile_diagnostic = diag
                with torch.random.fork_rng():  # the same "shuffle" shift for every checkpoint
                    torch.manual_seed(n_batches)
                    chunk = policy.predict_action_chunk(processed)  # (B, H, D), normalised
                actions = post(chunk.reshape(-1, chunk.shape[-1])).reshape(chunk.shape)
                abs_sum[diag] = abs_sum[diag] + ((actions - target).abs() * valid).sum(dim=(0, 1)).double()
            policy.config.tactile_diagnostic = "none"
            count += float(valid.sum())
            n_batches += 1
    if n_batches == 0:
        raise ValueError(f"episodes {episodes} hold fewer than one batch ({batch_size}) of frames")
    per_dim = {d: (abs_sum[d] / count).tolist() for d in diagnostics}
    result = {
        "l1_loss": l1_sum / n_batches,
        "action_mae": float(sum(per_dim["none"]) / len(per_dim["none"])),
        "action_mae_per_dim": per_dim["none"],
        "action_mae_touch_shuffled": None,
        "action_mae_per_dim_touch_shuffled": None,
        "action_names": list(dataset.meta.features[ACTION].get("names") or []),
        "frames": n_batches * batch_size,
    }
    if has_touch:
        shuffled = per_dim["shuffle"]
        result["action_mae_touch_shuffled"] = float(sum(shuffled) / len(shuffled))
        result["action_mae_per_dim_touch_shuffled"] = shuffled
    return result
