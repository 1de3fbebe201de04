"""Times the Python `gmr` package's predict on a touchdown GMR model file and the observed halves
of a window file, per window, for each batch size; prints {"<batch>": seconds_per_window}."""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections import defaultdict

import numpy as np
import numpy.typing as npt
from gmr import GMM


def features(obs: npt.NDArray[np.float64], convention: str) -> npt.NDArray[np.float64]:
    """The model's x: the observed points, or the first 9 relative to the last."""
    if convention == "absolute":
        return obs.reshape(len(obs), -1)
    rel: npt.NDArray[np.float64] = obs[:, :9, :] - obs[:, 9:10, :]
    return rel.reshape(len(obs), -1)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("data")
    ap.add_argument("--batch", default="1,64,1024")
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    m = json.load(open(a.model))
    d = len(m["means"][0])
    gmm = GMM(
        n_components=m["components"],
        priors=np.array(m["priors"]),
        means=np.array(m["means"]),
        covariances=np.array(m["covariances"]).reshape(-1, d, d),
    )
    rows: dict[int, list[list[float]]] = defaultdict(list)
    with open(a.data) as f:
        for r in csv.DictReader(f):
            if int(r["step"]) < 10:
                rows[int(r["traj_id"])].append([float(r["x"]), float(r["y"]), float(r["z"])])
    obs = np.array([rows[k] for k in sorted(rows)])
    x = features(obs, m["convention"])
    idx = np.arange(x.shape[1])
    out: dict[str, float] = {}
    for b in [int(v) for v in a.batch.split(",")]:
        # Single predictions are slow in gmr: fewer of them keep the run short.
        n = min(len(x), 64) if b == 1 else max(b, len(x) // b * b)
        inputs = np.array([x[i % len(x)] for i in range(n)])
        times = []
        for _ in range(a.repeat):
            t = time.perf_counter()
            for s in range(0, n, b):
                gmm.predict(idx, inputs[s : s + b])
            times.append((time.perf_counter() - t) / n)
        out[str(b)] = sorted(times)[len(times) // 2]
    json.dump(out, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
