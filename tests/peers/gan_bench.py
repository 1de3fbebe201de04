"""The naive way, for `touchdown bench gan`: ONNX Runtime from Python (one thread) running the
full generator once per noise sample, K times for each batch of windows. Prints
{"<batch>": seconds_per_window}."""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections import defaultdict

import numpy as np
import onnxruntime as ort


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("generator")
    ap.add_argument("data")
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--batch", default="1,64,1024")
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    s = ort.InferenceSession(a.generator, so, providers=["CPUExecutionProvider"])
    d = int(s.get_inputs()[1].shape[1])
    rows: dict[int, list[list[float]]] = defaultdict(list)
    with open(a.data) as f:
        for r in csv.DictReader(f):
            if int(r["step"]) < 10:
                rows[int(r["traj_id"])].append([float(r["x"]), float(r["y"]), float(r["z"])])
    obs = np.array([rows[k] for k in sorted(rows)], dtype=np.float32)
    rng = np.random.default_rng(0)
    out: dict[str, float] = {}
    for b in [int(v) for v in a.batch.split(",")]:
        n = max(b, 2048 // b * b) if b > 1 else 256
        x = np.array([obs[i % len(obs)] for i in range(n)], dtype=np.float32)
        times = []
        for _ in range(a.repeat):
            t = time.perf_counter()
            for i in range(0, n, b):
                for _ in range(a.samples):
                    z = rng.standard_normal((len(x[i : i + b]), d)).astype(np.float32)
                    s.run(None, {"obs": x[i : i + b], "z": z})
            times.append((time.perf_counter() - t) / n)
        out[str(b)] = sorted(times)[len(times) // 2]
    json.dump(out, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
