"""The generator's fit terms (the paper's L2, the energy score), the soft-label BCE of both
networks, and the training symmetries (augmentation)."""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from touchdown_models.data import HORIZON

# "l2": the paper's (best-of-variety_k) L2 on displacements. "energy": the energy score of
# energy_k samples against the truth at every step, a strictly proper scoring rule, so its
# minimum is the true conditional distribution: the samples' spread is trained to be honest and
# their mean tends to the conditional mean (the point prediction).
Loss = Literal["l2", "energy"]
LOSSES: tuple[Loss, ...] = ("l2", "energy")
# The energy score's weight of each step (`step_weights`).
EnergyWeights = Literal["uniform", "inverse", "inverse-square", "linear"]
ENERGY_WEIGHTS: tuple[EnergyWeights, ...] = ("uniform", "inverse", "inverse-square", "linear")
# "none", or "dihedral": each training trajectory reflected in x and/or y and/or with x and y
# swapped, drawn per trajectory (the 8 symmetries of the square about the pad's vertical axis).
# The simulated processes are exactly invariant under them (per-axis clipping, quadrant starts);
# a vertiport's approaches are plausibly so. Against overfitting.
Augment = Literal["none", "dihedral"]
AUGMENTS: tuple[Augment, ...] = ("none", "dihedral")
REAL, FAKE = (0.7, 1.0), (0.0, 0.3)  # soft label ranges


def _norm(v: Tensor) -> Tensor:
    # The epsilon keeps the gradient finite where two samples coincide (it is 0 there).
    return torch.sqrt((v * v).sum(dim=-1) + 1e-8)


def energy_score(samples: Tensor, truth: Tensor, weights: Tensor | None = None) -> Tensor:
    """samples [K, B, T, 3], truth [B, T, 3] -> the energy score summed over the T steps (each
    times its weight, if given), mean over B: E||X - y|| - E||X - X'|| / 2 per step, with the pair
    term over the K(K-1) pairs. Any positive weights keep it proper for every step's marginal."""
    k = samples.shape[0]
    if k < 2:
        raise ValueError("the energy score needs at least 2 samples")
    to_truth = _norm(samples - truth.unsqueeze(0)).mean(dim=0)  # [B, T]
    pairs = _norm(samples.unsqueeze(0) - samples.unsqueeze(1)).sum(dim=(0, 1)) / (k * (k - 1))
    per_step = to_truth - 0.5 * pairs
    if weights is not None:
        per_step = per_step * weights
    return per_step.sum(dim=-1).mean()


def step_weights(kind: EnergyWeights) -> Tensor | None:
    """None for "uniform"; for "inverse", 1/k for step k, for "inverse-square" 1/k^2 (scaled to
    mean 1): errors grow with the horizon, so without it the first steps, where a model is most
    precise, weigh least. "linear" (k) is the other way: for the simulated sets' landing, where
    the last steps are where a model is least precise relative to the best prediction."""
    if kind == "uniform":
        return None
    k = torch.arange(1, HORIZON + 1, dtype=torch.float32)
    if kind == "linear":
        w = k
    else:
        w = 1.0 / (k * k if kind == "inverse-square" else k)
    return w / w.mean()


def soft_bce(score: Tensor, lo: float, hi: float, gen: torch.Generator) -> Tensor:
    """BCE against soft labels drawn uniformly in [lo, hi].

    Real labels are 0.7..1.0, not Social-GAN's 0.7..1.2: with a target above 1 the BCE has no
    minimum (it keeps falling as the logit grows), which let the discriminator run away.
    """
    target = lo + (hi - lo) * torch.rand(score.shape, generator=gen)
    return F.binary_cross_entropy_with_logits(score, target)


def dihedral(traj: Tensor, gen: torch.Generator) -> Tensor:
    """[B, T, 3] -> each trajectory under a random one of the 8 symmetries of the square in x, y
    (z untouched)."""
    n = len(traj)
    flip = torch.randint(0, 2, (n, 2), generator=gen).to(traj.dtype) * 2 - 1  # +-1 per axis
    swap = torch.randint(0, 2, (n,), generator=gen).bool()
    xy = traj[:, :, :2] * flip.unsqueeze(1)
    xy = torch.where(swap.view(-1, 1, 1), xy.flip(-1), xy)
    return torch.cat([xy, traj[:, :, 2:]], dim=-1)
