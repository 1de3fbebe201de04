"""This machine's measured peak through ONNX Runtime: one large matrix product (f32 MatMul, and
int8 MatMulInteger, which VNNI runs) timed on 1 and 2 intra-op threads, median of --repeat runs.
The physical limit of the pipeline's model work is its FLOPs a window over these figures
(docs/performance.md).

    .venv/bin/python tests/peers/peak_flops.py [--n 1024] [--repeat 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper


def matmul_model(n: int, int8: bool) -> bytes:
    """A graph computing A @ B for two n x n inputs (f32, or int8 x int8 -> int32)."""
    if int8:
        a = helper.make_tensor_value_info("a", TensorProto.UINT8, [n, n])
        b = helper.make_tensor_value_info("b", TensorProto.INT8, [n, n])
        y = helper.make_tensor_value_info("y", TensorProto.INT32, [n, n])
        node = helper.make_node("MatMulInteger", ["a", "b"], ["y"])
    else:
        a = helper.make_tensor_value_info("a", TensorProto.FLOAT, [n, n])
        b = helper.make_tensor_value_info("b", TensorProto.FLOAT, [n, n])
        y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [n, n])
        node = helper.make_node("MatMul", ["a", "b"], ["y"])
    graph = helper.make_graph([node], "peak", [a, b], [y])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    data: bytes = model.SerializeToString()
    return data


def session(model: bytes, threads: int) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])


def gflops(n: int, int8: bool, threads: int, repeat: int) -> float:
    """Median G(FL)OP/s of an n x n x n product: 2 n^3 operations a run."""
    rng = np.random.default_rng(0)
    a: np.ndarray
    b: np.ndarray
    if int8:
        a = rng.integers(0, 255, size=(n, n), dtype=np.uint8)
        b = rng.integers(-127, 127, size=(n, n), dtype=np.int8)
    else:
        a = rng.standard_normal((n, n), dtype=np.float32)
        b = rng.standard_normal((n, n), dtype=np.float32)
    s = session(matmul_model(n, int8), threads)
    feed = {"a": a, "b": b}
    s.run(None, feed)  # warm-up: the first run packs and allocates
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        s.run(None, feed)
        times.append(time.perf_counter() - t)
    return 2.0 * n**3 / statistics.median(times) / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1024)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    print(
        f"ONNX Runtime {ort.__version__}, {args.n} x {args.n} x {args.n}, median of {args.repeat}"
    )
    print()
    print("| product | 1 thread | 2 threads |")
    print("|---|---|---|")
    for int8, name in [
        (False, "f32 MatMul (GFLOP/s)"),
        (True, "int8 MatMulInteger (GOP/s)"),
    ]:
        one = gflops(args.n, int8, 1, args.repeat)
        two = gflops(args.n, int8, 2, args.repeat)
        print(f"| {name} | {one:.1f} | {two:.1f} |")


if __name__ == "__main__":
    main()
