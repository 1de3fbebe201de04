"""Training datasets: 20-point trajectories from window files or raw flight logs, each labelled
with the flight it came from, and their split by flight into training and validation.

The twins on the Rust side are `is_window_file` and the `--data` checks of `touchdown fit gmr`
(`src/commands.rs`) and `touchdown::dataset` (`src/dataset.rs`). `tests/fixtures/
dataset_vectors.json` records what the Rust code decides, and `models/tests/test_datasets.py`
holds this module to it.

Data are split by flight, never by window (windows of one flight are near-duplicates), the way
`touchdown fit gmr` splits: a seeded shuffle of the sorted distinct flights, round(n *
val_fraction) of them (half away from zero, at least one, and at least one left for training
when there are two or more) held out. The shuffle differs: Rust's is `rand`'s Fisher-Yates on
ChaCha8, this one NumPy's permutation (see `SPLIT_RNG`), so for one seed the two hold out the
same number of flights, but not the same ones.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from touchdown_models.data import HORIZON, read_flights, read_windows, trajectories

# "windows": the paper's window files (`traj_id,step,x,y,z`); "flights": raw flight logs
# (`flight_id,t,x,y,z`), resampled here.
DataKind = Literal["windows", "flights"]
# The generator behind `split_by_flight`'s shuffle; the vectors name Rust's.
SPLIT_RNG = "numpy.random.default_rng(seed).permutation"
# What Rust's `str::trim_start` removes: the Unicode White_Space characters. (`str.strip()` also
# removes U+001C..U+001F, which are not.)
_WHITE_SPACE = (
    "\t\n\x0b\x0c\r \x85\xa0\u1680\u2000\u2001\u2002\u2003\u2004\u2005\u2006\u2007\u2008"
    "\u2009\u200a\u2028\u2029\u202f\u205f\u3000"
)


@dataclass
class Dataset:
    """20-point trajectories, each labelled with the flight it came from."""

    trajs: npt.NDArray[np.float64]
    flights: list[str]
    files: list[str]
    kind: DataKind
    dt: float | None


def is_window_file(path: Path) -> bool:
    """Is this a window file rather than a flight log? As `touchdown fit gmr` decides: a
    `.parquet` file is a flight log; otherwise the file must be UTF-8 (UnicodeDecodeError if
    not), and it is a window file if its first line (up to the first "\\n") starts with
    `traj_id` after leading white space."""
    if path.suffix == ".parquet":
        return False
    first = path.read_bytes().decode("utf-8").split("\n", 1)[0]
    return first.lstrip(_WHITE_SPACE).startswith("traj_id")


def data_kind(paths: Sequence[Path]) -> DataKind:
    """The kind of all of `paths`, which must not mix window files and flight logs."""
    if not paths:
        raise ValueError("no --data")
    kinds = [is_window_file(p) for p in paths]
    if any(kinds) and not all(kinds):
        raise ValueError("--data mixes window files and flight logs")
    return "windows" if all(kinds) else "flights"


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
    kind = data_kind(paths)
    skip = set(exclude)
    chunks: list[npt.NDArray[np.float64]] = []
    labels: list[str] = []
    if kind == "windows":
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


def n_validation_flights(n_flights: int, val_fraction: float) -> int:
    """How many of n distinct flights are held out: round(n * val_fraction), half away from zero
    (Rust's f64::round, not Python's round to even), at least 1 and at most max(n - 1, 1)."""
    x = n_flights * val_fraction
    r = math.floor(x)
    rounded = r + 1 if x - r >= 0.5 else r
    return min(max(rounded, 1), max(n_flights - 1, 1))


def split_by_flight(
    flights: Sequence[str], val_fraction: float, seed: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], list[str]]:
    """(train indices, val indices, sorted validation flights)."""
    distinct = sorted(set(flights))
    order = np.random.default_rng(seed).permutation(len(distinct))
    n_val = n_validation_flights(len(distinct), val_fraction)
    val = {distinct[i] for i in order[:n_val]}
    is_val = np.array([f in val for f in flights], dtype=bool)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val), sorted(val)


def subsample(
    idx: npt.NDArray[np.int64], max_train: int | None, seed: int
) -> npt.NDArray[np.int64]:
    """At most `max_train` of `idx`, a seeded subset in their order (`--max-train`)."""
    if max_train is None or len(idx) <= max_train:
        return idx
    pick = np.random.default_rng(seed + 1).choice(len(idx), max_train, replace=False)
    return idx[np.sort(pick)]
