"""The training checkpoint (`touchdown.gan.checkpoint.v1`): what `train` writes after every epoch
(`checkpoint.pt`, and `best.pt` for the best one), `calibrate` rewrites with noise gains and
`export` turns into ONNX graphs.

On disk it is a plain dict of tensors, lists, strings and numbers, so `torch.load(...,
weights_only=True)` reads it; `Checkpoint` is that dict's type.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, NotRequired, TypedDict, cast

import torch
from torch import Tensor

from touchdown_models.datasets import DataKind
from touchdown_models.trainer import Evaluation

CHECKPOINT_FORMAT = "touchdown.gan.checkpoint.v1"


class Split(TypedDict):
    text: str
    val_flights: list[str]


class Calibration(TypedDict):
    """Written by `touchdown_models.calibrate`: one noise gain per decoder step."""

    gains: list[float]
    coverage_before: list[float]
    coverage_after: list[float]
    samples: int
    target: float
    tolerance: float
    windows: int
    # The checkpoint it was made from and the noise seed: what the model card's reproduce
    # lines need (absent from calibrations made before they were recorded).
    checkpoint: NotRequired[str]
    seed: NotRequired[int]


class Meta(TypedDict):
    """Where the checkpoint's data came from, how it was split and trained."""

    dataset: list[str]
    kind: DataKind
    index: str | None
    dt: float | None
    max_gap: float | None  # None for window files
    stride: int
    exclude_flights: list[str]
    split: Split
    n_train: int
    n_val: int
    n_train_flights: int
    argv: list[str]
    code_version: str
    train_seconds: float
    resumed_at: NotRequired[list[int]]  # the epochs after which the run was resumed
    selected: NotRequired[str]  # which epoch an export took, e.g. "epoch 3 of 5, the last"
    calibration: NotRequired[Calibration]
    dt_declared_after_training: NotRequired[bool]  # `export --dt` on a window-file model


class EpochRow(Evaluation):
    """One line of `train_log.jsonl` and of the checkpoint's history: the epoch's mean losses,
    then its validation statistics."""

    epoch: int
    d_loss: float
    g_adv: float
    g_l2: float
    seconds: float


class Checkpoint(TypedDict):
    format: str
    config: dict[str, Any]  # GanConfig.to_json()
    normalization: dict[str, Any]  # Normalization.to_json()
    options: dict[str, Any]  # dataclasses.asdict(TrainOptions)
    epoch: int  # epochs trained
    generator: dict[str, Tensor]
    discriminator: dict[str, Tensor]
    opt_g: dict[str, Any]
    opt_d: dict[str, Any]
    meta: Meta
    history: list[EpochRow]
    best_score: float  # the lowest mean validation ADE of the mean so far
    parity_traj: list[list[list[float]]]  # [8, 20, 3]: the export's parity inputs


def save(path: Path, ck: Checkpoint) -> None:
    """Written beside and renamed, so a crash mid-save keeps the previous checkpoint."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save(ck, tmp)
    os.replace(tmp, path)


def load(path: Path) -> Checkpoint:
    """A checkpoint file; ValueError if it is not one."""
    ck = torch.load(path, weights_only=True)
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a {CHECKPOINT_FORMAT} checkpoint")
    return cast(Checkpoint, ck)
