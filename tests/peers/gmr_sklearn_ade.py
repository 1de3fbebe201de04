"""The well-tuned baseline of issue 15, run by hand (a minute or so a fit): scikit-learn's
GaussianMixture with full covariances and reg_covar in m^2, conditioned on the first 10 points
with the `gmr` package, scored by per-point displacement error on a window file.

    .venv/bin/python tests/peers/gmr_sklearn_ade.py TRAIN.csv VAL.csv K REG_COVAR [GMR_JSON]

With GMR_JSON (a `touchdown fit gmr` file), it fits on that file's training trajectories only
(the same split), else on all of TRAIN.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
from gmr import GMM
from numpy.typing import NDArray
from sklearn.mixture import GaussianMixture


def load(path: str) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Window ids and their 20 points as rows of 60 (x, y, z per point)."""
    a = np.loadtxt(path, delimiter=",", skiprows=1)
    ids = np.unique(a[:, 0]).astype(np.int64)
    rows = np.stack([a[a[:, 0] == i][:, 2:5] for i in ids])
    return ids, rows.reshape(len(ids), 60)


def main() -> int:
    train_path, val_path, k, reg = (
        sys.argv[1],
        sys.argv[2],
        int(sys.argv[3]),
        float(sys.argv[4]),
    )
    ids, train = load(train_path)
    _, val = load(val_path)
    if len(sys.argv) > 5:
        held = {
            int(f.removeprefix("traj-"))
            for f in json.loads(Path(sys.argv[5]).read_text())["training"]["val_flights"]
        }
        train = train[[int(i) not in held for i in ids]]
    t = time.time()
    sk = GaussianMixture(
        k, covariance_type="full", reg_covar=reg, random_state=0, max_iter=500
    ).fit(train)
    g = GMM(n_components=k, priors=sk.weights_, means=sk.means_, covariances=sk.covariances_)
    pred = g.predict(np.arange(30), val[:, :30]).reshape(-1, 10, 3)
    err = np.linalg.norm(pred - val[:, 30:].reshape(-1, 10, 3), axis=2)
    per_point = " ".join(f"{e:.2f}" for e in err.mean(axis=0))
    print(
        f"fitted on {len(train)}: k={k} reg_covar={reg} m2, {time.time() - t:.0f} s, "
        f"converged {sk.converged_}; val ADE {err.mean():.4f}; per point {per_point}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
