"""Paired per-point error differences on the same windows, from Parquet `error` tables (a
`touchdown run` output directory), joined on (vehicle, window_seq, t_last_ns), B minus A, mean
+- standard error over windows and over vehicles: of one model between two runs, or (with
`--models`) between two models of one run.

    .venv/bin/python tests/peers/paired_errors.py RUN_A RUN_B MODEL
    .venv/bin/python tests/peers/paired_errors.py --models RUN MODEL_A MODEL_B
"""

from __future__ import annotations

import sys

import duckdb
import numpy as np
from numpy.typing import NDArray


def se(v: NDArray[np.float64]) -> float:
    return float(v.std(ddof=1) / np.sqrt(len(v)))


def side(run: str, model: str) -> str:
    return (
        "select vehicle, window_seq, t_last_ns, errors "
        f"from read_parquet('{run}/error/**/*.parquet', hive_partitioning = true) "
        f"where model = '{model}' and outcome = 'evaluated'"
    )


def paired(a: tuple[str, str], b: tuple[str, str], names: tuple[str, str]) -> int:
    """Prints B minus A for the (run, model) sides `a` and `b`, labelled `names`."""
    rows = duckdb.execute(
        f"select x.vehicle, x.errors, y.errors from ({side(*a)}) x join ({side(*b)}) y "
        "using (vehicle, window_seq, t_last_ns)"
    ).fetchall()
    if not rows:
        print(f"no window in both {a} and {b}", file=sys.stderr)
        return 1
    vehicles = np.array([r[0] for r in rows])
    ea = np.array([r[1] for r in rows], dtype=np.float64)
    eb = np.array([r[2] for r in rows], dtype=np.float64)
    d = eb - ea
    na, nb = names
    ade = f"ADE {na} {ea.mean():.5f}, {nb} {eb.mean():.5f}"
    print(f"{len(rows)} windows in both; {ade}; {nb} minus {na}:")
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


def main() -> int:
    if sys.argv[1] == "--models":
        run, a, b = sys.argv[2], sys.argv[3], sys.argv[4]
        return paired((run, a), (run, b), (a, b))
    ra, rb, model = sys.argv[1], sys.argv[2], sys.argv[3]
    return paired((ra, model), (rb, model), ("A", "B"))


if __name__ == "__main__":
    sys.exit(main())
