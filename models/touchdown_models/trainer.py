"""The training loop: the two networks, their optimisers, one iteration, one epoch, validation.

Training is deterministic for a seed: the weights are initialised from `TrainOptions.seed`, and
each epoch draws its batch order and noise from its own generator seeded by (seed, epoch), so a
resumed run continues exactly as an uninterrupted one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, TypedDict

import numpy as np
import torch
from torch import Tensor, nn

from touchdown_models.data import HORIZON
from touchdown_models.gan import Discriminator, GanConfig, Generator, Normalization
from touchdown_models.losses import (
    AUGMENTS,
    ENERGY_WEIGHTS,
    FAKE,
    LOSSES,
    REAL,
    Augment,
    EnergyWeights,
    Loss,
    dihedral,
    energy_score,
    soft_bce,
    step_weights,
)

VAL_SAMPLES = 20
# Learning rate per epoch: "none" (constant) or "cosine" (from lr down to lr / 20 at the last
# epoch; set from the epoch number, so a resumed run gets the same rates).
LrDecay = Literal["none", "cosine"]
LR_DECAYS: tuple[LrDecay, ...] = ("none", "cosine")


@dataclass
class TrainOptions:
    lr: float = 5e-4
    batch: int = 64
    d_steps: int = 2
    variety_k: int = 1
    # The L2 is on normalised steps (sum over axes, mean over the 10), so it is O(1) whatever the
    # units; Social-GAN's is in raw units, which on the simulated sets outweighs the BCE ~100x.
    # With weight 1 the adversarial term won and undid the fit within ~10 epochs on vertical
    # (both modes); with 10 it held for the 14 epochs tried.
    l2_weight: float = 10.0
    seed: int = 0
    # Gradient-norm clipping (0: off), as Social-GAN's clipping_threshold_g/_d.
    clip_g: float = 0.0
    clip_d: float = 0.0
    lr_decay: LrDecay = "none"
    epochs: int = 0
    loss: Loss = "l2"
    augment: Augment = "none"
    energy_k: int = 8
    energy_weights: EnergyWeights = "uniform"
    adv_weight: float = 1.0
    # With the generator's pull: its learning rate is lr times this. The pull has 30 values that
    # must travel to about -1 at the last step while the cosine schedule shrinks every step.
    pull_lr_scale: float = 1.0

    def __post_init__(self) -> None:
        for name, allowed in (
            ("lr_decay", LR_DECAYS),
            ("loss", LOSSES),
            ("augment", AUGMENTS),
            ("energy_weights", ENERGY_WEIGHTS),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, not {getattr(self, name)!r}")


class Evaluation(TypedDict):
    """Per-point validation statistics (10 values each, see `Trainer.evaluate`)."""

    val_ade: list[float]
    val_ade_mean: list[float]
    val_coverage90: list[float]
    val_ade_single: list[float]
    val_ade_single_std: list[float]
    val_ade_best20: list[float]
    val_ade_cv: list[float]


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    torch.use_deterministic_algorithms(True)


class Trainer:
    """The two networks, their optimisers and one iteration: d_steps D steps, then one G step."""

    def __init__(self, cfg: GanConfig, norm: Normalization, opts: TrainOptions) -> None:
        seed_everything(opts.seed)
        self.cfg, self.norm, self.opts = cfg, norm, opts
        self.g = Generator(cfg, norm)
        self.d = Discriminator(cfg, norm)
        pull = [p for n, p in self.g.named_parameters() if n == "pull"]
        rest = [p for n, p in self.g.named_parameters() if n != "pull"]
        groups: list[dict[str, Any]] = [{"params": rest, "lr_scale": 1.0}]
        if pull:
            groups.append({"params": pull, "lr_scale": opts.pull_lr_scale})
        for group in groups:
            group["lr"] = opts.lr * group["lr_scale"]
        self.opt_g = torch.optim.Adam(groups, lr=opts.lr)
        self.opt_d = torch.optim.Adam(self.d.parameters(), lr=opts.lr)

    def noise(self, n: int, gen: torch.Generator) -> Tensor:
        return torch.randn(n, self.cfg.noise_dim, generator=gen)

    def iteration(self, traj: Tensor, gen: torch.Generator) -> dict[str, float]:
        obs, n = traj[:, :HORIZON], len(traj)
        d_loss = torch.zeros(())
        for _ in range(self.opts.d_steps):
            with torch.no_grad():
                fake = torch.cat([obs, self.g(obs, self.noise(n, gen))], dim=1)
            d_loss = soft_bce(self.d(traj), REAL[0], REAL[1], gen) + soft_bce(
                self.d(fake), FAKE[0], FAKE[1], gen
            )
            self.opt_d.zero_grad()
            torch.autograd.backward(d_loss)  # typed, unlike Tensor.backward
            if self.opts.clip_d > 0:
                nn.utils.clip_grad_norm_(self.d.parameters(), self.opts.clip_d)
            self.opt_d.step()

        enc = self.g.encode(obs)
        if self.opts.loss == "energy":
            # Energy score on positions relative to the last observed point, in one scale for
            # all axes (the mean displacement RMS) so the geometry stays Euclidean, as ADE's.
            scale = self.g.disp_scale.mean()
            k = max(self.opts.energy_k, 2)
            # The encoder's state is shared by the k samples: repeat it, decode all at once.
            rep = [e.repeat(k, 1) for e in enc]
            pred, _ = self.g.rollout(rep[0], rep[1], rep[2], self.noise(n * k, gen))
            pred = pred.view(k, n, HORIZON, 3)
            origin = obs[:, -1:].unsqueeze(0)
            l2 = energy_score(
                (pred - origin) / scale,
                (traj[:, HORIZON:] - obs[:, -1:]) / scale,
                step_weights(self.opts.energy_weights),
            )
            first = pred[0]
        else:
            # Variety (best-of-k) L2 on normalised displacements; k = 1 is the paper's plain L2.
            true_steps = (traj[:, HORIZON:] - traj[:, HORIZON - 1 : -1]) / self.g.disp_scale
            l2s: list[Tensor] = []
            firsts: list[Tensor] = []
            for _ in range(max(self.opts.variety_k, 1)):
                p, steps = self.g.rollout(*enc, self.noise(n, gen))
                l2s.append(((steps - true_steps) ** 2).sum(dim=2).mean(dim=1))
                firsts.append(p)
            l2 = torch.stack(l2s).min(dim=0).values.mean()
            first = firsts[0]
        # Adversarial BCE on the first sample of each window.
        adv = soft_bce(self.d(torch.cat([obs, first], dim=1)), REAL[0], REAL[1], gen)
        g_loss = self.opts.adv_weight * adv + self.opts.l2_weight * l2
        self.opt_g.zero_grad()
        torch.autograd.backward(g_loss)
        if self.opts.clip_g > 0:
            nn.utils.clip_grad_norm_(self.g.parameters(), self.opts.clip_g)
        self.opt_g.step()
        return {"d_loss": d_loss.item(), "g_adv": adv.item(), "g_l2": l2.item()}

    def epoch(self, train: Tensor, epoch: int) -> dict[str, float]:
        """One pass over `train` in batches; its order and noise depend on (seed, epoch) only."""
        self.g.train()
        self.d.train()
        if self.opts.lr_decay == "cosine" and self.opts.epochs > 1:
            frac = epoch / (self.opts.epochs - 1)
            lr = self.opts.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * frac)))
            for opt in (self.opt_g, self.opt_d):
                for group in opt.param_groups:
                    group["lr"] = lr * group.get("lr_scale", 1.0)
        gen = torch.Generator().manual_seed(self.opts.seed * 1_000_003 + epoch)
        order = torch.randperm(len(train), generator=gen)
        sums: dict[str, float] = {}
        n = 0
        for i in range(0, len(train), self.opts.batch):
            batch = train[order[i : i + self.opts.batch]]
            if self.opts.augment == "dihedral":
                batch = dihedral(batch, gen)
            got = self.iteration(batch, gen)
            for k, v in got.items():
                sums[k] = sums.get(k, 0.0) + v
            n += 1
        return {k: v / max(n, 1) for k, v in sums.items()}

    @torch.no_grad()
    def evaluate(self, val: Tensor, samples: int = VAL_SAMPLES) -> Evaluation:
        """Per-point errors on `val`, with noise fixed by the seed so epochs compare."""
        self.g.eval()
        gen = torch.Generator().manual_seed(self.opts.seed + 7919)
        obs, truth = val[:, :HORIZON], val[:, HORIZON:]
        enc = self.g.encode(obs)
        # Antithetic pairs (z, -z); touchdown also stratifies them (gan::window_noise), which
        # only makes its mean of 20 settle faster than this one.
        zs: list[Tensor] = []
        for s in range(samples):
            zs.append(-zs[-1] if s % 2 == 1 else self.noise(len(val), gen))
        preds = torch.stack([self.g.decode(*enc, z) for z in zs])  # [S, N, 10, 3]
        errs = torch.linalg.vector_norm(preds - truth.unsqueeze(0), dim=-1)  # [S, N, 10]
        mean_err = torch.linalg.vector_norm(preds.mean(dim=0) - truth, dim=-1)  # [N, 10]
        best = errs.mean(dim=2).argmin(dim=0)  # the sample with the lowest ADE, per trajectory
        best_errs = errs[best, torch.arange(len(val))]
        last, step = obs[:, -1:], obs[:, -1:] - obs[:, -2:-1]
        k = torch.arange(1, HORIZON + 1, dtype=val.dtype).view(1, -1, 1)
        cv = torch.linalg.vector_norm(last + k * step - truth, dim=-1)

        def per_point(e: Tensor) -> list[float]:
            return [float(v) for v in e.reshape(-1, HORIZON).mean(dim=0)]

        return {
            "val_ade": per_point(errs),
            "val_ade_mean": per_point(mean_err),
            "val_coverage90": coverage90(preds, truth),
            "val_ade_single": per_point(errs[0]),
            "val_ade_single_std": [float(v) for v in errs[0].std(dim=0)],
            "val_ade_best20": per_point(best_errs),
            "val_ade_cv": per_point(cv),
        }


def coverage90(preds: Tensor, truth: Tensor) -> list[float]:
    """Per step, the share of windows whose truth lies nearer the samples' mean than the 90th
    percentile (nearest rank, as `touchdown eval`) of the samples' own distances to it.
    preds [S, N, 10, 3], truth [N, 10, 3]."""
    m = preds.mean(dim=0)
    own = torch.linalg.vector_norm(preds - m.unsqueeze(0), dim=-1).sort(dim=0).values  # [S, N, 10]
    rank = min(max(math.ceil(0.9 * len(preds)), 1), len(preds)) - 1
    inside = torch.linalg.vector_norm(truth - m, dim=-1) < own[rank]
    return [float(v) for v in inside.double().mean(dim=0)]
