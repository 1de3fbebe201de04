"""A non-Rust application: subscribes to a running pipeline's predictions with the
eclipse-zenoh Python client and decodes them from the schema files alone.

Each sample's zenoh encoding names its schema (application/json;<schema id>); the payload is
validated against schemas/wire/<schema id>.schema.json and printed as one JSON line.
Exits 0 after --count predictions, 3 if they did not arrive within --timeout seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
from pathlib import Path
from typing import Any

import jsonschema
import zenoh


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--key", required=True)
    ap.add_argument("--schemas", required=True, type=Path)
    ap.add_argument("--count", type=int, default=20)
    ap.add_argument("--timeout", type=float, default=60.0)
    a = ap.parse_args()

    # Watchdog: never hang the test.
    threading.Timer(a.timeout, lambda: os._exit(3)).start()

    validators: dict[str, jsonschema.Draft202012Validator] = {}

    def validator(schema_id: str) -> jsonschema.Draft202012Validator:
        if schema_id not in validators:
            doc = json.loads((a.schemas / f"{schema_id}.schema.json").read_text())
            validators[schema_id] = jsonschema.Draft202012Validator(doc)
        return validators[schema_id]

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    got = 0
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(a.key)
        for sample in sub:
            encoding = str(sample.encoding)
            mime, _, schema_id = encoding.partition(";")
            if mime != "application/json" or not schema_id:
                print(f"unexpected encoding {encoding!r}", file=sys.stderr)
                return 2
            msg: dict[str, Any] = json.loads(sample.payload.to_bytes())
            validator(schema_id).validate(msg)
            if schema_id != "touchdown.prediction.v1":
                continue  # end of stream on the topic root
            print(
                json.dumps({"key": str(sample.key_expr), "schema": schema_id, "msg": msg}),
                flush=True,
            )
            got += 1
            if got >= a.count:
                break
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
