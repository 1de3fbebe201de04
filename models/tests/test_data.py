"""The Python loaders reproduce the Rust pipeline's resampling exactly."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from touchdown_models.data import (
    Resampler,
    read_flights,
    read_windows,
    secs_to_ns,
    trajectories,
)

ROOT = Path(__file__).resolve().parents[2]
VECTORS = ROOT / "tests" / "fixtures" / "resample_vectors.json"


def test_rounding_matches_rust() -> None:
    assert secs_to_ns(0.0000000025) == 3  # half away from zero, not to even
    assert secs_to_ns(-0.0000000025) == -3
    assert secs_to_ns(1.5) == 1_500_000_000


def test_resampler_matches_the_rust_vectors() -> None:
    cases = json.loads(VECTORS.read_text())["resampler"]
    assert len(cases) >= 3
    for case in cases:
        r = Resampler(case["dt"], case["max_gap"])
        got: list[list[float]] = []
        resets = 0
        for t_ns, *xyz in case["samples"]:
            # JSON has no NaN: the vectors write null for it.
            x, y, z = (math.nan if v is None else float(v) for v in xyz)
            out = r.push(int(t_ns), (x, y, z))
            if out is None:
                continue
            resets += out[0]
            got.extend([float(g), *q] for g, q in out[1])
        assert resets == case["resets"], case["name"]
        assert got == case["points"], case["name"]  # bit for bit


def test_trajectories_match_the_rust_vectors() -> None:
    spec = json.loads(VECTORS.read_text())["trajectories"]
    flights = read_flights(ROOT / spec["log"])
    samples = flights[spec["flight"]][: spec["rows"]]
    t = trajectories(samples, spec["dt"], spec["max_gap"])
    want = np.array(spec["trajectories"])
    assert t.shape == want.shape
    assert np.array_equal(t, want)


def test_window_files_load_as_20_points() -> None:
    path = ROOT.parent / "shared" / "data" / "vertical" / "val.csv"
    w = read_windows(path)
    assert w.shape == (300, 20, 3)


def test_bad_window_files_are_refused(tmp_path: Path) -> None:
    p = tmp_path / "w.csv"
    p.write_text("traj_id,step,x,y,z\n0,0,1,2,3\n")
    with pytest.raises(ValueError, match="steps 0..19"):
        read_windows(p)
