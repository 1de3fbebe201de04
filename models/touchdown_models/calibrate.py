"""Per-step noise calibration of a trained generator (per-step noise only).

The energy score fits the samples' spread only as well as the network can shape it: the
vertical model's last step came out too wide (its truth is a uniform box, and the model leaks
earlier steps' noise into it). This fits one gain per decoder step on that step's noise chunk so
that, on the checkpoint's own held-out training windows (never the paper's val files), the share
of truths nearer the samples' mean than the samples' 90th-percentile distance to it is the
target (`touchdown eval`'s coverage statistic). Chunk t reaches steps t and later only, so steps
are fitted in order, each with the earlier gains fixed; a step already within the tolerance keeps
gain 1. The gains go into the config, so an export carries them inside the ONNX graph and
callers still draw z ~ N(0, I).

    python -m touchdown_models.calibrate out/gan-vertical/best.pt out/gan-vertical/calibrated.pt \
        --export-dir models/gan-vertical
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from touchdown_models import checkpoint
from touchdown_models.checkpoint import Checkpoint
from touchdown_models.data import HORIZON
from touchdown_models.datasets import load_dataset
from touchdown_models.export import export, load_models
from touchdown_models.gan import Generator
from touchdown_models.trainer import coverage90


def held_out_windows(ck: Checkpoint) -> Tensor:
    """The checkpoint's validation windows [N, 20, 3], rebuilt from its recorded data and split."""
    m = ck["meta"]
    index = m.get("index")
    ds = load_dataset(
        [Path(p) for p in m["dataset"]],
        Path(index) if index else None,
        m.get("dt"),
        m.get("max_gap") or 0.5,
        m.get("exclude_flights") or (),
        m.get("stride") or 1,
    )
    val = set(m["split"]["val_flights"])
    idx = np.flatnonzero(np.array([f in val for f in ds.flights]))
    if len(idx) == 0:
        raise ValueError("the checkpoint's validation flights are not in its data")
    return torch.tensor(ds.trajs[idx], dtype=torch.float32)


@torch.no_grad()
def step_coverage(g: Generator, rep: list[Tensor], truth: Tensor, z: Tensor) -> list[float]:
    """Coverage per step of the samples decoded from noise z [S, N, D]; `rep` is the encoder's
    state of the N windows repeated S times (gains leave the encoder alone: encode once)."""
    s, n = z.shape[0], z.shape[1]
    preds = g.decode(rep[0], rep[1], rep[2], z.reshape(s * n, -1)).view(s, n, HORIZON, 3)
    return coverage90(preds, truth)


def with_gains(g: Generator, gains: Sequence[float]) -> Generator:
    """The same weights with per-step noise gains."""
    cfg = dataclasses.replace(g.cfg, noise_gain=tuple(float(v) for v in gains))
    out = Generator(cfg, g.norm)
    out.load_state_dict(g.state_dict())
    return out.eval()


def calibrate(
    g: Generator,
    val: Tensor,
    samples: int = 300,
    target: float = 0.9,
    tolerance: float = 0.025,
    seed: int = 0,
    iters: int = 7,
    bounds: tuple[float, float] = (0.25, 2.0),
) -> tuple[list[float], list[float], list[float]]:
    """(gains, coverage before, coverage after) per step. The noise is fixed by the seed, so a
    gain's coverage is a deterministic function of it; bisection on the step's own coverage,
    which grows with its gain."""
    if g.per_step == 0:
        raise ValueError("calibration needs per-step noise (injection 'steps')")
    gen = torch.Generator().manual_seed(seed)
    z = torch.randn(samples, len(val), g.cfg.noise_dim, generator=gen)
    truth = val[:, HORIZON:]
    with torch.no_grad():
        rep = [e.repeat(samples, 1) for e in g.encode(val[:, :HORIZON])]

    def coverage(gains: list[float]) -> list[float]:
        return step_coverage(with_gains(g, gains), rep, truth, z)

    gains = [1.0] * HORIZON
    before = coverage(gains)
    for t in range(HORIZON):
        cov = before[t] if t == 0 else coverage(gains)[t]
        if abs(cov - target) <= tolerance:
            continue
        lo, hi = bounds
        for _ in range(iters):
            mid = 0.5 * (lo + hi)
            gains[t] = mid
            cov = coverage(gains)[t]
            if cov > target:
                hi = mid
            else:
                lo = mid
        gains[t] = 0.5 * (lo + hi)
    after = coverage(gains)
    return gains, before, after


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m touchdown_models.calibrate", description=__doc__)
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("out", type=Path, help="the calibrated checkpoint")
    ap.add_argument("--samples", type=int, default=300)
    ap.add_argument("--target", type=float, default=0.9)
    ap.add_argument("--tolerance", type=float, default=0.025)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--export-dir", type=Path, help="export the calibrated model here")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)  # the shared machine stalls with two
    ck = checkpoint.load(a.checkpoint)
    g, _ = load_models(ck)
    val = held_out_windows(ck)
    t0 = time.monotonic()
    gains, before, after = calibrate(g, val, a.samples, a.target, a.tolerance, a.seed)

    def fmt(v: list[float]) -> str:
        return " ".join(f"{x:.2f}" for x in v)

    print(f"{len(val)} held-out windows, {a.samples} samples, {time.monotonic() - t0:.0f} s")
    print(f"coverage before: {fmt(before)}")
    print(f"gains:           {fmt(gains)}")
    print(f"coverage after:  {fmt(after)}")
    ck["config"] = with_gains(g, gains).cfg.to_json()
    meta = ck["meta"].copy()
    meta["calibration"] = {
        "gains": gains,
        "coverage_before": before,
        "coverage_after": after,
        "samples": a.samples,
        "target": a.target,
        "tolerance": a.tolerance,
        "windows": len(val),
        # What the model card's reproduce lines need.
        "checkpoint": str(a.checkpoint),
        "seed": a.seed,
    }
    ck["meta"] = meta
    a.out.parent.mkdir(parents=True, exist_ok=True)
    checkpoint.save(a.out, ck)
    print(f"wrote {a.out}")
    if a.export_dir:
        for p in export(a.out, a.export_dir):
            print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
