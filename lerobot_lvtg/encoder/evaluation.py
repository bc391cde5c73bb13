"""Held-out evaluation of an LVTG encoder: cross-modal retrieval, a contact linear probe, an embedding map.

Retrieval among K candidates: the held-out rows are shuffled (seeded) and cut into groups of K; inside a
group every RGB frame is a query whose candidates are the K tactile embeddings of the group (one of them its
own row), and vice versa. Top-k accuracy is the fraction of queries whose positive ranks within the k most
similar candidates; chance is k / K. Candidates from the same episode are kept, so neighbouring frames are
hard negatives.
"""

from __future__ import annotations

import copy
import io
import logging
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from lerobot_lvtg.encoder.data import PairDataset, TactileInput
from lerobot_lvtg.encoder.modeling_lvtg_encoder import LVTGEncoder
from lerobot_lvtg.utils.io import write_bytes_atomic, write_json_atomic

logger = logging.getLogger(__name__)


@dataclass
class RetrievalEvalConfig:
    """Evaluation on the held-out episodes.

    Args:
        enable: Run the evaluation at the end of `lvtg-pretrain`.
        num_candidates: K, the number of candidates per retrieval query (capped by the held-out rows).
        top_k: The k of the second accuracy reported (top-1 is always reported).
        batch_size: Batch size of the embedding pass.
        contact_key: Dataset feature holding a per-frame contact value (> 0.5 means contact) for the linear
            probe; the probe is skipped when None.
        probe_max_train_rows: Training rows embedded to fit the probe.
        seed: Seed of the candidate grouping and of the untrained baseline's initialisation.
        plot: Write the 2-D PCA embedding map as PNG.
    """

    enable: bool = True
    num_candidates: int = 32
    top_k: int = 5
    batch_size: int = 64
    contact_key: str | None = None
    probe_max_train_rows: int = 1024
    seed: int = 0
    plot: bool = True


@torch.no_grad()
def embed_rows(
    model: LVTGEncoder,
    dataset,
    rows: list[int],
    tactile_input: TactileInput,
    batch_size: int = 64,
    device: torch.device | str = "cpu",
    extra_keys: tuple[str, ...] = (),
) -> dict[str, Tensor]:
    """v, t (N, D) and episode/frame indices of the given rows, in order, without augmentation."""
    was_training = model.training
    model.eval()
    cfg = model.config
    ds = PairDataset(dataset, rows, cfg, decode_visual=True)
    ds.keys += [k for k in extra_keys if k not in ds.keys]
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=0)
    out: dict[str, list[Tensor]] = {"v": [], "t": [], "index": [], "episode_index": [], "frame_index": []}
    out.update({k: [] for k in extra_keys})
    for batch in loader:
        batch = {k: (x.to(device) if isinstance(x, Tensor) else x) for k, x in batch.items()}
        batch = tactile_input(batch)
        out["v"].append(model.encode_visual(batch[cfg.visual_key]).cpu())
        out["t"].append(model.encode_tactile(batch, batch[cfg.state_key]).cpu())
        for k in ("index", "episode_index", "frame_index", *extra_keys):
            out[k].append(batch[k].cpu())
    model.train(was_training)
    return {k: torch.cat(v) for k, v in out.items()}


def retrieval_accuracy(v: Tensor, t: Tensor, num_candidates: int, top_k: int = 5, seed: int = 0) -> dict:
    """Top-1 / top-k retrieval RGB->tactile and tactile->RGB among K candidates (see module docstring)."""
    n = v.shape[0]
    if n < 2:
        raise ValueError(f"Retrieval needs at least 2 held-out rows, got {n}.")
    k_cand = min(num_candidates, n)
    top_k = min(top_k, k_cand)
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed))
    n_groups = n // k_cand
    hits = {
        "rgb_to_tactile_top1": 0,
        f"rgb_to_tactile_top{top_k}": 0,
        "tactile_to_rgb_top1": 0,
        f"tactile_to_rgb_top{top_k}": 0,
    }
    for g in range(n_groups):
        idx = perm[g * k_cand : (g + 1) * k_cand]
        sim = v[idx] @ t[idx].T  # (K, K): [i, j] = v_i . t_j
        for name, s in (("rgb_to_tactile", sim), ("tactile_to_rgb", sim.T)):
            # Rank of the positive = number of candidates strictly more similar than it.
            rank = (s > s.diagonal()[:, None]).sum(dim=1)
            hits[f"{name}_top1"] += int((rank < 1).sum())
            hits[f"{name}_top{top_k}"] += int((rank < top_k).sum())
    queries = n_groups * k_cand
    result = {name: count / queries for name, count in hits.items()}
    result.update(
        {
            "num_candidates": k_cand,
            "num_queries": queries,
            "chance_top1": 1 / k_cand,
            f"chance_top{top_k}": top_k / k_cand,
        }
    )
    return result


def linear_probe_accuracy(
    x_train: Tensor,
    y_train: Tensor,
    x_test: Tensor,
    y_test: Tensor,
    steps: int = 300,
    weight_decay: float = 1e-3,
) -> dict:
    """Logistic regression on frozen embeddings (full-batch L-BFGS); test accuracy and the majority baseline."""
    gen = torch.Generator().manual_seed(0)
    w = (torch.randn(x_train.shape[1], generator=gen) * 0.01).requires_grad_(True)
    b = torch.zeros(1, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], lr=0.5, max_iter=steps, line_search_fn="strong_wolfe")
    y = y_train.float()

    def closure():
        opt.zero_grad()
        loss = (
            torch.nn.functional.binary_cross_entropy_with_logits(x_train @ w + b, y)
            + weight_decay * (w**2).sum()
        )
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        pred = (x_test @ w + b) > 0
    majority = float(max(y_test.float().mean(), 1 - y_test.float().mean()))
    return {"accuracy": float((pred == y_test.bool()).float().mean()), "majority_baseline": majority}


def untrained_like(model: LVTGEncoder, seed: int) -> LVTGEncoder:
    """The same architecture before training, with the trained model's input statistics.

    f_v is frozen and f_t starts from the same weights, so the trained f_v *is* f_t's initialisation: both
    towers of the baseline take it (nothing is loaded or downloaded); g_v, g_t and tau are freshly
    initialised with `seed`.
    """
    torch.manual_seed(seed)
    base = LVTGEncoder(copy.deepcopy(model.config), load_backbone_weights=False)
    base.f_v.load_state_dict(model.f_v.state_dict())
    base.f_t.load_state_dict(model.f_v.state_dict())
    for name, _ in model.named_buffers(recurse=False):
        getattr(base, name).copy_(getattr(model, name))
    return base.to(next(model.parameters()).device).eval()


def plot_embedding_map(v: Tensor, t: Tensor, color: Tensor, color_label: str, path: Path, title: str) -> None:
    """2-D PCA of the RGB and tactile embeddings together, coloured by `color` (PNG, written atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = torch.cat([v, t]).double()
    x = x - x.mean(dim=0)
    _, _, vh = torch.linalg.svd(x, full_matrices=False)
    xy = (x @ vh[:2].T).float()
    n = v.shape[0]
    fig, ax = plt.subplots(figsize=(6, 5), dpi=100)
    sc = ax.scatter(xy[:n, 0], xy[:n, 1], c=color, cmap="viridis", marker="o", s=14, label="RGB v")
    ax.scatter(xy[n:, 0], xy[n:, 1], c=color, cmap="viridis", marker="^", s=14, label="tactile t")
    fig.colorbar(sc, ax=ax, label=color_label)
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    ax.set_title(title)
    ax.legend(loc="best")
    fig.tight_layout()
    png = io.BytesIO()
    fig.savefig(png, format="png")
    plt.close(fig)
    write_bytes_atomic(path, png.getvalue())


def evaluate_encoder(
    model: LVTGEncoder,
    dataset,
    val_rows: list[int],
    tactile_input: TactileInput,
    cfg: RetrievalEvalConfig,
    train_rows: list[int] | None = None,
    output_dir: Path | None = None,
    device: torch.device | str = "cpu",
    contact_labels: Tensor | None = None,
) -> dict:
    """Retrieval (trained vs untrained, same architecture), optional contact probe, JSON + PNG.

    The contact probe runs when `cfg.contact_key` names a dataset feature or `contact_labels` gives a
    per-row value (indexed by the dataset's absolute `index`); a value > 0.5 means contact.

    Returns:
        {"trained": {...}, "untrained": {...}, "num_candidates", "chance_top1", ...}; also written to
        `output_dir/eval_encoder.json` with the map at `output_dir/embedding_map.png` when `output_dir`.
    """
    if not val_rows:
        raise ValueError("No held-out rows to evaluate on (the validation split is empty).")
    if cfg.contact_key is not None and cfg.contact_key not in dataset.meta.features:
        raise KeyError(
            f"`eval.contact_key` {cfg.contact_key!r} is not in the dataset: {sorted(dataset.meta.features)}."
        )
    probe = cfg.contact_key is not None or contact_labels is not None
    extra = (cfg.contact_key,) if cfg.contact_key is not None else ()

    def contact_of(emb: dict[str, Tensor]) -> Tensor:
        if contact_labels is not None:
            return torch.as_tensor(contact_labels).reshape(-1)[emb["index"]] > 0.5
        return emb[cfg.contact_key].reshape(-1) > 0.5

    models = {"trained": model, "untrained": untrained_like(model, cfg.seed)}
    results: dict = {"val_rows": len(val_rows)}
    for name, m in models.items():
        emb = embed_rows(m, dataset, val_rows, tactile_input, cfg.batch_size, device, extra)
        res = retrieval_accuracy(emb["v"], emb["t"], cfg.num_candidates, cfg.top_k, cfg.seed)
        for key in (
            "num_candidates",
            "num_queries",
            "chance_top1",
            f"chance_top{min(cfg.top_k, res['num_candidates'])}",
        ):
            results[key] = res.pop(key)
        if probe:
            if not train_rows:
                raise ValueError("The contact probe needs training rows to fit on.")
            step = max(1, len(train_rows) // cfg.probe_max_train_rows)
            emb_tr = embed_rows(m, dataset, train_rows[::step], tactile_input, cfg.batch_size, device, extra)
            for which in ("v", "t"):
                res[f"contact_probe_{which}"] = linear_probe_accuracy(
                    emb_tr[which], contact_of(emb_tr), emb[which], contact_of(emb)
                )
        results[name] = res
        if name == "trained":
            trained_emb = emb
    if output_dir is not None:
        output_dir = Path(output_dir)
        output_dir.mkdir(parents=True, exist_ok=True)
        if cfg.plot:
            ep_len = {}
            for e, f in zip(
                trained_emb["episode_index"].tolist(), trained_emb["frame_index"].tolist(), strict=True
            ):
                ep_len[e] = max(ep_len.get(e, 0), f)
            phase = torch.tensor(
                [
                    f / max(1, ep_len[e])
                    for e, f in zip(
                        trained_emb["episode_index"].tolist(),
                        trained_emb["frame_index"].tolist(),
                        strict=True,
                    )
                ]
            )
            color, label = (contact_of(trained_emb).float(), "contact") if probe else (phase, "episode phase")
            plot_embedding_map(
                trained_emb["v"],
                trained_emb["t"],
                color,
                label,
                output_dir / "embedding_map.png",
                "LVTG encoder embeddings (held-out, PCA)",
            )
            results["embedding_map"] = "embedding_map.png"
        write_json_atomic(output_dir / "eval_encoder.json", results)
    return results


def format_table(results: dict) -> str:
    """A small text table of the retrieval numbers."""
    keys = [k for k in results["trained"] if k.startswith(("rgb_", "tactile_"))]
    lines = [
        f"retrieval on {results['num_queries']} held-out queries, K={results['num_candidates']} candidates"
    ]
    lines.append(f"{'metric':<24}{'trained':>10}{'untrained':>11}{'chance':>9}")
    for k in keys:
        chance = results["chance_top1"] if k.endswith("top1") else results[f"chance_{k.rsplit('_', 1)[1]}"]
        lines.append(f"{k:<24}{results['trained'][k]:>10.3f}{results['untrained'][k]:>11.3f}{chance:>9.3f}")
    probes = [w for w in ("v", "t") if f"contact_probe_{w}" in results["trained"]]
    for which in probes:
        key = f"contact_probe_{which}"
        lines.append(
            f"{key + ' acc*':<24}{results['trained'][key]['accuracy']:>10.3f}"
            f"{results['untrained'][key]['accuracy']:>11.3f}{results['trained'][key]['majority_baseline']:>9.3f}"
        )
    if probes:
        lines.append(
            "* linear probe of contact on held-out rows; its chance column is the majority-class rate"
        )
    return "\n".join(lines)
