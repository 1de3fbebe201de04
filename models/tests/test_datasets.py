"""Window-file detection and the split by flight agree with the Rust side's.

`tests/fixtures/dataset_vectors.json` records what the Rust code decides (`is_window_file` and
the `--data` checks of `touchdown fit gmr`, `touchdown::dataset::split_by_flight`); the Rust test
suite checks that it still does. The split's shuffle is Rust's own (`rand` on ChaCha8): Python
draws its flights from NumPy, so it must match the recorded flights only if its `SPLIT_RNG` is
the one the vectors name; what the two share (the sorted distinct flights, how many are held
out, the partition of the trajectories) is checked whatever the generator.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from touchdown_models.datasets import (
    SPLIT_RNG,
    data_kind,
    is_window_file,
    n_validation_flights,
    split_by_flight,
)

ROOT = Path(__file__).resolve().parents[2]
VECTORS = json.loads((ROOT / "tests" / "fixtures" / "dataset_vectors.json").read_text())


def _write_files(tmp_path: Path) -> dict[str, Path]:
    """The detection cases' files (a case with neither text nor hex has no file)."""
    paths: dict[str, Path] = {}
    for case in VECTORS["window_files"]:
        p = tmp_path / case["file"]
        if "text" in case:
            p.write_bytes(case["text"].encode("utf-8"))
        elif "hex" in case:
            p.write_bytes(bytes.fromhex(case["hex"]))
        paths[case["file"]] = p
    return paths


def test_window_files_are_detected_as_rust_detects_them(tmp_path: Path) -> None:
    cases = VECTORS["window_files"]
    assert len(cases) >= 10 and len({c["file"] for c in cases}) == len(cases)
    paths = _write_files(tmp_path)
    for case in cases:
        path = paths[case["file"]]
        if case["window_file"] is None:
            with pytest.raises((OSError, UnicodeDecodeError)):
                is_window_file(path)
        else:
            assert is_window_file(path) == case["window_file"], case["name"]


def test_data_kinds_are_decided_as_rust_decides_them(tmp_path: Path) -> None:
    paths = _write_files(tmp_path)
    for case in VECTORS["data_kind"]:
        files = [paths[f] for f in case["files"]]
        if case["kind"] == "mixed":
            with pytest.raises(ValueError, match="mixes window files and flight logs"):
                data_kind(files)
        elif case["kind"] == "error":
            with pytest.raises((OSError, UnicodeDecodeError)):
                data_kind(files)
        else:
            assert data_kind(files) == case["kind"], case["name"]


def _partition(flights: list[str], val: set[str]) -> tuple[list[int], list[int]]:
    return (
        [i for i, f in enumerate(flights) if f not in val],
        [i for i, f in enumerate(flights) if f in val],
    )


def test_split_by_flight_holds_out_what_rust_does() -> None:
    spec: dict[str, Any] = VECTORS["split_by_flight"]
    same_rng = spec["rng"] == SPLIT_RNG
    assert not same_rng  # NumPy's permutation, not rand's ChaCha8 shuffle: see the module doc
    assert len(spec["cases"]) >= 8
    for case in spec["cases"]:
        name, flights = case["name"], case["flights"]
        distinct = sorted(set(flights))
        assert distinct == case["distinct"], name
        n_val = n_validation_flights(len(distinct), case["val_fraction"])
        assert n_val == case["n_val"], name
        # Rust's recorded split is one of this shape: its partition of the trajectories follows
        # its flights, and it holds out n_val of them (all there are, if fewer).
        want_vf = case["val_flights"]
        assert want_vf == sorted(want_vf) and set(want_vf) <= set(distinct), name
        assert len(want_vf) == min(n_val, len(distinct)), name
        assert list(_partition(flights, set(want_vf))) == [case["train"], case["val"]], name
        # And so is this one.
        tr, va, vf = split_by_flight(flights, case["val_fraction"], case["seed"])
        assert vf == sorted(vf) and len(vf) == len(want_vf), name
        assert [tr.tolist(), va.tolist()] == list(_partition(flights, set(vf))), name
        assert tr.dtype == va.dtype == np.int64
        if same_rng:
            assert (vf, tr.tolist(), va.tolist()) == (want_vf, case["train"], case["val"]), name


def test_the_validation_count_rounds_half_away_from_zero() -> None:
    # As Rust's f64::round; Python's round() would give 2 for 2.5.
    assert [n_validation_flights(n, 0.25) for n in (2, 6, 10, 14)] == [1, 2, 3, 4]
    assert n_validation_flights(5, 0.5) == 3
    assert n_validation_flights(2, 0.9) == 1  # one flight is left for training
    assert n_validation_flights(1, 0.2) == 1  # a single flight is held out
    assert n_validation_flights(3000, 0.2) == 600
