"""How many 20-point trajectories (stride 1) raw flight logs give at each dt, by the loaders that
training uses (`touchdown_models.data`, the Rust resampler's twins): the flights' durations and
gaps between raw fixes, then a Markdown table per dt of the trajectories, the flights giving none,
the fewest in a flight and the median a flight. One max gap (default 0.5 s) for every dt.

    .venv/bin/python tests/peers/dt_table.py --data A.csv [B.csv ...] \
        [--exclude-flights ID,ID,...] [--flights ID,ID,...] [--max-gap S]

--exclude-flights drops the named flights (as `touchdown_models.train` does); --flights keeps
only the named ones.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from touchdown_models.data import Point, read_flights, trajectories

DTS = (0.1, 0.2, 0.3, 0.5, 1.0)


def ids(s: str) -> set[str]:
    return {f for f in s.split(",") if f}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, nargs="+", required=True, help="flight-log CSVs")
    ap.add_argument("--exclude-flights", type=ids, default=set(), help="flight ids to drop")
    ap.add_argument("--flights", type=ids, default=None, help="only these flight ids")
    ap.add_argument("--max-gap", type=float, default=0.5, help="seconds (default 0.5)")
    args = ap.parse_args()

    flights: dict[str, list[tuple[float, Point]]] = {}
    for path in args.data:
        for fid, samples in read_flights(path).items():
            if fid not in args.exclude_flights and (args.flights is None or fid in args.flights):
                flights[fid] = samples
    if not flights:
        print("no flight selected", file=sys.stderr)
        return 1
    dur = {k: v[-1][0] - v[0][0] for k, v in flights.items()}
    shortest = min(dur, key=lambda k: dur[k])
    print(
        f"{len(flights)} flights; duration s: min {dur[shortest]:.1f} ({shortest}), "
        f"median {np.median(list(dur.values())):.1f}, max {max(dur.values()):.1f}"
    )
    gaps = np.concatenate([np.diff([t for t, _ in v]) for v in flights.values()])
    print(
        f"sample gaps: median {np.median(gaps) * 1e3:.1f} ms, "
        f"99.9th pct {np.quantile(gaps, 0.999) * 1e3:.1f} ms, max {gaps.max():.3f} s, "
        f">0.5 s: {(gaps > 0.5).sum()}"
    )
    max_gap: float = args.max_gap
    print(f"max_gap {max_gap}")
    print(
        "| dt (s) | horizon (s) | trajectory span (s) | trajectories, "
        f"{len(flights)} flights | flights with none | fewest in a flight | median a flight |"
    )
    print("|---|---|---|---|---|---|---|")
    for dt in DTS:
        n = {k: len(trajectories(v, dt, max_gap)) for k, v in flights.items()}
        c = np.array(list(n.values()))
        lo = min(n, key=lambda k: n[k])
        print(
            f"| {dt} | {10 * dt:g} | {20 * dt:g} | {c.sum()} | {(c == 0).sum()} | "
            f"{c.min()} ({lo}) | {np.median(c):g} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
