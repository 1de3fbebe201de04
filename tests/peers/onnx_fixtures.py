"""Writes tiny hand-made ONNX models for the Rust tests of model loading: one with the
generator's interface (obs [B,10,3], z [B,8] -> pred [B,10,3]; pred = obs + mean(z)) and
metadata, and ones with a wrong input name, a wrong shape and a wrong element type."""

from __future__ import annotations

import sys
from pathlib import Path

import onnx
from onnx import TensorProto, helper


def model(
    obs_name: str = "obs",
    obs_dims: tuple[str | int, ...] = ("B", 10, 3),
    dtype: int = TensorProto.FLOAT,
) -> onnx.ModelProto:
    obs = helper.make_tensor_value_info(obs_name, dtype, list(obs_dims))
    z = helper.make_tensor_value_info("z", dtype, ["B", 8])
    pred = helper.make_tensor_value_info("pred", dtype, ["B", 10, 3])
    axes = helper.make_tensor("axes", TensorProto.INT64, [1], [1])
    nodes = [
        helper.make_node("ReduceMean", ["z"], ["m"], axes=[1], keepdims=1),  # [B,1] (opset 17)
        helper.make_node("Unsqueeze", ["m", "axes"], ["m3"]),  # [B,1,1]
        helper.make_node("Add", [obs_name, "m3"], ["pred"]),
    ]
    g = helper.make_graph(nodes, "fixture", [obs, z], [pred], initializer=[axes])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    helper.set_model_props(
        m, {"touchdown.format": "touchdown.gan.v1", "dt": "0.1", "noise_dim": "8"}
    )
    onnx.checker.check_model(m)
    return m


def main() -> int:
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    onnx.save(model(), out / "good.onnx")
    onnx.save(model(obs_name="x"), out / "wrong_name.onnx")
    onnx.save(model(obs_dims=("B", 8, 3)), out / "wrong_shape.onnx")
    onnx.save(model(dtype=TensorProto.DOUBLE), out / "wrong_type.onnx")
    return 0


if __name__ == "__main__":
    sys.exit(main())
