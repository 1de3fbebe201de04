"""The int8 decoder (`touchdown_models.quantize`) of the shipped gan-demo model: the exact
float32 rewrite it starts from, its op types, its metadata, and its outputs against float32 on
the model's parity inputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime as ort
from touchdown_models.quantize import gemm_to_matmul, op_counts, quantize_decoder

MODEL = Path(__file__).resolve().parents[1] / "gan-demo"


def session(model: str | bytes) -> Any:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    return ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])


def decoder_inputs() -> dict[str, np.ndarray]:
    """The encoder's state for parity.json's windows, and their noise."""
    parity = json.loads((MODEL / "parity.json").read_text())["inputs"]
    obs = np.asarray(parity["obs"], dtype=np.float32)
    enc = session(str(MODEL / "encoder.onnx"))
    names = [o.name for o in enc.get_outputs()]
    state = dict(zip(names, enc.run(None, {"obs": obs}), strict=True))
    state["z"] = np.asarray(parity["z"], dtype=np.float32)
    return state


def test_the_gemm_rewrite_is_exact_in_float32() -> None:
    model = onnx.load(str(MODEL / "decoder.onnx"))
    assert gemm_to_matmul(model) > 0
    assert not any(n.op_type == "Gemm" for n in model.graph.node)
    feed = decoder_inputs()
    want = session(str(MODEL / "decoder.onnx")).run(["pred"], feed)[0]
    got = session(model.SerializeToString()).run(["pred"], feed)[0]
    np.testing.assert_allclose(got, want, atol=1e-6, rtol=0)


def test_the_int8_decoder_quantises_every_lstm_keeps_the_metadata_and_stays_near_f32(
    tmp_path: Path,
) -> None:
    d = tmp_path / "gan"
    shutil.copytree(MODEL, d, ignore=shutil.ignore_patterns("*.int8.onnx"))
    out = quantize_decoder(d)
    ops = op_counts(out)
    assert ops["DynamicQuantizeLSTM"] == 10, ops
    assert "LSTM" not in ops and "Gemm" not in ops, ops
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    want_meta = {p.key: p.value for p in onnx.load(str(MODEL / "decoder.onnx")).metadata_props}
    assert meta == want_meta
    feed = decoder_inputs()
    f32 = session(str(MODEL / "decoder.onnx")).run(["pred"], feed)[0]
    int8 = session(str(out)).run(["pred"], feed)[0]
    # Not equal (int8), but within millimetres of f32: the points are metres from the pad.
    err = np.abs(int8 - f32).max()
    assert 0 < err < 5e-3, err
    # The shipped copy is what this code writes.
    assert out.read_bytes() == (MODEL / "decoder.int8.onnx").read_bytes()
