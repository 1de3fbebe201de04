"""Loaders for training data, resampling raw flights exactly as the Rust window stage does.

The Rust code is the reference (`src/resample.rs`, `src/dataset.rs`); the test vectors in
`tests/fixtures/resample_vectors.json` are written by the Rust test suite and checked here, so the
two implementations cannot drift apart.

- Window files (`traj_id,step,x,y,z`): 20 rows per trajectory, steps 0..9 observed.
- Flight logs (`flight_id,t,x,y,z`, t in seconds): resampled on the absolute grid of multiples of
  dt (integer nanoseconds), linear interpolation between the samples around each grid point;
  non-finite, out-of-order and duplicate-time samples are skipped; a gap longer than max_gap
  restarts the track. A window of 10 grid points whose next 10 grid points exist on the same
  track makes one trajectory.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

# Points a window observes, and points a model predicts after it (`touchdown::msg::HORIZON`): a
# trajectory is 2 * HORIZON points. The one definition in the package; everything imports it.
HORIZON = 10
Point = tuple[float, float, float]


def secs_to_ns(s: float) -> int:
    """Seconds to integer nanoseconds, rounding half away from zero (as Rust's f64::round)."""
    x = s * 1e9
    return int(math.copysign(math.floor(abs(x) + 0.5), x))


@dataclass
class Resampler:
    """One vehicle's resampler: the twin of `touchdown::resample::Resampler`."""

    dt: float
    max_gap: float
    dt_ns: int = field(init=False)
    max_gap_ns: int = field(init=False)
    last: tuple[int, Point] | None = None
    next_grid_ns: int = 0

    def __post_init__(self) -> None:
        self.dt_ns = max(secs_to_ns(self.dt), 1)
        self.max_gap_ns = secs_to_ns(self.max_gap)

    def push(self, t_ns: int, p: Point) -> tuple[bool, list[tuple[int, Point]]] | None:
        """Feeds one sample. None if rejected; else (the track restarted, new grid points)."""
        if not all(math.isfinite(v) for v in p):
            return None
        reset = False
        if self.last is not None:
            t0 = self.last[0]
            if t_ns <= t0:
                return None
            if t_ns - t0 > self.max_gap_ns:
                reset = True
                self.last = None
        out: list[tuple[int, Point]] = []
        if self.last is None:
            self.next_grid_ns = (t_ns // self.dt_ns) * self.dt_ns
            if self.next_grid_ns < t_ns:
                self.next_grid_ns += self.dt_ns
            if self.next_grid_ns == t_ns:
                out.append((t_ns, p))
                self.next_grid_ns += self.dt_ns
        else:
            t0, p0 = self.last
            span = float(t_ns - t0)
            while self.next_grid_ns <= t_ns:
                g = self.next_grid_ns
                f = float(g - t0) / span
                q = (
                    p0[0] + (p[0] - p0[0]) * f,
                    p0[1] + (p[1] - p0[1]) * f,
                    p0[2] + (p[2] - p0[2]) * f,
                )
                out.append((g, q))
                self.next_grid_ns += self.dt_ns
        self.last = (t_ns, p)
        return reset, out


def read_windows(path: Path) -> npt.NDArray[np.float64]:
    """A window file as an array [trajectories, 20, 3], in traj_id order."""
    rows: dict[int, dict[int, Point]] = defaultdict(dict)
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            rows[int(r["traj_id"])][int(r["step"])] = (float(r["x"]), float(r["y"]), float(r["z"]))
    out = np.empty((len(rows), 2 * HORIZON, 3))
    for i, tid in enumerate(sorted(rows)):
        steps = rows[tid]
        if sorted(steps) != list(range(2 * HORIZON)):
            raise ValueError(f"{path}: trajectory {tid} does not have steps 0..19")
        out[i] = [steps[k] for k in range(2 * HORIZON)]
    return out


def read_flights(path: Path) -> dict[str, list[tuple[float, Point]]]:
    """A CSV flight log: samples of each flight in file order (unparsable rows skipped)."""
    flights: dict[str, list[tuple[float, Point]]] = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            try:
                t, p = float(r["t"]), (float(r["x"]), float(r["y"]), float(r["z"]))
            except (TypeError, ValueError):
                continue
            if math.isfinite(t) and all(math.isfinite(v) for v in p):
                flights.setdefault(r["flight_id"], []).append((t, p))
    return flights


def windows_of(
    samples: list[tuple[float, Point]], dt: float, max_gap: float
) -> list[tuple[int, list[Point]]]:
    """Every window (t_last_ns, 10 points) the window stage emits for one flight at stride 1."""
    r = Resampler(dt, max_gap)
    buf: list[tuple[int, Point]] = []
    out: list[tuple[int, list[Point]]] = []
    for t, p in samples:
        got = r.push(secs_to_ns(t), p)
        if got is None:
            continue
        reset, points = got
        if reset:
            buf.clear()
        for g, q in points:
            buf.append((g, q))
            if len(buf) > HORIZON:
                buf.pop(0)
            if len(buf) == HORIZON:
                out.append((g, [q for _, q in buf]))
    return out


def trajectories(
    samples: list[tuple[float, Point]], dt: float, max_gap: float
) -> npt.NDArray[np.float64]:
    """20-point trajectories of one flight: a window and the window 10 steps later."""
    ws = windows_of(samples, dt, max_gap)
    by_t = {t: pts for t, pts in ws}
    step = secs_to_ns(dt) * HORIZON
    out = [pts + by_t[t + step] for t, pts in ws if t + step in by_t]
    return np.array(out, dtype=np.float64).reshape(len(out), 2 * HORIZON, 3)
