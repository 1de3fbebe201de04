"""Seeded tiny trainings reproduce what the code gave before `train.py` was split into datasets,
losses, trainer and checkpoint (recorded at 98d14b4 by running these same commands): the same
split, the same losses epoch by epoch and the same weights. A change to the order of the random
draws, or of the operations, moves every one of these numbers far beyond the tolerance, which is
there only for another CPU's rounding."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch
from touchdown_models.data import read_flights, read_windows
from touchdown_models.train import main

torch.set_num_threads(1)  # the shared machine stalls with two

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
TINY = ["--hidden", "16", "--embedding", "8", "--gen-mlp", "16", "--dis-mlp", "16"]
TINY += ["--batch", "16", "--no-export"]
# The paper's path: L2 of the best of 2, noise into the context, constant rate, clipped G.
PAPER = ["--noise-dim", "4", "--loss", "l2", "--injection", "context", "--variety-k", "2"]
PAPER += ["--lr-decay", "none", "--clip-g", "1"]
RUNS: dict[str, list[list[str]]] = {
    # Our recipe (energy score, per-step noise, cosine rate), dihedral symmetries, --max-train.
    "recipe": [
        ["--dt", "1", "--noise-dim", "20", "--energy-k", "4", "--augment", "dihedral"]
        + ["--epochs", "2", "--seed", "3", "--max-train", "48"]
    ],
    # Two epochs, then resumed to a third.
    "paper, resumed": [
        ["--dt", "1", *PAPER, "--epochs", "2"],
        ["--dt", "1", *PAPER, "--epochs", "3", "--resume"],
    ],
    # Raw flight logs, strided, with every generator option.
    "flights": [
        ["--dt", "0.1", "--stride", "3", "--noise-dim", "20", "--pull", "--pull-lr-scale", "5"]
        + ["--step-feature", "--noise-head", "--noise-gate", "--ground"]
        + ["--energy-weights", "inverse-square", "--val-fraction", "0.34", "--seed", "1"]
        + ["--epochs", "2"]
    ],
}
# Per run: training trajectories, validation flights (traj-i: the i-th window), per epoch the
# mean (d_loss, g_adv, g_l2) and the mean of val_ade_mean, then the weights' fingerprints.
WANT = {
    "recipe": (
        48,
        [f"traj-{i}" for i in (0, 10, 25, 29, 3, 34, 37, 4, 40, 43, 48, 53, 59, 66, 68, 72)],
        [
            (1.3878891070683796, 0.7407021125157675, 35.92345682779948, 38.568403816223146),
            (1.375813643137614, 0.7342504858970642, 34.921087900797524, 38.46308307647705),
        ],
        (-9.784394473552252, 4.075640022697574),
    ),
    "paper, resumed": (
        64,
        [f"traj-{i}" for i in (13, 16, 17, 19, 20, 23, 26, 27, 41, 54, 56, 57, 67, 68, 69, 76)],
        [
            (1.3921705186367035, 0.6171450763940811, 1.3148935735225677, 37.6210129737854),
            (1.3784134984016418, 0.6442381143569946, 1.1355991959571838, 34.83073978424072),
            (1.357529193162918, 0.6777072250843048, 0.9643052965402603, 31.654133081436157),
        ],
        (13.255624155084964, -4.177814700963275),
    ),
    "flights": (
        26,
        ["automatic_2"],
        [
            (1.4121743440628052, 0.6175969541072845, 26.069169998168945, 0.05969698829576373),
            (1.3954436779022217, 0.6261013448238373, 25.343814849853516, 0.05768697690218687),
        ],
        (-1.3164547747018216, 6.782843650091588),
    ),
}


def fingerprint(state: dict[str, torch.Tensor]) -> float:
    """sum_i w_i cos(i) over the weights (not the normalisation buffers), in float64."""
    flat = torch.cat([v.double().flatten() for k, v in state.items() if not k.endswith("_scale")])
    return float((flat * torch.cos(torch.arange(len(flat), dtype=torch.float64))).sum())


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """80 windows of the vertical set, and 700 samples of each of three real flights."""
    tmp = tmp_path_factory.mktemp("data")
    windows, log = tmp / "train.csv", tmp / "log.csv"
    with open(windows, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["traj_id", "step", "x", "y", "z"])
        for i, t in enumerate(read_windows(DATA / "vertical" / "train.csv")[:80]):
            for s, (x, y, z) in enumerate(t):
                out.writerow([i, s, x, y, z])
    flights = read_flights(DATA / "real-raw" / "automatic.csv")
    with open(log, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["flight_id", "t", "x", "y", "z"])
        for fid in ("automatic_2", "automatic_3", "automatic_4"):
            for t, p in flights[fid][:700]:
                out.writerow([fid, t, *p])
    return windows, log


@pytest.mark.parametrize("run", list(RUNS))
def test_seeded_training_gives_the_recorded_losses_and_weights(
    run: str, data: tuple[Path, Path], tmp_path: Path
) -> None:
    src = data[1] if run == "flights" else data[0]
    for argv in RUNS[run]:
        assert main(["--data", str(src), *TINY, *argv, "--out", str(tmp_path)]) == 0
    n_train, val, epochs, (g, d) = WANT[run]
    ck = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert ck["meta"]["n_train"] == n_train
    assert ck["meta"]["split"]["val_flights"] == val
    rows = [json.loads(line) for line in (tmp_path / "train_log.jsonl").read_text().splitlines()]
    got = [(r["d_loss"], r["g_adv"], r["g_l2"], sum(r["val_ade_mean"]) / 10) for r in rows]
    assert len(got) == len(epochs)
    for have, want in zip(got, epochs, strict=True):
        assert have == pytest.approx(want, rel=1e-4)
    assert fingerprint(ck["generator"]) == pytest.approx(g, abs=1e-4)
    assert fingerprint(ck["discriminator"]) == pytest.approx(d, abs=1e-4)
