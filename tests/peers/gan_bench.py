"""Python side of `touchdown bench gan`: the same windows, K noise samples each, one thread, run
four ways on the model directory's files, and what ONNX Runtime's graph optimiser does.

- `ort_naive`: ONNX Runtime, the full generator once per noise sample (K runs per batch).
- `ort_split`: ONNX Runtime, encoder once per batch, decoder once on K x batch (touchdown's way).
- `torch_naive`, `torch_split`: the same two in PyTorch eager, from `weights.pt` (skipped, with
  the reason, if the directory has none).
- `optimizer`: per graph optimisation level, the decoder's node count by op type after
  optimisation, and its median time for `--opt-batch` windows x K samples.

Prints one JSON object; times are seconds a window (medians of --repeat runs).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import tempfile
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import onnx
import onnxruntime as ort

F32 = npt.NDArray[np.float32]


def session(path: Path, level: ort.GraphOptimizationLevel | None = None, save: str = "") -> Any:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    if level is not None:
        so.graph_optimization_level = level
    if save:
        so.optimized_model_filepath = save
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def read_obs(path: Path) -> F32:
    rows: dict[int, list[list[float]]] = defaultdict(list)
    with open(path) as f:
        for r in csv.DictReader(f):
            if int(r["step"]) < 10:
                rows[int(r["traj_id"])].append([float(r["x"]), float(r["y"]), float(r["z"])])
    return np.array([rows[k] for k in sorted(rows)], dtype=np.float32)


def median_per_window(run: Callable[[F32], object], x: F32, b: int, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        for i in range(0, len(x), b):
            run(x[i : i + b])
        times.append((time.perf_counter() - t) / len(x))
    return sorted(times)[len(times) // 2]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("model", type=Path, help="model directory (generator/encoder/decoder.onnx)")
    ap.add_argument("data", type=Path)
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--batch", default="1,64,1024")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--opt-batch", type=int, default=64)
    a = ap.parse_args()
    k = a.samples
    gen = session(a.model / "generator.onnx")
    enc = session(a.model / "encoder.onnx")
    dec = session(a.model / "decoder.onnx")
    d = int(gen.get_inputs()[1].shape[1])
    obs = read_obs(a.data)
    rng = np.random.default_rng(0)
    enc_out = [o.name for o in enc.get_outputs()]

    def ort_naive(x: F32) -> object:
        for _ in range(k):
            z = rng.standard_normal((len(x), d)).astype(np.float32)
            gen.run(None, {"obs": x, "z": z})
        return None

    def split_with(dec_sess: Any) -> Callable[[F32], object]:
        def run(x: F32) -> object:
            state = enc.run(None, {"obs": x})
            feeds = {n: np.repeat(v, k, axis=0) for n, v in zip(enc_out, state, strict=True)}
            feeds["z"] = rng.standard_normal((len(x) * k, d)).astype(np.float32)
            return dec_sess.run(None, feeds)

        return run

    runners: dict[str, Callable[[F32], object]] = {
        "ort_naive": ort_naive,
        "ort_split": split_with(dec),
    }
    out: dict[str, Any] = {}
    weights = a.model / "weights.pt"
    if weights.is_file():
        import torch
        from touchdown_models.export import load_generator

        torch.set_num_threads(1)
        g = load_generator(weights)

        @torch.no_grad()
        def torch_naive(x: F32) -> object:
            t = torch.from_numpy(x)
            for _ in range(k):
                g(t, torch.randn(len(x), d))
            return None

        @torch.no_grad()
        def torch_split(x: F32) -> object:
            h, last, disp = g.encode(torch.from_numpy(x))
            return g.decode(
                h.repeat_interleave(k, 0),
                last.repeat_interleave(k, 0),
                disp.repeat_interleave(k, 0),
                torch.randn(len(x) * k, d),
            )

        runners["torch_naive"] = torch_naive
        runners["torch_split"] = torch_split
    else:
        out["torch_skipped"] = f"{weights} not found"
    for b in [int(v) for v in a.batch.split(",")]:
        n = max(b, 2048 // b * b) if b > 1 else 256
        x = np.array([obs[i % len(obs)] for i in range(n)], dtype=np.float32)
        for name, run in runners.items():
            # The naive ways are K times slower: fewer windows keep the run short.
            xs = x if "split" in name or b > 1 else x[:64]
            out.setdefault(name, {})[str(b)] = median_per_window(run, xs, b, a.repeat)

    levels = {
        "disable_all": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
        "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
        "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
        "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    }
    x = np.array([obs[i % len(obs)] for i in range(4 * a.opt_batch)], dtype=np.float32)
    opt: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, level in levels.items():
            saved = os.path.join(tmp, f"{name}.onnx")
            s = session(a.model / "decoder.onnx", level, saved)
            nodes = Counter(n.op_type for n in onnx.load(saved).graph.node)
            opt[name] = {
                "nodes": sum(nodes.values()),
                "ops": dict(nodes.most_common()),
                "seconds_per_window": median_per_window(split_with(s), x, a.opt_batch, a.repeat),
            }
    out["optimizer"] = opt
    json.dump(out, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
