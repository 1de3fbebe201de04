"""Sorts a `perf report --no-children --sort dso,sym --stdio` listing into categories of self
time, first match wins, and prints them as a markdown table with the top symbols of each.

    python3 ops/profile_categories.py out/profile/report.txt
"""

import re
import sys
from collections import defaultdict

# (category, what matches: a regular expression on "dso symbol")
CATEGORIES: list[tuple[str, str]] = [
    ("model work (ONNX Runtime)", r"libonnxruntime"),
    ("kernel (wake-ups, switches, syscalls)", r"\[kernel|kallsyms"),
    (
        "allocation and copies",
        r"malloc|free|realloc|memmove|memcpy|memset|__libc_calloc|_int_|alloc::|RawVec|clone",
    ),
    ("JSON (serde_json and its number formatting)", r"serde_json|serde::|zmij|ryu|itoa"),
    ("zenoh routing and sessions", r"zenoh|keyexpr"),
    ("Parquet, Arrow, zstd", r"parquet|arrow|zstd|ZSTD"),
    (
        "runtime, channels, locks",
        r"tokio|flume|crossbeam|parking_lot|futex|pthread|std::sync|std::thread|lock",
    ),
    ("iceoryx2", r"iceoryx"),
    ("our code (touchdown)", r"touchdown"),
    ("maths libraries (nalgebra, ndarray, libm)", r"nalgebra|ndarray|libm|exp|log|sqrt|pow"),
]

LINE = re.compile(r"^\s*([0-9.]+)%\s+(\S+)\s+\[[.k]\]\s+(.*)$")


def categorise(path: str) -> tuple[dict[str, float], dict[str, list[tuple[float, str]]]]:
    share: dict[str, float] = defaultdict(float)
    top: dict[str, list[tuple[float, str]]] = defaultdict(list)
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            m = LINE.match(line)
            if not m:
                continue
            pct, dso, sym = float(m.group(1)), m.group(2), m.group(3).strip()
            text = f"{dso} {sym}"
            name = next(
                (c for c, pattern in CATEGORIES if re.search(pattern, text)),
                "other",
            )
            share[name] += pct
            top[name].append((pct, sym[:70]))
    return share, top


def main() -> None:
    share, top = categorise(sys.argv[1])
    total = sum(share.values())
    with open(sys.argv[1], encoding="utf-8", errors="replace") as f:
        samples = [line.strip("# \n") for line in f if line.startswith("# Samples")]
    print(f"{', '.join(samples) or 'samples: not stated'}\n")
    print("| category | share of CPU samples | top symbols |\n|---|---|---|")
    for name, pct in sorted(share.items(), key=lambda kv: -kv[1]):
        syms = ", ".join(f"`{s}` {p:.1f}%" for p, s in sorted(top[name], reverse=True)[:3])
        print(f"| {name} | {pct / total * 100:.1f}% | {syms} |")


if __name__ == "__main__":
    main()
