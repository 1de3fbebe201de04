"""Exports a training checkpoint to ONNX (`python -m touchdown_models.export CHECKPOINT OUT_DIR`).

Writes, all with a dynamic batch axis B and raw site-frame coordinates in and out:

- `generator.onnx`: obs [B,10,3], z [B,D] -> pred [B,10,3] (absolute points).
- `encoder.onnx`: obs [B,10,3] -> h [B,H] (the encoder LSTM's final hidden state), last_point
  [B,3] (obs[:, 9]) and last_disp [B,3] (obs[:, 9] - obs[:, 8]).
- `decoder.onnx`: h, last_point, last_disp, z -> pred. encoder then decoder == generator, so a
  caller encodes a window once and decodes it K times with K noise draws.
- `discriminator.onnx`: traj [B,20,3] -> score [B] (a logit, real high).
- `parity.json`: 8 fixed inputs and PyTorch's outputs, for the Rust side to check ONNX Runtime.
- `MODEL.md`: the model card.

Every .onnx carries the metadata_props listed in `metadata()`.
"""

from __future__ import annotations

import json
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime as ort
import torch
from torch import Tensor, nn

from touchdown_models.checkpoint import Checkpoint
from touchdown_models.checkpoint import load as load_checkpoint
from touchdown_models.data import HORIZON
from touchdown_models.gan import (
    Decoder,
    Discriminator,
    Encoder,
    GanConfig,
    Generator,
    Normalization,
    n_params,
)

FORMAT = "touchdown.gan.v1"
FRAME = "site-enu"
OPSET = 17
PARITY_SEED = 20230123
ENC_OUT = ["h", "last_point", "last_disp"]
TOL, REL_TOL = 1e-4, 1e-6  # parity: |onnx - torch| <= TOL + REL_TOL * |torch|


def _dt_text(dt: float | None) -> str:
    # "%g" writes 1 and 0.1, which both Rust's and Python's float parsers read back exactly.
    return "none" if dt is None else f"{dt:g}"


def _last_epoch(ck: Checkpoint) -> Mapping[str, Any]:
    # Checkpoints from older code may lack some of today's statistics: read them with .get.
    return ck["history"][-1] if ck["history"] else {}


def metadata(ck: Checkpoint, role: str) -> dict[str, str]:
    meta = ck["meta"]
    cfg = ck["config"]
    last = _last_epoch(ck)
    return {
        "touchdown.format": FORMAT,
        "touchdown.role": role,
        "dt": _dt_text(meta["dt"]),
        "frame": FRAME,
        "noise_dim": str(cfg["noise_dim"]),
        "noise_scale": repr(float(cfg["noise_scale"])),
        "mode": cfg["mode"],
        "normalization": json.dumps(ck["normalization"]),
        "dataset": json.dumps(
            {
                "files": meta["dataset"],
                "index": meta["index"],
                "kind": meta["kind"],
                "max_gap": meta["max_gap"],
                "stride": meta["stride"],
                "exclude_flights": meta["exclude_flights"],
                "n_train": meta["n_train"],
                "n_val": meta["n_val"],
            }
        ),
        "split": json.dumps(meta["split"]),
        "code_version": meta["code_version"],
        "val_ade": json.dumps(last.get("val_ade", [])),
        "val_ade_mean": json.dumps(last.get("val_ade_mean", [])),
        "val_coverage90": json.dumps(last.get("val_coverage90", [])),
        "val_ade_single": json.dumps(last.get("val_ade_single", [])),
        "val_ade_best20": json.dumps(last.get("val_ade_best20", [])),
        "config": json.dumps(cfg),
        "epoch": str(ck["epoch"]),
        "selected": meta.get("selected", f"epoch {ck['epoch']}"),
    }


def _onnx_export(
    m: nn.Module, args: tuple[Tensor, ...], path: Path, inputs: list[str], outputs: list[str]
) -> None:
    # The tracer warns that LSTM shapes and size checks become constants, and that an LSTM
    # exported at batch > 1 may not generalise; the tests run every graph at B=1 and B=5.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*might cause the trace to be incorrect.*")
        warnings.filterwarnings("ignore", message=".*batch_size other than 1.*")
        warnings.simplefilter("ignore", category=DeprecationWarning)
        _export_quiet(m, args, path, inputs, outputs)


def _export_quiet(
    m: nn.Module, args: tuple[Tensor, ...], path: Path, inputs: list[str], outputs: list[str]
) -> None:
    torch.onnx.export(
        m,
        args,
        str(path),
        input_names=inputs,
        output_names=outputs,
        dynamic_axes={n: {0: "B"} for n in inputs + outputs},
        opset_version=OPSET,
        dynamo=False,  # the TorchScript exporter keeps one copy of the LSTM weights
    )


def _tag(path: Path, props: dict[str, str], doc: str) -> None:
    model = onnx.load(str(path))
    del model.metadata_props[:]
    for k, v in props.items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    model.doc_string = doc
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def session(path: Path) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def load_models(ck: Checkpoint) -> tuple[Generator, Discriminator]:
    cfg = GanConfig.from_json(ck["config"])
    norm = Normalization.from_json(ck["normalization"])
    g, d = Generator(cfg, norm), Discriminator(cfg, norm)
    g.load_state_dict(ck["generator"])
    d.load_state_dict(ck["discriminator"])
    return g.eval(), d.eval()


def load_generator(path: Path) -> Generator:
    """The generator of an export's `weights.pt`, in eval mode."""
    w = torch.load(path, weights_only=True)
    if w.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} weights file")
    g = Generator(GanConfig.from_json(w["config"]), Normalization.from_json(w["normalization"]))
    g.load_state_dict(w["generator"])
    return g.eval()


def _floats(t: Tensor) -> Any:
    return t.detach().to(torch.float32).tolist()


def _card(
    ck: Checkpoint,
    g: Generator,
    d: Discriminator,
    sizes: dict[str, int],
    diffs: dict[str, float],
    checkpoint: Path,
    out_dir: Path,
) -> str:
    meta, cfg, opts = ck["meta"], ck["config"], ck["options"]
    last = _last_epoch(ck)
    rows = []
    for k in range(HORIZON):

        def cell(key: str, k: int = k) -> str:
            v = last.get(key)
            return "" if not v else f"{v[k]:.4g}"

        rows.append(
            f"| {k + 1} | {cell('val_ade_mean')} | {cell('val_ade')} | {cell('val_ade_single')}"
            f" ± {cell('val_ade_single_std')} | {cell('val_ade_best20')} | {cell('val_ade_cv')}"
            f" | {cell('val_coverage90')} |"
        )
    argv = " ".join(meta["argv"])
    files = "\n".join(f"| `{n}` | {s} |" for n, s in sizes.items())
    resumed = meta.get("resumed_at")
    files_txt = ", ".join(f"`{f}`" for f in meta["dataset"])
    index_txt = "" if meta["index"] is None else f", labelled by `{meta['index']}`"
    gap_txt = "" if meta["max_gap"] is None else f", max gap {meta['max_gap']} s"
    worst = max(diffs.values())
    declared = meta.get("dt_declared_after_training")
    dt_note = " (declared after training)" if declared else ""
    dt_arg = f" --dt {meta['dt']:g}" if declared else ""
    dt_txt = f"{_dt_text(meta['dt'])}{gap_txt}{dt_note}"
    cal = meta.get("calibration")
    cal_txt = (
        "none"
        if not cal
        else f"per-step noise gains {' '.join(f'{v:.2f}' for v in cal['gains'])} fitted by "
        f"`touchdown_models.calibrate` on the {cal['windows']} validation windows with "
        f"{cal['samples']} samples (target coverage {cal['target']} ± {cal['tolerance']}): "
        f"coverage {' '.join(f'{v:.2f}' for v in cal['coverage_before'])} before, "
        f"{' '.join(f'{v:.2f}' for v in cal['coverage_after'])} after; the table below is "
        "from training, before it"
    )
    # A calibrated checkpoint is made from a trained one: that step belongs in the reproduce lines.
    cal_cmd = (
        ""
        if not cal or "checkpoint" not in cal
        else f"python -m touchdown_models.calibrate {cal['checkpoint']} {checkpoint} "
        f"--samples {cal['samples']} --target {cal['target']} --tolerance {cal['tolerance']} "
        f"--seed {cal['seed']}\n"
    )
    return f"""# GAN model `{FORMAT}` (mode `{cfg["mode"]}`)

Trained by `touchdown_models.train` (code `{meta["code_version"]}`), exported by
`touchdown_models.export` (ONNX opset {OPSET}, dynamic batch). Inputs and outputs are raw
coordinates in the site frame (`{FRAME}`, the pad at the origin); the normalisation is inside the
graphs.

## Data and split

- Files: {files_txt} ({meta["kind"]}{index_txt}).
- dt: {dt_txt}; stride {meta["stride"]} (every n-th trajectory of a flight);
  excluded flights: {", ".join(meta["exclude_flights"]) or "none"}.
- Split: {meta["split"]["text"]}.
- {meta["n_train"]} training trajectories from {meta["n_train_flights"]} flights,
  {meta["n_val"]} validation trajectories from {len(meta["split"]["val_flights"])} flights
  (listed in the `split` metadata).

## Sizes and parameters

- Config: `{json.dumps(cfg)}`.
- Normalisation: `{json.dumps(ck["normalization"])}`.
- Generator {n_params(g)} parameters, discriminator {n_params(d)}.
- Exported: {meta.get("selected", f"epoch {ck['epoch']}")}.
- Noise calibration: {cal_txt}.
- Training: `{json.dumps(opts)}`; {ck["epoch"]} epochs in {meta["train_seconds"]:.1f} s
  (one thread, validation excluded){"" if not resumed else f"; resumed after epochs {resumed}"}.
- ONNX Runtime vs PyTorch on `parity.json`'s 8 inputs: max abs difference {worst:.3g}.

| file | bytes |
|---|---|
{files}

## Validation (after the last epoch)

Per-point error ||pred_k - truth_k|| on the validation trajectories: of the mean of 20 noise
draws (the point prediction; 10 antithetic pairs: the `gan` stage also stratifies them, see
`touchdown eval --noise`), of a draw on average, of one draw (± std over trajectories), of the
best of 20 (the draw with the lowest ADE per trajectory) and of constant velocity; and the
spread's coverage (the share of truths nearer the 20 draws' mean than their 90th-percentile
distance to it; see `touchdown eval`).

| point | error of the mean of 20 | mean error of a draw | single | best of 20 | CV | coverage |
|---|---|---|---|---|---|---|
{chr(10).join(rows)}

## Reproduce

From the directory it was run in (the export runs at the end of training):

```sh
{argv}
{cal_cmd}python -m touchdown_models.export {checkpoint} {out_dir}{dt_arg}
```
"""


def export(checkpoint: Path, out_dir: Path, dt: float | None = None) -> list[Path]:
    """Writes the four graphs, parity.json and MODEL.md to out_dir; returns their paths.

    `dt` declares the step of a model trained on window files without `--dt`: their rows carry
    no time, so the step is metadata only and the training is the same. A flight model's dt is
    its resampling step, fixed by its training, so it is refused there."""
    torch.set_num_threads(1)
    ck = load_checkpoint(checkpoint)
    if dt is not None:
        if ck["meta"]["kind"] != "windows" or not dt > 0:
            raise ValueError(
                f"--dt {dt}: only a positive step, for a model trained on window files"
                f" (this one: {ck['meta']['kind']})"
            )
        meta = ck["meta"].copy()
        meta["dt"] = dt
        meta["dt_declared_after_training"] = True
        ck["meta"] = meta
    g, d = load_models(ck)
    cfg = g.cfg
    out_dir.mkdir(parents=True, exist_ok=True)

    traj = torch.tensor(np.asarray(ck["parity_traj"]), dtype=torch.float32)
    obs = traj[:, :HORIZON].contiguous()
    z = torch.randn(len(traj), cfg.noise_dim, generator=torch.Generator().manual_seed(PARITY_SEED))
    with torch.no_grad():
        pred = g(obs, z)
        enc = g.encode(obs)
        score = d(traj)

    paths = {r: out_dir / f"{r}.onnx" for r in ("generator", "encoder", "decoder", "discriminator")}
    _onnx_export(g, (obs, z), paths["generator"], ["obs", "z"], ["pred"])
    _onnx_export(Encoder(g), (obs,), paths["encoder"], ["obs"], ENC_OUT)
    _onnx_export(Decoder(g), (*enc, z), paths["decoder"], [*ENC_OUT, "z"], ["pred"])
    _onnx_export(d, (traj,), paths["discriminator"], ["traj"], ["score"])
    docs = {
        "generator": "obs [B,10,3], z [B,D] ~ N(0,1) -> pred [B,10,3] absolute site-frame points",
        "encoder": "obs [B,10,3] -> h [B,H] encoder LSTM final hidden state, last_point [B,3] "
        "obs[:,9], last_disp [B,3] obs[:,9]-obs[:,8]",
        "decoder": "h [B,H], last_point [B,3], last_disp [B,3] (from encoder.onnx), "
        "z [B,D] ~ N(0,1) -> pred [B,10,3]",
        "discriminator": "traj [B,20,3] -> score [B], a logit: real trajectories score high",
    }
    for role, p in paths.items():
        _tag(p, metadata(ck, role), docs[role])

    # The same inputs through ONNX Runtime, so the export is checked where it is made.
    o = {k: v.numpy() for k, v in {"obs": obs, "z": z, "traj": traj}.items()}
    e = {n: t.numpy() for n, t in zip(ENC_OUT, enc, strict=True)}
    got_pred = session(paths["generator"]).run(None, {"obs": o["obs"], "z": o["z"]})[0]
    got_enc = session(paths["encoder"]).run(None, {"obs": o["obs"]})
    got_dec = session(paths["decoder"]).run(
        None, {**dict(zip(ENC_OUT, got_enc, strict=True)), "z": o["z"]}
    )[0]
    got_score = session(paths["discriminator"]).run(None, {"traj": o["traj"]})[0]
    pairs = {
        "pred": (got_pred, pred.numpy()),
        "encoder+decoder vs pred": (got_dec, pred.numpy()),
        "score": (got_score, score.numpy()),
        **{n: (got_enc[i], e[n]) for i, n in enumerate(ENC_OUT)},
    }
    diffs = {k: float(np.abs(a - b).max()) for k, (a, b) in pairs.items()}
    bad = [
        k for k, (a, b) in pairs.items() if not np.all(np.abs(a - b) <= TOL + REL_TOL * np.abs(b))
    ]
    parity = {
        "format": FORMAT,
        "note": "PyTorch outputs for these inputs; ONNX Runtime must match: |got - want| <= "
        "tolerance + rel_tolerance * |want| (float32 spacing is 6e-5 at |x| = 500, the scale "
        "of the simulated sets)",
        "tolerance": TOL,
        "rel_tolerance": REL_TOL,
        "inputs": {"obs": _floats(obs), "z": _floats(z), "traj": _floats(traj)},
        "outputs": {
            "pred": _floats(pred),
            "score": _floats(score),
            **{n: _floats(t) for n, t in zip(ENC_OUT, enc, strict=True)},
        },
        "onnxruntime_max_abs_diff": diffs,
    }
    parity_path = out_dir / "parity.json"
    parity_path.write_text(json.dumps(parity) + "\n")
    if bad:
        raise RuntimeError(f"ONNX Runtime differs from PyTorch beyond tolerance in {bad}: {diffs}")

    # The generator's weights for PyTorch (eager comparisons in `touchdown bench gan`, or
    # fine-tuning): config, normalisation and state dict, loaded by load_generator().
    weights = out_dir / "weights.pt"
    torch.save(
        {
            "format": FORMAT,
            "config": ck["config"],
            "normalization": ck["normalization"],
            "generator": g.state_dict(),
        },
        weights,
    )
    sizes = {p.name: p.stat().st_size for p in [*paths.values(), weights]}
    card = out_dir / "MODEL.md"
    card.write_text(_card(ck, g, d, sizes, diffs, checkpoint, out_dir))
    return [*paths.values(), weights, parity_path, card]


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    dt: float | None = None
    if len(args) == 4 and args[2] == "--dt":
        dt = float(args[3])
        args = args[:2]
    if len(args) != 2 or args[0] in ("-h", "--help"):
        print(
            "usage: python -m touchdown_models.export CHECKPOINT OUT_DIR [--dt SECONDS]",
            file=sys.stderr,
        )
        return 2
    for p in export(Path(args[0]), Path(args[1]), dt):
        print(f"wrote {p} ({p.stat().st_size} bytes)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
