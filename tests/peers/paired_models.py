"""Paired per-point error differences between two models of one run: the run's Parquet `error`
table (a `touchdown run` output directory), joined on (vehicle, window_seq, t_last_ns), B minus
A, mean +- standard error over windows and over vehicles. The computation of
tests/peers/paired_errors.py, which compares one model between two runs.

    .venv/bin/python tests/peers/paired_models.py RUN MODEL_A MODEL_B
"""

from __future__ import annotations

import sys

import duckdb
import numpy as np
from numpy.typing import NDArray


def se(v: NDArray[np.float64]) -> float:
    return float(v.std(ddof=1) / np.sqrt(len(v)))


def main() -> int:
    run, a, b = sys.argv[1], sys.argv[2], sys.argv[3]

    def side(model: str) -> str:
        return (
            "select vehicle, window_seq, t_last_ns, errors "
            f"from read_parquet('{run}/error/**/*.parquet', hive_partitioning = true) "
            f"where model = '{model}' and outcome = 'evaluated'"
        )

    rows = duckdb.execute(
        f"select x.vehicle, x.errors, y.errors from ({side(a)}) x join ({side(b)}) y "
        "using (vehicle, window_seq, t_last_ns)"
    ).fetchall()
    if not rows:
        print(f"no window of both {a} and {b} in {run}", file=sys.stderr)
        return 1
    vehicles = np.array([r[0] for r in rows])
    ea = np.array([r[1] for r in rows], dtype=np.float64)
    eb = np.array([r[2] for r in rows], dtype=np.float64)
    d = eb - ea
    print(
        f"{len(rows)} windows in both; ADE {a} {ea.mean():.5f}, {b} {eb.mean():.5f}; {b} minus {a}:"
    )
    for name, v in [
        *((f"point {k + 1}", d[:, k]) for k in range(d.shape[1])),
        ("ADE", d.mean(axis=1)),
    ]:
        per_vehicle = np.array([v[vehicles == u].mean() for u in np.unique(vehicles)])
        print(
            f"{name}: {v.mean():+.5f} ± {se(v):.5f} over windows, "
            f"± {se(per_vehicle):.5f} over {len(per_vehicle)} vehicles"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
