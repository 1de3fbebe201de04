"""Per-step coverage of the 90% region of one model's samples in a `touchdown run` output
directory: the Parquet `prediction` table's samples joined with the `error` table's truth on
(vehicle, model, window_seq, t_last_ns), evaluated windows only. The statistic of `touchdown eval`
and `touchdown fit spread`: the truth nearer the samples' mean than the ceil(0.9 K)-th smallest
sample distance to it; ± the cluster-robust standard error over vehicles (each vehicle's windows
one cluster; src/predict/spread.rs `coverage`). For models whose coverage `touchdown eval` does
not measure (GMR's conditional samples).

    .venv/bin/python tests/peers/sample_coverage.py RUN MODEL
"""

from __future__ import annotations

import sys

import duckdb
import numpy as np
from numpy.typing import NDArray
from touchdown_models.data import HORIZON


def covered(samples: list[float], truth: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Per step, whether the truth (HORIZON x 3) lies in the 90% region of K flattened samples."""
    s = np.array(samples).reshape(-1, HORIZON, 3)
    k = s.shape[0]
    m = s.mean(axis=0)
    d = np.sort(np.linalg.norm(s - m, axis=2), axis=0)
    q = d[min(max(int(np.ceil(0.9 * k)), 1), k) - 1]
    out: NDArray[np.bool_] = np.linalg.norm(truth - m, axis=1) < q
    return out


def main() -> int:
    run, model = sys.argv[1], sys.argv[2]
    rows = duckdb.execute(f"""
select p.vehicle, p.samples, e.truth_x, e.truth_y, e.truth_z
from read_parquet('{run}/prediction/**/*.parquet', hive_partitioning = true) p
join read_parquet('{run}/error/**/*.parquet', hive_partitioning = true) e
  using (vehicle, model, window_seq, t_last_ns)
where p.model = '{model}' and e.outcome = 'evaluated' and p.samples is not null
""").fetchall()
    if not rows:
        print(f"no evaluated {model} predictions with samples in {run}", file=sys.stderr)
        return 1
    vehicles = np.array([r[0] for r in rows])
    cov = np.array(
        [covered(s, np.stack([tx, ty, tz], axis=1)) for _, s, tx, ty, tz in rows], dtype=float
    )
    k = len(rows[-1][1]) // (HORIZON * 3)
    n, us = len(cov), np.unique(vehicles)
    g = len(us)
    print(f"{model}: {n} windows, {g} vehicles, K = {k}")
    line = []
    for j in range(HORIZON):
        p = cov[:, j].mean()
        ss = sum((cov[vehicles == u, j].sum() - p * (vehicles == u).sum()) ** 2 for u in us)
        se = np.sqrt(ss / n**2 * g / (g - 1))
        line.append(f"{p:.2f}±{se:.2f}")
    print("| " + " | ".join(line) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
