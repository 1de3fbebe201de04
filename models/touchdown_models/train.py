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
import json
import math
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

from touchdown_models import checkpoint
from touchdown_models.checkpoint import CHECKPOINT_FORMAT, Checkpoint, EpochRow, Meta
from touchdown_models.datasets import (
    Dataset,
    is_window_file,
    load_dataset,
    split_by_flight,
    subsample,
)
from touchdown_models.gan import INJECTIONS, MODES, GanConfig, Normalization
from touchdown_models.losses import (
    AUGMENTS,
    ENERGY_WEIGHTS,
    FAKE,
    LOSSES,
    REAL,
    dihedral,
    energy_score,
    step_weights,
)
from touchdown_models.trainer import (
    LR_DECAYS,
    VAL_SAMPLES,
    Trainer,
    TrainOptions,
    coverage90,
    seed_everything,
)

# What this module held before it was split into datasets, losses, trainer and checkpoint: still
# importable from here.
__all__ = [
    "AUGMENTS",
    "CHECKPOINT_FORMAT",
    "FAKE",
    "LOSSES",
    "PARITY_N",
    "REAL",
    "REPO",
    "VAL_SAMPLES",
    "Dataset",
    "TrainOptions",
    "Trainer",
    "code_version",
    "coverage90",
    "dihedral",
    "energy_score",
    "is_window_file",
    "load_dataset",
    "main",
    "parse_args",
    "seed_everything",
    "split_by_flight",
    "step_weights",
]

PARITY_N = 8
REPO = Path(__file__).resolve().parents[2]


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
        choices=ENERGY_WEIGHTS,
        default="uniform",
        help="per step: 1, 1/k, 1/k^2 or k",
    )
    ap.add_argument("--augment", choices=AUGMENTS, default="none", help="training symmetries")
    ap.add_argument("--lr-decay", choices=LR_DECAYS, default="cosine")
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


def gan_config(a: argparse.Namespace) -> GanConfig:
    """The networks' sizes and options of a fresh run."""
    noise_scale = (
        a.noise_scale if a.noise_scale is not None else (10.0 if a.mode == "paper" else 1.0)
    )
    return GanConfig(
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


def train_options(a: argparse.Namespace) -> TrainOptions:
    """The training options of a fresh run."""
    return TrainOptions(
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


@dataclass
class TrainVal:
    """The dataset split by flight, and the training part capped by --max-train."""

    train: npt.NDArray[np.float64]
    val: npt.NDArray[np.float64]
    val_flights: list[str]
    n_train_all: int  # before --max-train
    n_train_flights: int


def split_dataset(ds: Dataset, val_fraction: float, seed: int, max_train: int | None) -> TrainVal:
    tr_idx, va_idx, val_flights = split_by_flight(ds.flights, val_fraction, seed)
    if len(tr_idx) == 0 or len(va_idx) == 0:
        raise SystemExit("the split left no training or no validation trajectories")
    n_train_all = len(tr_idx)
    tr_idx = subsample(tr_idx, max_train, seed)
    n_train_flights = len({ds.flights[i] for i in tr_idx})
    return TrainVal(ds.trajs[tr_idx], ds.trajs[va_idx], val_flights, n_train_all, n_train_flights)


def resumable(path: Path, split: TrainVal, epochs: int) -> Checkpoint:
    """The checkpoint to continue, refused unless this command's data, split and schedule match."""
    try:
        ck = checkpoint.load(path)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    if ck["meta"]["split"]["val_flights"] != split.val_flights or ck["meta"]["n_train"] != len(
        split.train
    ):
        raise SystemExit(f"{path}: its data or split differ from this command's")
    opts = ck["options"]
    if opts["lr_decay"] == "cosine" and opts["epochs"] != epochs:
        raise SystemExit(
            f"{path}: its cosine schedule spans {opts['epochs']} epochs; resume it with"
            f" --epochs {opts['epochs']} (the rate depends on the total)"
        )
    return ck


def run_meta(
    a: argparse.Namespace,
    argv: Sequence[str] | None,
    ds: Dataset,
    split: TrainVal,
    exclude: list[str],
) -> Meta:
    """The checkpoint's record of the data, the split and the command."""
    if a.index is not None:
        split_text = "by source flight (windows_index.csv)"
    elif ds.kind == "windows":
        split_text = "by trajectory (each window is its own flight)"
    else:
        split_text = "by flight"
    split_text += f", {len(split.val_flights)} of {len(set(ds.flights))} held out, seed {a.seed}"
    if len(split.train) < split.n_train_all:
        split_text += (
            f"; {len(split.train)} of {split.n_train_all} training trajectories (--max-train)"
        )
    return {
        "dataset": ds.files,
        "kind": ds.kind,
        "index": None if a.index is None else str(a.index),
        "dt": ds.dt,
        "max_gap": a.max_gap if ds.kind == "flights" else None,
        "stride": a.stride,
        "exclude_flights": exclude,
        "split": {"text": split_text, "val_flights": split.val_flights},
        "n_train": len(split.train),
        "n_val": len(split.val),
        "n_train_flights": split.n_train_flights,
        "argv": [
            "python",
            "-m",
            "touchdown_models.train",
            *(sys.argv[1:] if argv is None else argv),
        ],
        "code_version": code_version(),
        "train_seconds": 0.0,
    }


def fit(
    trainer: Trainer,
    split: TrainVal,
    meta: Meta,
    out: Path,
    epochs: int,
    resume_from: Checkpoint | None,
) -> list[EpochRow]:
    """Trains to `epochs`, from scratch or from `resume_from`: after every epoch the log gets a
    line, OUT/checkpoint.pt the state and OUT/best.pt too if the epoch is the best so far (the
    lowest mean validation ADE of the mean). Returns the history."""
    ck_path, best_path, log_path = out / "checkpoint.pt", out / "best.pt", out / "train_log.jsonl"
    history: list[EpochRow] = []
    start_epoch = 0
    best_score = math.inf
    if resume_from is None:
        log_path.unlink(missing_ok=True)  # a fresh run starts a fresh log
    else:
        ck = resume_from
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
    parity = split.val[np.arange(PARITY_N) % len(split.val)]

    train_t = torch.tensor(split.train, dtype=torch.float32)
    val_t = torch.tensor(split.val, dtype=torch.float32)
    for epoch in range(start_epoch, epochs):
        t = time.monotonic()
        losses = trainer.epoch(train_t, epoch)
        secs = time.monotonic() - t
        ev = trainer.evaluate(val_t)
        meta["train_seconds"] += secs
        row: EpochRow = {
            "epoch": epoch + 1,
            "d_loss": losses["d_loss"],
            "g_adv": losses["g_adv"],
            "g_l2": losses["g_l2"],
            **ev,
            "seconds": secs,
        }
        history.append(row)
        with open(log_path, "a") as f:
            f.write(json.dumps(row) + "\n")
        # Selected on the point prediction (the error of the mean of the samples).
        score = float(np.mean(ev["val_ade_mean"]))
        improved = score < best_score  # NaN never improves
        best_score = score if improved else best_score
        print(
            f"epoch {epoch + 1}/{epochs} ({secs:.1f} s): d {losses['d_loss']:.3f}"
            f" g_adv {losses['g_adv']:.3f} l2 {losses['g_l2']:.4f}"
            f" | val ADE of the mean of {VAL_SAMPLES} {_fmt(ev['val_ade_mean'])}"
            f" (mean {score:.3f}) | single {_fmt(ev['val_ade_single'])}"
            f" | coverage90 {_fmt(ev['val_coverage90'])}{' *' if improved else ''}",
            file=sys.stderr,
        )
        state: Checkpoint = {
            "format": CHECKPOINT_FORMAT,
            "config": trainer.cfg.to_json(),
            "normalization": trainer.norm.to_json(),
            "options": asdict(trainer.opts),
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
        checkpoint.save(ck_path, state)
        if improved:
            checkpoint.save(best_path, state)
    return history


def export_selected(out: Path, export_dir: Path | None, export_from: str, total: int) -> None:
    """Exports OUT/best.pt (or, with `export_from` "last" or no best, OUT/checkpoint.pt), after
    recording in it which epoch it is."""
    from touchdown_models.export import export

    ck_path, best_path = out / "checkpoint.pt", out / "best.pt"
    # GAN training is not monotone (the adversarial term can undo the L2 fit), so by default the
    # epoch with the lowest mean validation ADE is exported; the card says which one.
    src = best_path if export_from == "best" and best_path.exists() else ck_path
    chosen = checkpoint.load(src)
    chosen["meta"]["selected"] = f"epoch {chosen['epoch']} of {total}" + (
        ", the lowest mean validation ADE" if src == best_path else ", the last"
    )
    checkpoint.save(src, chosen)
    for p in export(src, export_dir or out):
        print(f"wrote {p} ({p.stat().st_size} bytes)", file=sys.stderr)
    print(
        f"exported {chosen['meta']['selected']}: val ADE of the mean of {VAL_SAMPLES}"
        f" {_fmt(chosen['history'][-1]['val_ade_mean'])}",
        file=sys.stderr,
    )


def main(argv: Sequence[str] | None = None) -> int:
    a = parse_args(argv)
    torch.set_num_threads(1)  # two threads stall on the shared 2-core machine
    exclude = [f for f in a.exclude_flights.split(",") if f]
    t0 = time.monotonic()
    ds = load_dataset(a.data, a.index, a.dt, a.max_gap, exclude, a.stride)
    split = split_dataset(ds, a.val_fraction, a.seed, a.max_train)
    print(
        f"{len(split.train)} training trajectories from {split.n_train_flights} flights"
        f" ({split.n_train_all} before --max-train), {len(split.val)} validation from"
        f" {len(split.val_flights)} flights; loaded in {time.monotonic() - t0:.1f} s",
        file=sys.stderr,
    )
    a.out.mkdir(parents=True, exist_ok=True)
    ck_path = a.out / "checkpoint.pt"  # the last epoch, to resume from

    ck = resumable(ck_path, split, a.epochs) if a.resume else None
    if ck is None:
        cfg, norm, opts = gan_config(a), Normalization.from_data(split.train), train_options(a)
    else:
        cfg = GanConfig.from_json(ck["config"])
        norm = Normalization.from_json(ck["normalization"])
        opts = TrainOptions(**ck["options"])
    trainer = Trainer(cfg, norm, opts)
    meta = run_meta(a, argv, ds, split, exclude)
    history = fit(trainer, split, meta, a.out, a.epochs, ck)
    if not ck_path.exists():
        raise SystemExit("no epoch was trained, so there is no checkpoint to export")
    if a.no_export:
        return 0
    export_selected(a.out, a.export_dir, a.export_from, len(history))
    return 0


if __name__ == "__main__":
    sys.exit(main())
