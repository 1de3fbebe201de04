"""A window file (traj_id,step,x,y,z) of some raw flights at a fixed step, resampled by the
project's twin of the Rust window stage (`touchdown_models.datasets`), for `touchdown eval` of a
model trained at that step (the paper's window files are not on a fixed grid).

    # gan-demo's held-out figures: the demo's six flights, every window
    .venv/bin/python tests/peers/flight_windows.py --out out/demo6.csv \\
      --flights automatic_0,automatic_1,automatic_12,manual_0,manual_11,manual_15
"""

from __future__ import annotations

import argparse
from pathlib import Path

from touchdown_models.datasets import load_dataset

RAW = Path(__file__).resolve().parents[2].parent / "shared/data/real-raw"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--flights", required=True, help="comma-separated flight ids")
    ap.add_argument(
        "--input",
        type=Path,
        action="append",
        help="flight logs (default: the raw automatic.csv and manual.csv)",
    )
    ap.add_argument("--dt", type=float, default=0.1)
    ap.add_argument("--max-gap", type=float, default=0.5)
    ap.add_argument("--stride", type=int, default=1, help="every n-th window of a flight")
    args = ap.parse_args()
    files = args.input or [RAW / "automatic.csv", RAW / "manual.csv"]
    keep = set(args.flights.split(","))
    ids = {line.split(",", 1)[0] for f in files for line in f.read_text().splitlines()[1:]}
    if missing := keep - ids:
        raise SystemExit(f"no flight {sorted(missing)} in {[str(f) for f in files]}")
    ds = load_dataset(
        files, dt=args.dt, max_gap=args.max_gap, exclude=sorted(ids - keep), stride=args.stride
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with args.out.open("w") as f:
        f.write("traj_id,step,x,y,z\n")
        for i, t in enumerate(ds.trajs):
            for s, p in enumerate(t):
                f.write(f"{i},{s},{float(p[0])!r},{float(p[1])!r},{float(p[2])!r}\n")
    print(f"{args.out}: {len(ds.trajs)} windows from {len(set(ds.flights))} flights")


if __name__ == "__main__":
    main()
