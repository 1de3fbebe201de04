"""The outside reference for `touchdown fit gmr --reg-kind isotropic`: scikit-learn's
GaussianMixture (full covariances) with reg_covar = reg x the mean variance over dimensions,
started from the given means and run to convergence. If touchdown's fit adds the same
regularisation, its result is already a fixed point of scikit-learn's EM, and the two agree.

Input (argv[1], JSON): {"data": [[...]] (samples x dims), "reg": float, "means_init": [[...]]}.
Output (stdout, JSON): {"reg_covar": float, "priors": [...], "means": [[...]],
"covariances": [[[...]]], "converged": bool}.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.mixture import GaussianMixture


def main() -> int:
    spec: dict[str, Any] = json.loads(Path(sys.argv[1]).read_text())
    x = np.array(spec["data"])
    means_init = np.array(spec["means_init"])
    # Population variance (ddof 0), the share's base in touchdown's fit.
    reg_covar = float(spec["reg"]) * float(x.var(axis=0).mean())
    gm = GaussianMixture(
        n_components=len(means_init),
        covariance_type="full",
        reg_covar=reg_covar,
        means_init=means_init,
        tol=1e-12,
        max_iter=1000,
        random_state=0,
    ).fit(x)
    json.dump(
        {
            "reg_covar": reg_covar,
            "priors": gm.weights_.tolist(),
            "means": gm.means_.tolist(),
            "covariances": gm.covariances_.tolist(),
            "converged": bool(gm.converged_),
        },
        sys.stdout,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
