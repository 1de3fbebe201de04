"""The int8 copy of a GAN model directory's decoder (`decoder.int8.onnx` beside `decoder.onnx`),
which `precision = "int8"` runs: ONNX Runtime's dynamic quantisation of the decoder's LSTMs only
(weights int8 per output channel, the input and hidden state quantised per call). The encoder,
the Linear layers and the discriminator stay float32: quantising any of them missed the accuracy
bar (models/README.md, "int8").

Two rewrites come first, because the exported decoder's 10 unrolled steps share their weights:
each Identity on a shared LSTM weight becomes a copy of it (ORT's LSTM quantiser takes only an
LSTM whose weights are initialisers: on the file as exported it converted 1 of the 10), and each
Gemm becomes MatMul + Add with its own transposed weight (the quantiser's own rewrite transposes
a shared weight once per Gemm, and the file then fails to load). The metadata (dt, noise_dim,
format) is kept: the Rust side reads it.

    .venv/bin/python -m touchdown_models.quantize models/gan-demo
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import onnx
from onnx import helper, numpy_helper
from onnxruntime.quantization import QuantType, quantize_dynamic

SOURCE = "decoder.onnx"
TARGET = "decoder.int8.onnx"


def fold_identities(model: onnx.ModelProto) -> int:
    """Replaces every Identity of an initialiser by a copy of it under the Identity's output
    name (a copy per node: the LSTM quantiser reshapes its weights in place)."""
    g = model.graph
    inits = {t.name: t for t in g.initializer}
    keep: list[onnx.NodeProto] = []
    n = 0
    for node in g.node:
        if node.op_type == "Identity" and node.input[0] in inits:
            copy = onnx.TensorProto()
            copy.CopyFrom(inits[node.input[0]])
            copy.name = node.output[0]
            g.initializer.append(copy)
            n += 1
        else:
            keep.append(node)
    del g.node[:]
    g.node.extend(keep)
    onnx.checker.check_model(model)
    return n


def gemm_to_matmul(model: onnx.ModelProto) -> int:
    """Rewrites every Gemm(A, B, C) with a constant B (alpha 1, transA 0) as MatMul(A, B') + C,
    B' = B transposed if transB, one transposed copy per initialiser however many Gemms share
    it. Exact in float32 (the same products and sums)."""
    g = model.graph
    inits = {t.name: t for t in g.initializer}
    nodes: list[onnx.NodeProto] = []
    n = 0
    for node in g.node:
        attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        if (
            node.op_type != "Gemm"
            or node.input[1] not in inits
            or attrs.get("transA", 0) != 0
            or float(attrs.get("alpha", 1.0)) != 1.0
        ):
            nodes.append(node)
            continue
        b = node.input[1]
        if attrs.get("transB", 0):
            t = f"{b}_transposed"
            if t not in inits:
                w = numpy_helper.to_array(inits[b]).T
                inits[t] = numpy_helper.from_array(np.ascontiguousarray(w), t)
                g.initializer.append(inits[t])
            b = t
        out = node.output[0]
        has_c = len(node.input) > 2 and node.input[2] != ""
        mm_out = f"{out}_MatMul" if has_c else out
        nodes.append(
            helper.make_node("MatMul", [node.input[0], b], [mm_out], f"{node.name}_MatMul")
        )
        if has_c:
            c = node.input[2]
            beta = float(attrs.get("beta", 1.0))
            if beta != 1.0:
                if c not in inits:
                    raise ValueError(f"{node.name}: beta {beta} on a non-constant C")
                scaled = numpy_helper.to_array(inits[c]) * np.float32(beta)
                c = f"{c}_beta"
                g.initializer.append(numpy_helper.from_array(scaled.astype(np.float32), c))
            nodes.append(helper.make_node("Add", [mm_out, c], [out], f"{node.name}_Add"))
        n += 1
    del g.node[:]
    g.node.extend(nodes)
    used = {i for node in g.node for i in node.input}
    keep = [t for t in g.initializer if t.name in used]
    del g.initializer[:]
    g.initializer.extend(keep)
    onnx.checker.check_model(model)
    return n


def restore_metadata(path: Path, meta: list[tuple[str, str]]) -> None:
    """Writes the original metadata_props back if the quantiser dropped or changed them."""
    model = onnx.load(str(path))
    if [(p.key, p.value) for p in model.metadata_props] == meta:
        return
    del model.metadata_props[:]
    for k, v in meta:
        model.metadata_props.add(key=k, value=v)
    onnx.save(model, str(path))


def quantize_decoder(model_dir: Path) -> Path:
    """Writes `decoder.int8.onnx` into `model_dir`; returns its path."""
    src, dst = model_dir / SOURCE, model_dir / TARGET
    model = onnx.load(str(src))
    meta = [(p.key, p.value) for p in model.metadata_props]
    gemm_to_matmul(model)
    fold_identities(model)
    quantize_dynamic(
        model,
        dst,
        op_types_to_quantize=["LSTM"],
        per_channel=True,
        weight_type=QuantType.QInt8,
        # The MatMuls that replaced Gemms have no inferred type; every tensor here is float32.
        extra_options={"DefaultTensorType": onnx.TensorProto.FLOAT},
    )
    restore_metadata(dst, meta)
    return dst


def op_counts(path: Path) -> Counter[str]:
    return Counter(n.op_type for n in onnx.load(str(path)).graph.node)


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("model_dir", type=Path, help="a GAN model directory (decoder.onnx)")
    args = ap.parse_args()
    dst = quantize_decoder(args.model_dir)
    ops = dict(sorted(op_counts(dst).items()))
    print(f"wrote {dst} ({dst.stat().st_size} bytes): {ops}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
