"""The symmetric InfoNCE loss of the LVTG paper, split like OpenCLIP's `ClipLoss`.

Paper, eq. (contrastive_loss), for a batch of B pairs (v_i, t_i) of L2-normalised embeddings:

    L_con = -1/(2B) * sum_i [ log( exp(v_i^T t_i / tau) / sum_k exp(v_i^T t_k / tau) )
                            + log( exp(t_i^T v_i / tau) / sum_k exp(t_i^T v_k / tau) ) ]

With `logit_scale = 1/tau`, the two log-ratios are the cross-entropies of row i of the logit matrices
`logit_scale * V T^T` (RGB -> tactile) and `logit_scale * T V^T` (tactile -> RGB) against target i, so
L_con = (CE(logits_per_visual, arange(B)) + CE(logits_per_tactile, arange(B))) / 2.

Data parallel (as OpenCLIP with `gather_with_grad=True, local_loss=False`): every process all-gathers the
embeddings of the global batch with `torch.distributed.nn.functional.all_gather`, whose backward sums the
gradients of all processes into the local slice. Every process computes the same global-batch loss, so
after DDP averages the parameter gradients they equal the single-process gradients of the global batch.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def distributed_world() -> tuple[int, int]:
    """(rank, world_size) of the default process group, (0, 1) without one."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def gather_features(v: Tensor, t: Tensor) -> tuple[Tensor, Tensor]:
    """All-gather (B_local, D) embeddings into the global batch (W * B_local, D), keeping gradients.

    Process r's slice sits at rows [r * B_local, (r + 1) * B_local), so the global batch is in the order
    the sampler handed the per-process slices out.
    """
    _, world_size = distributed_world()
    if world_size == 1:
        return v, t
    from torch.distributed.nn.functional import all_gather

    return torch.cat(all_gather(v), dim=0), torch.cat(all_gather(t), dim=0)


class ClipLoss(nn.Module):
    """Symmetric InfoNCE with in-batch negatives (the global batch under data parallelism).

    Args:
        gather: Gather embeddings across processes when a process group is initialised.
    """

    def __init__(self, gather: bool = True):
        super().__init__()
        self.gather = gather

    @staticmethod
    def get_logits(v: Tensor, t: Tensor, logit_scale: Tensor) -> tuple[Tensor, Tensor]:
        """Cosine-similarity logits divided by tau: (B, B) RGB->tactile and its transpose."""
        logits_per_visual = logit_scale * v @ t.T  # [i, k] = v_i^T t_k / tau
        return logits_per_visual, logits_per_visual.T  # [i, k] = t_i^T v_k / tau

    @staticmethod
    def get_ground_truth(num_logits: int, device: torch.device) -> Tensor:
        """The positive of row i is column i: the RGB and tactile frames of the same dataset row."""
        return torch.arange(num_logits, device=device, dtype=torch.long)

    def forward(self, v: Tensor, t: Tensor, logit_scale: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """Loss and its parts.

        Args:
            v: (B, D) L2-normalised visual embeddings.
            t: (B, D) L2-normalised tactile embeddings of the same rows.
            logit_scale: Scalar 1/tau (already exponentiated and clamped).

        Returns:
            The loss and a dict with both directions and the in-batch top-1 accuracy (RGB -> tactile).
        """
        if self.gather:
            v, t = gather_features(v, t)
        logits_per_visual, logits_per_tactile = self.get_logits(v, t, logit_scale)
        labels = self.get_ground_truth(logits_per_visual.shape[0], v.device)
        loss_v2t = F.cross_entropy(logits_per_visual, labels)
        loss_t2v = F.cross_entropy(logits_per_tactile, labels)
        loss = (loss_v2t + loss_t2v) / 2
        with torch.no_grad():
            acc = (logits_per_visual.argmax(dim=1) == labels).float().mean()
        return loss, {"loss_v2t": loss_v2t.detach(), "loss_t2v": loss_t2v.detach(), "batch_acc_v2t": acc}
