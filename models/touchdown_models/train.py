"""Trains the landing GAN and exports it (`python -m touchdown_models.train --help`).

The defaults are our recipe: `pad` mode, noise fed to every decoder step (40 = 4 a step), the
energy score of 8 samples a window as the fit term (weight 1) plus the adversarial BCE (weight
0.1), Adam at 2e-3 with cosine decay. The paper's configuration is `--mode paper --loss l2
--injection context --noise-dim 8 --l2-weight 10 --adv-weight 1 --lr 5e-4 --lr-decay none`.

Data are split by flight, never by window (windows of one flight are near-duplicates), the same
way `touchdown fit gmr` splits (a seeded shuffle of the sorted distinct flights, round(n *
val_fraction) of them, at least one, held out; Python's shuffle is not Rust's, so the flights
differ between the two for one seed). Training is deterministic for a seed: the weights are
initialised from `--seed`, and each epoch draws its batch order and noise from its own generator
seeded by (seed, epoch), so a resumed run continues exactly as an uninterrupted one.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from touchdown_models.data import read_flights, read_windows, trajectories
from touchdown_models.gan import (
    HORIZON,
    INJECTIONS,
    MODES,
    Discriminator,
    GanConfig,
    Generator,
    Normalization,
)

CHECKPOINT_FORMAT = "touchdown.gan.checkpoint.v1"
VAL_SAMPLES = 20
PARITY_N = 8
REAL, FAKE = (0.7, 1.0), (0.0, 0.3)  # soft label ranges
REPO = Path(__file__).resolve().parents[2]


@dataclass
class Dataset:
    """20-point trajectories, each labelled with the flight it came from."""

    trajs: npt.NDArray[np.float64]
    flights: list[str]
    files: list[str]
    kind: str  # "windows" | "flights"
    dt: float | None


def is_window_file(path: Path) -> bool:
    with open(path) as f:
        return f.readline().strip().startswith("traj_id")


def _index_labels(index: Path, split: str) -> dict[int, str]:
    """traj_id -> src_flight for the rows of `split` (the window file's stem, e.g. "train")."""
    out: dict[int, str] = {}
    with open(index, newline="") as f:
        for r in csv.DictReader(f):
            if r["split"] == split:
                out[int(r["traj_id"])] = r["src_flight"]
    return out


def load_dataset(
    paths: Sequence[Path],
    index: Path | None = None,
    dt: float | None = None,
    max_gap: float = 0.5,
    exclude: Sequence[str] = (),
    stride: int = 1,
) -> Dataset:
    """Window files or raw flight logs (not both), every `stride`-th trajectory of each flight."""
    if not paths:
        raise ValueError("no --data")
    kinds = [is_window_file(p) for p in paths]
    if any(kinds) and not all(kinds):
        raise ValueError("--data mixes window files and flight logs")
    skip = set(exclude)
    chunks: list[npt.NDArray[np.float64]] = []
    labels: list[str] = []
    if all(kinds):
        for p in paths:
            w = read_windows(p)
            if index is None:
                # Each window is its own flight (the simulated sets have no flights). Named as
                # `touchdown fit gmr` names them, prefixed by the file when there are several.
                pre = "" if len(paths) == 1 else f"{p}:"
                names = [f"{pre}traj-{i}" for i in range(len(w))]
            else:
                lab = _index_labels(index, p.stem)
                missing = [i for i in range(len(w)) if i not in lab]
                if missing:
                    raise ValueError(f"{index}: no flight for trajectory {missing[0]} of {p}")
                names = [lab[i] for i in range(len(w))]
            chunks.append(w)
            labels.extend(names)
        kind = "windows"
    else:
        if dt is None:
            raise ValueError("raw flight logs need --dt (the window stage's)")
        for p in paths:
            for fid, samples in read_flights(p).items():
                if fid in skip:
                    continue
                t = trajectories(samples, dt, max_gap)
                chunks.append(t)
                labels.extend([fid] * len(t))
        kind = "flights"
    trajs = np.concatenate(chunks) if chunks else np.empty((0, 2 * HORIZON, 3))
    keep: list[int] = []
    seen: dict[str, int] = {}
    for i, fid in enumerate(labels):
        if fid in skip:
            continue
        n = seen.get(fid, 0)
        seen[fid] = n + 1
        if n % max(stride, 1) == 0:
            keep.append(i)
    if not keep:
        raise ValueError(f"no trajectories in {[str(p) for p in paths]}")
    return Dataset(trajs[keep], [labels[i] for i in keep], [str(p) for p in paths], kind, dt)


def split_by_flight(
    flights: Sequence[str], val_fraction: float, seed: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], list[str]]:
    """(train indices, val indices, sorted validation flights)."""
    distinct = sorted(set(flights))
    order = np.random.default_rng(seed).permutation(len(distinct))
    n_val = min(max(round(len(distinct) * val_fraction), 1), max(len(distinct) - 1, 1))
    val = {distinct[i] for i in order[:n_val]}
    is_val = np.array([f in val for f in flights])
    return np.flatnonzero(~is_val), np.flatnonzero(is_val), sorted(val)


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
    # "l2": the paper's (best-of-variety_k) L2 on displacements. "energy": the energy score of
    # energy_k samples against the truth at every step, a strictly proper scoring rule, so its
    # minimum is the true conditional distribution: the samples' spread is trained to be honest
    # and their mean tends to the conditional mean (the point prediction).
    # Learning rate per epoch: "none" (constant) or "cosine" (from lr down to lr / 20 at the
    # last epoch; set from the epoch number, so a resumed run gets the same rates).
    lr_decay: str = "none"
    epochs: int = 0
    loss: str = "l2"
    # "none", or "dihedral": each training trajectory reflected in x and/or y and/or with x and
    # y swapped, drawn per trajectory (the 8 symmetries of the square about the pad's vertical
    # axis). The simulated processes are exactly invariant under them (per-axis clipping,
    # quadrant starts); a vertiport's approaches are plausibly so. Against overfitting.
    augment: str = "none"
    energy_k: int = 8
    energy_weights: str = "uniform"
    adv_weight: float = 1.0
    # With the generator's pull: its learning rate is lr times this. The pull has 30 values that
    # must travel to about -1 at the last step while the cosine schedule shrinks every step.
    pull_lr_scale: float = 1.0


LOSSES = ("l2", "energy")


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


def step_weights(kind: str) -> Tensor | None:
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


AUGMENTS = ("none", "dihedral")


def dihedral(traj: Tensor, gen: torch.Generator) -> Tensor:
    """[B, T, 3] -> each trajectory under a random one of the 8 symmetries of the square in x, y
    (z untouched)."""
    n = len(traj)
    flip = torch.randint(0, 2, (n, 2), generator=gen).to(traj.dtype) * 2 - 1  # +-1 per axis
    swap = torch.randint(0, 2, (n,), generator=gen).bool()
    xy = traj[:, :, :2] * flip.unsqueeze(1)
    xy = torch.where(swap.view(-1, 1, 1), xy.flip(-1), xy)
    return torch.cat([xy, traj[:, :, 2:]], dim=-1)


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    torch.use_deterministic_algorithms(True)


def _bce(score: Tensor, lo: float, hi: float, gen: torch.Generator) -> Tensor:
    """BCE against soft labels drawn uniformly in [lo, hi].

    Real labels are 0.7..1.0, not Social-GAN's 0.7..1.2: with a target above 1 the BCE has no
    minimum (it keeps falling as the logit grows), which let the discriminator run away.
    """
    target = lo + (hi - lo) * torch.rand(score.shape, generator=gen)
    return F.binary_cross_entropy_with_logits(score, target)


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
            d_loss = _bce(self.d(traj), REAL[0], REAL[1], gen) + _bce(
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
        adv = _bce(self.d(torch.cat([obs, first], dim=1)), REAL[0], REAL[1], gen)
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
    def evaluate(self, val: Tensor, samples: int = VAL_SAMPLES) -> dict[str, list[float]]:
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


def code_version() -> str:
    try:
        r = subprocess.run(
            ["git", "-C", str(REPO), "describe", "--always", "--dirty", "--tags"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return r.stdout.strip() if r.returncode == 0 and r.stdout.strip() else "unknown"


def _fmt(v: list[float]) -> str:
    return " ".join(f"{x:.3g}" for x in v)


def _save(path: Path, obj: dict[str, Any]) -> None:
    # Written beside and renamed, so a crash mid-save keeps the previous checkpoint.
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m touchdown_models.train", description=__doc__)
    ap.add_argument("--data", type=Path, nargs="+", action="extend", required=True)
    ap.add_argument("--index", type=Path, help="windows_index.csv: label windows by src_flight")
    ap.add_argument("--dt", type=float, help="resampling step, s (required for raw flight logs)")
    ap.add_argument("--max-gap", type=float, default=0.5)
    ap.add_argument("--exclude-flights", default="", help="comma-separated flight ids")
    ap.add_argument("--stride", type=int, default=1, help="keep every N-th trajectory per flight")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--epochs", type=int, default=50)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--d-steps", type=int, default=2)
    ap.add_argument("--l2-weight", type=float, default=1.0, help="weight of the fit term")
    ap.add_argument("--clip-g", type=float, default=0.0, help="G gradient-norm clip (0: off)")
    ap.add_argument("--clip-d", type=float, default=0.0, help="D gradient-norm clip (0: off)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mode", choices=MODES, default="pad")
    ap.add_argument("--variety-k", type=int, default=1, help="best-of-k L2 (1: plain L2)")
    ap.add_argument(
        "--residual", action="store_true", help="decoder steps predict the displacement's change"
    )
    ap.add_argument("--step-feature", action="store_true", help="decoder steps know their index")
    ap.add_argument(
        "--noise-head",
        action="store_true",
        help="each step's noise and its uniform transform also feed the output head",
    )
    ap.add_argument(
        "--ground", action="store_true", help="hold predicted positions at z >= 0 (the ground)"
    )
    ap.add_argument(
        "--noise-gate",
        action="store_true",
        help="with --noise-head: that noise scaled per axis by a gate from the decoder's state",
    )
    ap.add_argument(
        "--pull",
        action="store_true",
        help="each step's displacement adds a learned per-step multiple of its start position",
    )
    ap.add_argument(
        "--pull-lr-scale", type=float, default=1.0, help="with --pull: its learning rate x this"
    )
    ap.add_argument(
        "--energy-weights",
        choices=("uniform", "inverse", "inverse-square", "linear"),
        default="uniform",
        help="per step: 1, 1/k, 1/k^2 or k",
    )
    ap.add_argument("--augment", choices=AUGMENTS, default="none", help="training symmetries")
    ap.add_argument("--lr-decay", choices=("none", "cosine"), default="cosine")
    ap.add_argument("--loss", choices=LOSSES, default="energy", help="the generator's fit term")
    ap.add_argument("--energy-k", type=int, default=8, help="samples per window (energy loss)")
    ap.add_argument("--adv-weight", type=float, default=0.1, help="weight of the adversarial BCE")
    ap.add_argument(
        "--injection", choices=INJECTIONS, default="steps", help="where the noise enters"
    )
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--embedding", type=int, default=32)
    ap.add_argument("--noise-dim", type=int, default=40)
    ap.add_argument(
        "--noise-scale", type=float, help="default: 10 in paper mode (the authors'), 1 in pad mode"
    )
    ap.add_argument("--gen-mlp", default="64", help="hidden widths of the context MLP, e.g. 64,64")
    ap.add_argument("--dis-mlp", default="64", help="hidden widths of the D classifier")
    ap.add_argument("--val-fraction", type=float, default=0.2)
    ap.add_argument("--max-train", type=int, help="cap on training trajectories (seeded subset)")
    ap.add_argument("--resume", action="store_true", help="continue OUT/checkpoint.pt")
    ap.add_argument("--no-export", action="store_true", help="skip the ONNX export at the end")
    ap.add_argument(
        "--export-dir", type=Path, help="where the ONNX files, parity.json, MODEL.md go (OUT)"
    )
    ap.add_argument(
        "--export-from",
        choices=("best", "last"),
        default="best",
        help="export the epoch with the lowest mean val ADE (best.pt) or the last (checkpoint.pt)",
    )
    a = ap.parse_args(argv)
    if not 0.0 < a.val_fraction < 1.0:
        ap.error("--val-fraction must be in (0, 1)")
    if a.pull_lr_scale <= 0 or (a.pull_lr_scale != 1.0 and not a.pull):
        ap.error("--pull-lr-scale must be positive, and needs --pull")
    if a.epochs < 0 or a.batch < 1 or a.stride < 1 or a.d_steps < 0:
        ap.error("--epochs, --batch, --stride, --d-steps must be positive")
    return a


def _widths(s: str) -> tuple[int, ...]:
    return tuple(int(v) for v in s.split(",") if v.strip())


def main(argv: Sequence[str] | None = None) -> int:
    a = parse_args(argv)
    torch.set_num_threads(1)  # two threads stall on the shared 2-core machine
    exclude = [f for f in a.exclude_flights.split(",") if f]
    t0 = time.monotonic()
    ds = load_dataset(a.data, a.index, a.dt, a.max_gap, exclude, a.stride)
    tr_idx, va_idx, val_flights = split_by_flight(ds.flights, a.val_fraction, a.seed)
    if len(tr_idx) == 0 or len(va_idx) == 0:
        raise SystemExit("the split left no training or no validation trajectories")
    n_train_all = len(tr_idx)
    if a.max_train is not None and len(tr_idx) > a.max_train:
        pick = np.random.default_rng(a.seed + 1).choice(len(tr_idx), a.max_train, replace=False)
        tr_idx = tr_idx[np.sort(pick)]
    train_np, val_np = ds.trajs[tr_idx], ds.trajs[va_idx]
    n_train_flights = len({ds.flights[i] for i in tr_idx})
    print(
        f"{len(train_np)} training trajectories from {n_train_flights} flights"
        f" ({n_train_all} before --max-train), {len(val_np)} validation from"
        f" {len(val_flights)} flights; loaded in {time.monotonic() - t0:.1f} s",
        file=sys.stderr,
    )
    a.out.mkdir(parents=True, exist_ok=True)
    ck_path = a.out / "checkpoint.pt"  # the last epoch, to resume from
    best_path = a.out / "best.pt"  # the epoch with the lowest mean validation ADE
    log_path = a.out / "train_log.jsonl"

    ck: dict[str, Any] | None = None
    if a.resume:
        ck = torch.load(ck_path, weights_only=True)
        if ck.get("format") != CHECKPOINT_FORMAT:
            raise SystemExit(f"{ck_path}: not a {CHECKPOINT_FORMAT} checkpoint")
        if ck["meta"]["split"]["val_flights"] != val_flights or ck["meta"]["n_train"] != len(
            train_np
        ):
            raise SystemExit(f"{ck_path}: its data or split differ from this command's")
        cfg = GanConfig.from_json(ck["config"])
        norm = Normalization.from_json(ck["normalization"])
        opts = TrainOptions(**ck["options"])
        if opts.lr_decay == "cosine" and opts.epochs != a.epochs:
            raise SystemExit(
                f"{ck_path}: its cosine schedule spans {opts.epochs} epochs; resume it with"
                f" --epochs {opts.epochs} (the rate depends on the total)"
            )
    else:
        noise_scale = (
            a.noise_scale if a.noise_scale is not None else (10.0 if a.mode == "paper" else 1.0)
        )
        cfg = GanConfig(
            embedding=a.embedding,
            hidden=a.hidden,
            noise_dim=a.noise_dim,
            noise_scale=noise_scale,
            gen_mlp=_widths(a.gen_mlp),
            dis_mlp=_widths(a.dis_mlp),
            mode=a.mode,
            injection=a.injection,
            step_feature=a.step_feature,
            residual=a.residual,
            noise_head=a.noise_head or a.noise_gate,
            noise_gate=a.noise_gate,
            ground=a.ground,
            pull=a.pull,
        )
        norm = Normalization.from_data(train_np)
        opts = TrainOptions(
            lr=a.lr,
            batch=a.batch,
            d_steps=a.d_steps,
            variety_k=a.variety_k,
            l2_weight=a.l2_weight,
            seed=a.seed,
            clip_g=a.clip_g,
            clip_d=a.clip_d,
            loss=a.loss,
            energy_k=a.energy_k,
            adv_weight=a.adv_weight,
            lr_decay=a.lr_decay,
            epochs=a.epochs,
            augment=a.augment,
            energy_weights=a.energy_weights,
            pull_lr_scale=a.pull_lr_scale,
        )

    trainer = Trainer(cfg, norm, opts)
    if a.index is not None:
        split_text = "by source flight (windows_index.csv)"
    elif ds.kind == "windows":
        split_text = "by trajectory (each window is its own flight)"
    else:
        split_text = "by flight"
    split_text += f", {len(val_flights)} of {len(set(ds.flights))} held out, seed {a.seed}"
    if len(train_np) < n_train_all:
        split_text += f"; {len(train_np)} of {n_train_all} training trajectories (--max-train)"
    meta: dict[str, Any] = {
        "dataset": ds.files,
        "kind": ds.kind,
        "index": None if a.index is None else str(a.index),
        "dt": ds.dt,
        "max_gap": a.max_gap if ds.kind == "flights" else None,
        "stride": a.stride,
        "exclude_flights": exclude,
        "split": {"text": split_text, "val_flights": val_flights},
        "n_train": len(train_np),
        "n_val": len(val_np),
        "n_train_flights": n_train_flights,
        "argv": [
            "python",
            "-m",
            "touchdown_models.train",
            *(sys.argv[1:] if argv is None else argv),
        ],
        "code_version": code_version(),
        "train_seconds": 0.0,
    }
    history: list[dict[str, Any]] = []
    start_epoch = 0
    best_score = math.inf
    if ck is None:
        log_path.unlink(missing_ok=True)  # a fresh run starts a fresh log
    if ck is not None:
        trainer.g.load_state_dict(ck["generator"])
        trainer.d.load_state_dict(ck["discriminator"])
        trainer.opt_g.load_state_dict(ck["opt_g"])
        trainer.opt_d.load_state_dict(ck["opt_d"])
        start_epoch = int(ck["epoch"])
        history = list(ck["history"])
        best_score = float(ck["best_score"])
        meta["train_seconds"] = float(ck["meta"]["train_seconds"])
        meta["resumed_at"] = [*ck["meta"].get("resumed_at", []), start_epoch]
        print(f"resumed {ck_path} after epoch {start_epoch}", file=sys.stderr)
    parity = val_np[np.arange(PARITY_N) % len(val_np)]

    train_t = torch.tensor(train_np, dtype=torch.float32)
    val_t = torch.tensor(val_np, dtype=torch.float32)
    for epoch in range(start_epoch, a.epochs):
        t = time.monotonic()
        losses = trainer.epoch(train_t, epoch)
        secs = time.monotonic() - t
        ev = trainer.evaluate(val_t)
        meta["train_seconds"] += secs
        row = {"epoch": epoch + 1, **losses, **ev, "seconds": secs}
        history.append(row)
        with open(log_path, "a") as f:
            f.write(json.dumps(row) + "\n")
        # Selected on the point prediction (the error of the mean of the samples).
        score = float(np.mean(ev["val_ade_mean"]))
        improved = score < best_score  # NaN never improves
        best_score = score if improved else best_score
        print(
            f"epoch {epoch + 1}/{a.epochs} ({secs:.1f} s): d {losses['d_loss']:.3f}"
            f" g_adv {losses['g_adv']:.3f} l2 {losses['g_l2']:.4f}"
            f" | val ADE of the mean of {VAL_SAMPLES} {_fmt(ev['val_ade_mean'])}"
            f" (mean {score:.3f}) | single {_fmt(ev['val_ade_single'])}"
            f" | coverage90 {_fmt(ev['val_coverage90'])}{' *' if improved else ''}",
            file=sys.stderr,
        )
        state = {
            "format": CHECKPOINT_FORMAT,
            "config": cfg.to_json(),
            "normalization": norm.to_json(),
            "options": asdict(opts),
            "epoch": epoch + 1,
            "generator": trainer.g.state_dict(),
            "discriminator": trainer.d.state_dict(),
            "opt_g": trainer.opt_g.state_dict(),
            "opt_d": trainer.opt_d.state_dict(),
            "meta": meta,
            "history": history,
            "best_score": best_score,
            "parity_traj": parity.tolist(),
        }
        _save(ck_path, state)
        if improved:
            _save(best_path, state)
    if not ck_path.exists():
        raise SystemExit("no epoch was trained, so there is no checkpoint to export")
    if a.no_export:
        return 0
    from touchdown_models.export import export

    # GAN training is not monotone (the adversarial term can undo the L2 fit), so by default the
    # epoch with the lowest mean validation ADE is exported; the card says which one.
    src = best_path if a.export_from == "best" and best_path.exists() else ck_path
    chosen: dict[str, Any] = torch.load(src, weights_only=True)
    total = len(history)
    chosen["meta"]["selected"] = f"epoch {chosen['epoch']} of {total}" + (
        ", the lowest mean validation ADE" if src == best_path else ", the last"
    )
    _save(src, chosen)
    for p in export(src, a.export_dir or a.out):
        print(f"wrote {p} ({p.stat().st_size} bytes)", file=sys.stderr)
    print(
        f"exported {chosen['meta']['selected']}: val ADE of the mean of {VAL_SAMPLES}"
        f" {_fmt(chosen['history'][-1]['val_ade_mean'])}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
