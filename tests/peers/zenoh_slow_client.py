"""An application that cannot keep up, with the eclipse-zenoh Python client: a peer listening
on --listen (the pipeline connects to it), subscribed to --key with a callback that sleeps
--delay seconds a sample, or with --stall never returns from its first sample.

After every sample it rewrites --status with {"received": N, "gaps": G}: N samples given to the
callback, G predictions it can tell it missed (per model and vehicle, the window_seq numbers it
skipped). A stuck callback stops updating it; the test reads what it got from outside.
--ready-file is created once the subscription is declared. Killed by the test when done.
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time
from pathlib import Path
from typing import Any

import zenoh


class Counter:
    """What the callback was given, written out atomically after each sample."""

    def __init__(self, status: Path) -> None:
        self.status = status
        self.received = 0
        self.gaps = 0
        self.last: dict[tuple[str, str], int] = {}

    def take(self, payload: bytes) -> None:
        self.received += 1
        try:
            msg: dict[str, Any] = json.loads(payload)
        except ValueError:
            return
        if "window_seq" in msg and "model" in msg:
            key = (str(msg["model"]), str(msg["vehicle"]))
            seq = int(msg["window_seq"])
            last = self.last.get(key)
            if last is not None and seq > last + 1:
                self.gaps += seq - last - 1
            self.last[key] = seq
        tmp = self.status.with_suffix(".tmp")
        tmp.write_text(json.dumps({"received": self.received, "gaps": self.gaps}))
        os.replace(tmp, self.status)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--listen", required=True, help="zenoh endpoint, e.g. tcp/127.0.0.1:7460")
    ap.add_argument("--key", required=True)
    ap.add_argument("--delay", type=float, default=0.02, help="seconds a sample")
    ap.add_argument("--stall", action="store_true", help="never return from the first sample")
    ap.add_argument("--status", required=True, type=Path)
    ap.add_argument("--ready-file", required=True, type=Path)
    ap.add_argument("--timeout", type=float, default=600.0)
    a = ap.parse_args()
    # Watchdog: never outlive the test.
    threading.Timer(a.timeout, lambda: os._exit(3)).start()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([a.listen]))
    conf.insert_json5("connect/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    counter = Counter(a.status)
    never = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        counter.take(sample.payload.to_bytes())
        if a.stall:
            never.wait()
        else:
            time.sleep(a.delay)

    session = zenoh.open(conf)
    sub = session.declare_subscriber(a.key, on_sample)
    a.ready_file.write_text("subscribed\n")
    never.wait()
    del sub
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
