"""The GAN: shapes, invariances, determinism, a training smoke run, and its ONNX export."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from touchdown_models.data import read_flights, read_windows
from touchdown_models.datasets import load_dataset, split_by_flight
from touchdown_models.export import ENC_OUT, FORMAT, load_generator, load_models, session
from touchdown_models.gan import (
    MODES,
    Discriminator,
    GanConfig,
    Generator,
    Mode,
    Normalization,
)
from touchdown_models.losses import EnergyWeights, dihedral, energy_score, step_weights
from touchdown_models.train import main, parse_args
from touchdown_models.trainer import Trainer, TrainOptions, coverage90

torch.set_num_threads(1)  # the shared machine stalls with two

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
NORM = Normalization((10.0, 10.0, 5.0), (100.0, 100.0, 50.0))
KEYS = [
    "touchdown.format",
    "touchdown.role",
    "dt",
    "frame",
    "noise_dim",
    "noise_scale",
    "mode",
    "normalization",
    "dataset",
    "split",
    "code_version",
    "val_ade",
    "val_ade_single",
    "config",
]


def small(mode: Mode) -> GanConfig:
    return GanConfig(embedding=8, hidden=16, noise_dim=4, gen_mlp=(16,), dis_mlp=(16,), mode=mode)


def rand(*shape: int, seed: int = 0, scale: float = 50.0) -> torch.Tensor:
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed)) * scale


@pytest.mark.parametrize("mode", MODES)
def test_shapes(mode: Mode) -> None:
    cfg = small(mode)
    g, d = Generator(cfg, NORM), Discriminator(cfg, NORM)
    obs, z = rand(5, 10, 3), rand(5, 4, scale=1.0)
    pred = g(obs, z)
    assert pred.shape == (5, 10, 3)
    h, last_point, last_disp = g.encode(obs)
    assert h.shape == (5, 16) and last_point.shape == (5, 3) and last_disp.shape == (5, 3)
    assert torch.equal(g.decode(h, last_point, last_disp, z), pred)
    assert d(torch.cat([obs, pred], dim=1)).shape == (5,)


def test_the_paper_size_is_the_papers() -> None:
    # ~184k generator parameters at embedding 32, hidden 128, noise 8 (the brief's count).
    from touchdown_models.gan import n_params

    assert 180_000 < n_params(Generator(GanConfig(mode="paper"), NORM)) < 190_000


def test_paper_mode_is_translation_invariant_and_pad_mode_is_not() -> None:
    obs, z = rand(4, 10, 3), rand(4, 4, seed=1, scale=1.0)
    shift = torch.tensor([30.0, -20.0, 10.0])
    torch.manual_seed(0)
    paper = Generator(small("paper"), NORM)
    torch.testing.assert_close(paper(obs + shift, z), paper(obs, z) + shift, atol=1e-4, rtol=0)
    torch.manual_seed(0)
    pad = Generator(small("pad"), NORM)
    assert (pad(obs + shift, z) - (pad(obs, z) + shift)).abs().max() > 1e-3


def test_noise_changes_the_prediction() -> None:
    g = Generator(small("pad"), NORM)
    obs = rand(3, 10, 3)
    assert not torch.equal(g(obs, rand(3, 4, seed=1)), g(obs, rand(3, 4, seed=2)))


def test_normalization_is_the_rms_per_axis() -> None:
    t = np.zeros((2, 20, 3))
    t[:, :, 0] = np.arange(20) * 2.0  # x moves 2 a step
    t[:, :, 2] = 3.0  # z is constant: no steps, so its displacement scale falls back to 1
    n = Normalization.from_data(t)
    assert n.disp_scale == pytest.approx((2.0, 1.0, 1.0))
    assert n.pos_scale[2] == pytest.approx(3.0)
    assert Normalization.from_json(json.loads(n.dumps())) == n


def test_per_step_noise_reaches_only_its_own_and_later_steps() -> None:
    cfg = GanConfig(
        embedding=8, hidden=16, noise_dim=20, gen_mlp=(16,), dis_mlp=(16,), injection="steps"
    )
    g = Generator(cfg, NORM)
    obs, z = rand(3, 10, 3), rand(3, 20, seed=1, scale=1.0)
    z2 = z.clone()
    z2[:, 8:10] += 1.0  # step 4's chunk (2 per step)
    a, b = g(obs, z), g(obs, z2)
    assert torch.equal(a[:, :4], b[:, :4])  # steps before it cannot see it
    assert (a[:, 4:] - b[:, 4:]).abs().min() > 0
    with pytest.raises(ValueError, match="multiple of 10"):
        GanConfig(noise_dim=8, injection="steps")


def _steps_cfg(
    noise_head: bool = False, noise_gate: bool = False, ground: bool = False
) -> GanConfig:
    return GanConfig(
        embedding=8,
        hidden=16,
        noise_dim=20,
        gen_mlp=(16,),
        dis_mlp=(16,),
        injection="steps",
        noise_head=noise_head,
        noise_gate=noise_gate,
        ground=ground,
    )


def test_ground_holds_predictions_at_or_above_zero_and_changes_nothing_above() -> None:
    torch.manual_seed(0)
    free = Generator(_steps_cfg(), NORM)
    held = Generator(_steps_cfg(ground=True), NORM)
    held.load_state_dict(free.state_dict())
    z = rand(6, 20, seed=1, scale=1.0)
    # Low and descending fast: the free model goes below ground, the held one stops at 0.
    low = torch.stack([torch.tensor([0.0, 0.0, 9.0 * (9 - i)]) for i in range(10)])
    low = low.expand(6, 10, 3) + rand(6, 10, 3, seed=2, scale=0.1)
    low = low.clone()
    low[..., 2] = low[..., 2].clamp(min=0.0)
    assert (free(low, z)[..., 2] < 0).any()
    p = held(low, z)
    assert (p[..., 2] >= 0).all() and (p[..., 2] == 0).any()
    # High above the ground the two are the same model.
    high = rand(6, 10, 3, seed=3, scale=5.0) + torch.tensor([0.0, 0.0, 5000.0])
    torch.testing.assert_close(held(high, z), free(high, z))


@pytest.mark.parametrize("kw", [{"noise_head": True}, {"noise_head": True, "noise_gate": True}])
def test_direct_noise_paths_are_causal_and_export_to_onnx(
    kw: dict[str, bool], tmp_path: Path
) -> None:
    from touchdown_models.export import _onnx_export

    g = Generator(_steps_cfg(**kw), NORM).eval()
    obs, z = rand(3, 10, 3), rand(3, 20, seed=1, scale=1.0)
    z2 = z.clone()
    z2[:, 8:10] += 1.0  # step 4's chunk
    a, b = g(obs, z), g(obs, z2)
    assert torch.equal(a[:, :4], b[:, :4]) and (a[:, 4] - b[:, 4]).abs().min() > 0
    path = tmp_path / "g.onnx"
    _onnx_export(g, (obs, z), path, ["obs", "z"], ["pred"])
    got = session(path).run(None, {"obs": obs.numpy(), "z": z.numpy()})[0]
    np.testing.assert_allclose(got, a.detach().numpy(), atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="noise_head"):
        GanConfig(noise_gate=True, noise_dim=20, injection="steps")


def test_pull_starts_as_the_plain_model_and_a_full_pull_cancels_the_position(
    tmp_path: Path,
) -> None:
    from touchdown_models.export import _onnx_export

    torch.manual_seed(0)
    plain = Generator(_steps_cfg(), NORM).eval()
    pulled = Generator(GanConfig(**{**_steps_cfg().to_json(), "pull": True}), NORM).eval()
    missing = pulled.load_state_dict(plain.state_dict(), strict=False).missing_keys
    assert missing == ["pull"]
    obs, z = rand(4, 10, 3, scale=30.0), rand(4, 20, seed=1, scale=1.0)
    torch.testing.assert_close(pulled(obs, z), plain(obs, z))  # zero at the start of training
    # A pull of -1 at the last step: that step lands where its own head alone puts it, whatever
    # the point it starts from.
    with torch.no_grad():
        pulled.pull[9] = -1.0
        far = obs + torch.tensor([500.0, -300.0, 80.0])
    _, steps = pulled.rollout(*pulled.encode(obs), z)
    _, steps_far = pulled.rollout(*pulled.encode(far), z)
    head = (steps[:, 9] * pulled.disp_scale, steps_far[:, 9] * pulled.disp_scale)
    assert (pulled(obs, z)[:, 9] - head[0]).abs().max() < 1e-3
    assert (pulled(far, z)[:, 9] - head[1]).abs().max() < 1e-3
    path = tmp_path / "g.onnx"
    _onnx_export(pulled, (obs, z), path, ["obs", "z"], ["pred"])
    got = session(path).run(None, {"obs": obs.numpy(), "z": z.numpy()})[0]
    np.testing.assert_allclose(got, pulled(obs, z).detach().numpy(), atol=1e-3, rtol=1e-5)
    with pytest.raises(ValueError, match="pull"):
        GanConfig(mode="paper", pull=True)


def test_energy_score_is_lowest_for_the_true_spread() -> None:
    # Truth ~ N(0, 1) per axis; samples from N(0, s^2): the score is minimal near s = 1 (proper),
    # unlike the variety loss, which rewards a wider spread, or L2, a collapsed one.
    gen = torch.Generator().manual_seed(0)
    truth = torch.randn(4000, 1, 3, generator=gen)
    base = torch.randn(16, 4000, 1, 3, generator=gen)
    scores = {s: float(energy_score(base * s, truth)) for s in (0.25, 0.5, 1.0, 2.0, 4.0)}
    assert min(scores, key=lambda s: scores[s]) == 1.0, scores
    with pytest.raises(ValueError):
        energy_score(base[:1], truth)


def test_step_weights_fall_with_the_horizon_and_average_one() -> None:
    assert step_weights("uniform") is None
    cases: tuple[tuple[EnergyWeights, float], ...] = (("inverse", 10.0), ("inverse-square", 100.0))
    for kind, ratio in cases:
        w = step_weights(kind)
        assert w is not None and w.shape == (10,)
        assert float(w.mean()) == pytest.approx(1.0)
        assert bool((w[1:] < w[:-1]).all()) and float(w[0] / w[-1]) == pytest.approx(ratio)
    # "linear" rises instead: step 10 weighs ten times step 1.
    w = step_weights("linear")
    assert w is not None and float(w.mean()) == pytest.approx(1.0)
    assert bool((w[1:] > w[:-1]).all()) and float(w[-1] / w[0]) == pytest.approx(10.0)


def test_coverage_of_a_calibrated_sampler_is_near_its_rank() -> None:
    # Samples and truth from one distribution: the truth falls inside the nearest-rank 90th
    # percentile of K own distances about 18/21 of the time for K = 20 (a bit less, since
    # the mean is the samples'), and near 0.9 for many samples.
    gen = torch.Generator().manual_seed(1)
    truth = torch.randn(3000, 10, 3, generator=gen)
    few = coverage90(torch.randn(20, 3000, 10, 3, generator=gen), truth)
    many = coverage90(torch.randn(400, 3000, 10, 3, generator=gen), truth)
    assert all(0.78 < c < 0.88 for c in few), few
    assert all(0.87 < c < 0.93 for c in many), many
    narrow = coverage90(0.5 * torch.randn(400, 3000, 10, 3, generator=gen), truth)
    assert all(c < 0.5 for c in narrow), narrow


def test_energy_training_is_deterministic_and_learns() -> None:
    w = read_windows(DATA / "vertical" / "train.csv")[:64]
    batch = torch.tensor(w, dtype=torch.float32)
    norm = Normalization.from_data(w)
    cfg = GanConfig(
        embedding=8, hidden=16, noise_dim=20, gen_mlp=(16,), dis_mlp=(16,), injection="steps"
    )

    def run(seed: int) -> tuple[dict[str, torch.Tensor], list[float]]:
        opts = TrainOptions(seed=seed, loss="energy", energy_k=4, l2_weight=1, lr=5e-3)
        tr = Trainer(cfg, norm, opts)
        gen = torch.Generator().manual_seed(seed)
        fits = [tr.iteration(batch, gen)["g_l2"] for _ in range(40)]
        return _weights(tr), fits

    (a, fa), (b, _) = run(0), run(0)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert np.mean(fa[-5:]) < 0.8 * np.mean(fa[:5]), fa


def test_the_pull_learns_at_its_own_rate_through_the_cosine_schedule() -> None:
    cfg = GanConfig(**{**_steps_cfg().to_json(), "pull": True})
    opts = TrainOptions(lr=1e-3, lr_decay="cosine", epochs=3, pull_lr_scale=10.0, batch=8)
    tr = Trainer(cfg, NORM, opts)
    pull = next(p for n, p in tr.g.named_parameters() if n == "pull")
    groups = tr.opt_g.param_groups
    assert [len(g["params"]) for g in groups] == [len(list(tr.g.parameters())) - 1, 1]
    assert groups[1]["params"][0] is pull and groups[1]["lr"] == pytest.approx(1e-2)
    tr.epoch(rand(8, 20, 3, seed=4), 2)  # the last epoch: the schedule's floor, lr / 20
    assert groups[0]["lr"] == pytest.approx(5e-5) and groups[1]["lr"] == pytest.approx(5e-4)
    assert bool((pull != 0).any())  # it trained
    ok = parse_args(["--data", "x.csv", "--out", "o", "--pull", "--pull-lr-scale", "10"])
    assert ok.pull and ok.pull_lr_scale == 10.0
    for bad in (["--pull-lr-scale", "10"], ["--pull", "--pull-lr-scale", "0"]):
        with pytest.raises(SystemExit):
            parse_args(["--data", "x.csv", "--out", "o", *bad])


def test_dihedral_augmentation_is_a_symmetry_of_the_square() -> None:
    t = rand(400, 20, 3, seed=8)
    a = dihedral(t, torch.Generator().manual_seed(0))
    assert torch.equal(a[:, :, 2], t[:, :, 2])  # z untouched
    # Each trajectory's x, y are its own up to signs and a swap: sorted |x|, |y| pairs agree.
    got = a[:, :, :2].abs().sort(dim=-1).values
    assert torch.equal(got, t[:, :, :2].abs().sort(dim=-1).values)
    # All 8 symmetries occur (identified by where trajectory 0's point lands).
    u = torch.tensor([[[1.0, 2.0, 0.0]]]).repeat(400, 1, 1)
    seen = {tuple(p.tolist()) for p in dihedral(u, torch.Generator().manual_seed(1))[:, 0, :2]}
    assert len(seen) == 8


def _weights(tr: Trainer) -> dict[str, torch.Tensor]:
    return {**tr.g.state_dict(), **{f"d.{k}": v for k, v in tr.d.state_dict().items()}}


def test_training_is_deterministic() -> None:
    batch = rand(16, 20, 3, seed=3)

    def run(seed: int) -> dict[str, torch.Tensor]:
        tr = Trainer(small("pad"), NORM, TrainOptions(seed=seed, variety_k=2))
        gen = torch.Generator().manual_seed(seed)
        for _ in range(3):
            tr.iteration(batch, gen)
        return _weights(tr)

    a, b, c = run(0), run(0), run(1)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(not torch.equal(a[k], c[k]) for k in a)


def test_split_is_by_flight() -> None:
    flights = [f"f{i % 10}" for i in range(100)]
    tr, va, vf = split_by_flight(flights, 0.2, 0)
    assert len(vf) == 2 and len(tr) + len(va) == 100
    assert {flights[i] for i in va} == set(vf)
    assert not {flights[i] for i in tr} & set(vf)
    assert split_by_flight(flights, 0.2, 0)[2] == vf  # seeded


def test_real_windows_are_labelled_by_source_flight() -> None:
    ds = load_dataset([DATA / "real" / "train.csv"], DATA / "real" / "windows_index.csv")
    assert ds.trajs.shape == (2430, 20, 3) and ds.dt is None
    assert len(set(ds.flights)) == 37
    _, _, vf = split_by_flight(ds.flights, 0.2, 0)
    assert len(vf) == 7


def test_raw_flights_are_resampled_and_strided(tmp_path: Path) -> None:
    samples = read_flights(DATA / "real-raw" / "automatic.csv")["automatic_2"][:2000]
    log = tmp_path / "log.csv"
    with open(log, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["flight_id", "t", "x", "y", "z"])
        for i, (t, p) in enumerate(samples):
            w.writerow(["a" if i < 1000 else "b", t, *p])
    with pytest.raises(ValueError, match="--dt"):
        load_dataset([log])
    full = load_dataset([log], dt=0.1)
    assert full.kind == "flights" and set(full.flights) == {"a", "b"}
    every3 = load_dataset([log], dt=0.1, stride=3)
    assert len(every3.flights) == sum((full.flights.count(f) + 2) // 3 for f in ("a", "b"))
    assert set(load_dataset([log], dt=0.1, exclude=["a"]).flights) == {"b"}
    with pytest.raises(ValueError, match="mixes"):
        load_dataset([log, DATA / "vertical" / "val.csv"], dt=0.1)


def _small_windows(tmp_path: Path) -> Path:
    w = read_windows(DATA / "vertical" / "train.csv")[:80]
    p = tmp_path / "train.csv"
    with open(p, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["traj_id", "step", "x", "y", "z"])
        for i, t in enumerate(w):
            for s, (x, y, z) in enumerate(t):
                out.writerow([i, s, x, y, z])
    return p


ARGS = ["--dt", "1", "--hidden", "16", "--embedding", "8", "--noise-dim", "4"]
ARGS += ["--gen-mlp", "16", "--dis-mlp", "16", "--batch", "16", "--variety-k", "2"]
# The paper's path (the smoke test runs ours); a constant rate, as resuming to more epochs needs.
ARGS += ["--loss", "l2", "--injection", "context", "--lr-decay", "none"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3-epoch run on 64 training trajectories, exported, the last epoch after a resume."""
    tmp = tmp_path_factory.mktemp("gan")
    data = _small_windows(tmp)
    out = tmp / "run"
    common = ["--data", str(data), *ARGS, "--out", str(out)]
    assert main([*common, "--epochs", "2", "--no-export"]) == 0
    assert main([*common, "--epochs", "3", "--resume"]) == 0
    return out


def test_training_writes_log_checkpoint_and_resumes_exactly(trained: Path, tmp_path: Path) -> None:
    rows = [json.loads(line) for line in (trained / "train_log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2, 3]
    assert all(len(r["val_ade"]) == 10 and len(r["val_ade_single"]) == 10 for r in rows)
    ck = torch.load(trained / "checkpoint.pt", weights_only=True)
    assert ck["epoch"] == 3 and ck["meta"]["n_train"] == 64 and ck["meta"]["n_val"] == 16

    # The same three epochs without the interruption give the same weights.
    straight = tmp_path / "straight"
    data = _small_windows(tmp_path)
    assert main(["--data", str(data), *ARGS, "--out", str(straight), "--epochs", "3"]) == 0
    ck2 = torch.load(straight / "checkpoint.pt", weights_only=True)
    assert all(torch.equal(ck["generator"][k], ck2["generator"][k]) for k in ck["generator"])


def test_exported_graphs_match_pytorch(trained: Path) -> None:
    ck = torch.load(trained / "best.pt", weights_only=True)  # what the run exported
    g, d = load_models(ck)
    gen, enc, dec, dis = (
        session(trained / f"{r}.onnx") for r in ("generator", "encoder", "decoder", "discriminator")
    )
    for b in (1, 5):
        obs = rand(b, 10, 3, seed=b).numpy()
        z = rand(b, 4, seed=10 + b, scale=1.0).numpy()
        traj = rand(b, 20, 3, seed=20 + b).numpy()
        with torch.no_grad():
            want = g(torch.from_numpy(obs), torch.from_numpy(z)).numpy()
            want_score = d(torch.from_numpy(traj)).numpy()
        pred = gen.run(None, {"obs": obs, "z": z})[0]
        assert pred.shape == (b, 10, 3) and pred.dtype == np.float32
        np.testing.assert_allclose(pred, want, atol=1e-4, rtol=0)
        state = dict(zip(ENC_OUT, enc.run(None, {"obs": obs}), strict=True))
        assert state["h"].shape == (b, 16)
        np.testing.assert_allclose(dec.run(None, {**state, "z": z})[0], pred, atol=1e-5, rtol=0)
        score = dis.run(None, {"traj": traj})[0]
        assert score.shape == (b,)
        np.testing.assert_allclose(score, want_score, atol=1e-4, rtol=0)


def test_parity_file_holds_for_onnxruntime(trained: Path) -> None:
    p = json.loads((trained / "parity.json").read_text())
    i, o = p["inputs"], p["outputs"]
    tol = {"atol": p["tolerance"], "rtol": p["rel_tolerance"]}
    assert tol == {"atol": 1e-4, "rtol": 1e-6}
    obs, z, traj = (np.array(i[k], dtype=np.float32) for k in ("obs", "z", "traj"))
    assert obs.shape == (8, 10, 3) and traj.shape == (8, 20, 3)
    got = session(trained / "generator.onnx").run(None, {"obs": obs, "z": z})[0]
    np.testing.assert_allclose(got, np.array(o["pred"]), **tol)
    got_enc = session(trained / "encoder.onnx").run(None, {"obs": obs})
    for name, v in zip(ENC_OUT, got_enc, strict=True):
        np.testing.assert_allclose(v, np.array(o[name]), **tol)
    score = session(trained / "discriminator.onnx").run(None, {"traj": traj})[0]
    np.testing.assert_allclose(score, np.array(o["score"]), **tol)


def test_every_graph_carries_the_metadata(trained: Path) -> None:
    best = torch.load(trained / "best.pt", weights_only=True)
    for role in ("generator", "encoder", "decoder", "discriminator"):
        path = trained / f"{role}.onnx"
        assert path.stat().st_size < 5_000_000
        props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
        assert set(KEYS) <= set(props), set(KEYS) - set(props)
        assert props["touchdown.format"] == FORMAT and props["touchdown.role"] == role
        assert props["dt"] == "1" and props["frame"] == "site-enu" and props["mode"] == "pad"
        assert props["noise_dim"] == "4" and float(props["noise_scale"]) == 1.0
        assert len(json.loads(props["val_ade"])) == 10
        assert len(json.loads(props["val_ade_single"])) == 10
        assert len(json.loads(props["split"])["val_flights"]) == 16
        assert GanConfig.from_json(json.loads(props["config"])) == small("pad")
        assert props["epoch"] == str(best["epoch"])  # the exported epoch is the best one
        assert Normalization.from_json(json.loads(props["normalization"]))
    assert (trained / "MODEL.md").read_text().startswith("# GAN model")


def test_export_declares_the_step_of_a_window_model_only(trained: Path, tmp_path: Path) -> None:
    from touchdown_models.export import export

    ck = torch.load(trained / "best.pt", weights_only=True)
    ck["meta"]["dt"] = None  # trained without --dt
    torch.save(ck, tmp_path / "no-dt.pt")
    export(tmp_path / "no-dt.pt", tmp_path / "out", dt=0.5)
    props = {p.key: p.value for p in onnx.load(str(tmp_path / "out/decoder.onnx")).metadata_props}
    assert props["dt"] == "0.5"
    card = (tmp_path / "out/MODEL.md").read_text()
    assert "- dt: 0.5 (declared after training)" in card and "--dt 0.5" in card
    ck["meta"]["kind"] = "flights"  # a flight model's dt is its resampling step: not declarable
    torch.save(ck, tmp_path / "flights.pt")
    for path, dt in ((tmp_path / "flights.pt", 0.5), (tmp_path / "no-dt.pt", 0.0)):
        with pytest.raises(ValueError, match="only a positive step"):
            export(path, tmp_path / "refused", dt=dt)


def test_model_card_of_a_calibrated_checkpoint_gives_the_calibration_step(
    trained: Path, tmp_path: Path
) -> None:
    from touchdown_models.export import export

    ck = torch.load(trained / "best.pt", weights_only=True)
    ck["meta"]["calibration"] = {
        "gains": [1.0] * 10,
        "coverage_before": [0.9] * 10,
        "coverage_after": [0.9] * 10,
        "samples": 300,
        "target": 0.9,
        "tolerance": 0.025,
        "windows": 16,
        "checkpoint": "run/best.pt",
        "seed": 3,
    }
    torch.save(ck, tmp_path / "calibrated.pt")
    export(tmp_path / "calibrated.pt", tmp_path / "out")
    lines = (tmp_path / "out/MODEL.md").read_text().split("## Reproduce")[1].splitlines()
    cal = [ln for ln in lines if ln.startswith("python -m touchdown_models.calibrate")]
    want = f"run/best.pt {tmp_path / 'calibrated.pt'} --samples 300 --target 0.9"
    assert len(cal) == 1 and want in cal[0] and cal[0].endswith("--seed 3"), lines
    # Between training and export, in that order.
    order = [ln.split()[2] for ln in lines if ln.startswith("python -m")]
    assert order == [
        "touchdown_models.train",
        "touchdown_models.calibrate",
        "touchdown_models.export",
    ]


def test_weights_file_rebuilds_the_exported_generator(trained: Path) -> None:
    g = load_generator(trained / "weights.pt")
    obs, z = rand(4, 10, 3, seed=5), rand(4, 4, seed=6, scale=1.0)
    want = session(trained / "generator.onnx").run(None, {"obs": obs.numpy(), "z": z.numpy()})[0]
    with torch.no_grad():
        np.testing.assert_allclose(g(obs, z).numpy(), want, atol=1e-4, rtol=0)


@pytest.mark.parametrize("true_gain", [2.0, 0.5])
def test_calibration_recovers_the_noise_gain_that_made_the_truth(true_gain: float) -> None:
    # Truths drawn from the model itself with its first step's noise scaled: calibration finds
    # the gain, and every step's coverage ends near the target.
    from touchdown_models.calibrate import calibrate, with_gains

    torch.manual_seed(0)
    g = Generator(_steps_cfg(), NORM).eval()
    # Strong noise weights, so the gain is visible above the untrained network's small spread.
    w = g.decoder.weight_ih_l0
    assert isinstance(w, torch.Tensor)
    with torch.no_grad():
        w[:, -2:] *= 20.0
    obs = rand(300, 10, 3, seed=4)
    true_gains = [true_gain] + [1.0] * 9
    with torch.no_grad():
        fut = with_gains(g, true_gains)(obs, rand(300, 20, seed=5, scale=1.0))
    val = torch.cat([obs, fut], dim=1)
    gains, before, after = calibrate(g, val, samples=200, tolerance=0.03)
    if true_gain > 1:
        assert before[0] < 0.8 and gains[0] > 1.3
    else:
        assert before[0] > 0.97 and gains[0] < 0.8
    assert all(abs(c - 0.9) <= 0.06 for c in after), after
