"""The outside reference for touchdown's GMR: conditions the same mixture with the Python `gmr`
package (Fabisch) and prints its conditional weights, means and covariances.

Input (argv[1], JSON): {"priors": [...], "means": [[...]], "covariances": [[[...]]],
"dx": int, "xs": [[...]]}. Output (stdout, JSON): a list, per x, of
{"weights": [...], "means": [[...]], "covariances": [[[...]]], "mean": [...]}.
"""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np
from gmr import GMM


def main() -> int:
    spec: dict[str, Any] = json.loads(open(sys.argv[1]).read())
    gmm = GMM(
        n_components=len(spec["priors"]),
        priors=np.array(spec["priors"]),
        means=np.array(spec["means"]),
        covariances=np.array(spec["covariances"]),
    )
    idx = np.arange(spec["dx"])
    out = []
    for x in spec["xs"]:
        c = gmm.condition(idx, np.array(x))
        mean = gmm.predict(idx, np.array([x]))[0]
        out.append(
            {
                "weights": c.priors.tolist(),
                "means": c.means.tolist(),
                "covariances": c.covariances.tolist(),
                "mean": mean.tolist(),
            }
        )
    json.dump(out, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
