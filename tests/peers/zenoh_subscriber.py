"""A non-Rust application: subscribes to a running pipeline's predictions with the
eclipse-zenoh Python client and decodes them from the schema files alone.

Each sample's zenoh encoding names its schema (application/json;<schema id>); the payload is
validated against schemas/wire/<schema id>.schema.json and printed as one JSON line.
Exits 0 after --count predictions, or with --until-ends once every named producer's end of
stream has arrived (then prints {"predictions": N} last); 3 if that did not happen within
--timeout seconds. --token declares a liveliness token once the subscription is declared, so a
gateway that waits for it forwards nothing before this client can hear it; with a token, each
end of stream is confirmed on touchdown/<site>/done/<producer>/<id> (the receipt a component
sends), and --linger-while KEY keeps the session open until that liveliness token (the
gateway's) is gone, so the receipts reach it before this client closes.

--user/--password-file/--ca make it a client of a secured router (ops/zenoh/router-secure.json5):
TLS checked against the CA, no client certificate, logged in with zenoh's usrpwd. These are the
zenoh keys an application sets.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import sys
import threading
from pathlib import Path
from typing import Any

import jsonschema
import zenoh


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", default="", help="endpoint to connect to")
    ap.add_argument(
        "--listen", default="", help="endpoint to listen on instead (the pipeline connects)"
    )
    ap.add_argument(
        "--key",
        required=True,
        action="append",
        help="key expression to subscribe to (repeatable)",
    )
    ap.add_argument("--schemas", required=True, type=Path)
    ap.add_argument("--count", type=int, default=20)
    ap.add_argument(
        "--schema",
        default="touchdown.prediction.v1",
        help="the messages counted and printed (the others are validated only)",
    )
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--until-ends", default="", help="comma-separated producer ids")
    ap.add_argument("--token", default="", help="touchdown/<site>/health/<id> to declare")
    ap.add_argument("--linger-while", default="", help="liveliness key to outlive")
    ap.add_argument("--ca", type=Path, help="CA certificate (PEM) of a TLS router")
    ap.add_argument("--user", default="", help="zenoh usrpwd user")
    ap.add_argument("--password-file", type=Path, help="its password")
    ap.add_argument("--ready-file", type=Path, help="created once the subscription is declared")
    a = ap.parse_args()
    until_ends = {p for p in a.until_ends.split(",") if p}

    # Watchdog: never hang the test.
    threading.Timer(a.timeout, lambda: os._exit(3)).start()

    validators: dict[str, jsonschema.Draft202012Validator] = {}

    def validator(schema_id: str) -> jsonschema.Draft202012Validator:
        if schema_id not in validators:
            doc = json.loads((a.schemas / f"{schema_id}.schema.json").read_text())
            validators[schema_id] = jsonschema.Draft202012Validator(doc)
        return validators[schema_id]

    conf = zenoh.Config()
    # A client of a secured router; a peer of the pipeline's processes otherwise.
    conf.insert_json5("mode", '"client"' if a.user else '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([a.connect] if a.connect else []))
    if a.ca:
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(a.ca)))
    if a.user and a.password_file:
        password = a.password_file.read_text().strip()
        conf.insert_json5(
            "transport/auth/usrpwd",
            json.dumps({"user": a.user, "password": password}),
        )
    conf.insert_json5("listen/endpoints", json.dumps([a.listen] if a.listen else []))
    conf.insert_json5("scouting/multicast/enabled", "false")
    got = 0
    ended: set[str] = set()
    try:
        with zenoh.open(conf) as session:
            # Every key's samples into one queue, read in arrival order.
            samples: queue.Queue[zenoh.Sample] = queue.Queue()
            subs = [session.declare_subscriber(k, samples.put) for k in a.key]
            gone = threading.Event()
            if a.linger_while:

                def on_token(sample: zenoh.Sample) -> None:
                    if sample.kind == zenoh.SampleKind.DELETE:
                        gone.set()

                watch = session.liveliness().declare_subscriber(a.linger_while, on_token)
            # Declared after the subscriber, on the same session: whoever sees it sees the
            # subscription too.
            token = session.liveliness().declare_token(a.token) if a.token else None
            if a.ready_file:
                a.ready_file.write_text("subscribed\n")
            while True:
                sample = samples.get()
                encoding = str(sample.encoding)
                mime, _, schema_id = encoding.partition(";")
                if mime != "application/json" or not schema_id:
                    print(f"unexpected encoding {encoding!r}", file=sys.stderr)
                    return 2
                msg: dict[str, Any] = json.loads(sample.payload.to_bytes())
                validator(schema_id).validate(msg)
                if schema_id == "touchdown.eos.v1":
                    ended.add(msg["producer"])
                    if a.token:
                        prefix, _, me = a.token.rpartition("/health/")
                        session.put(f"{prefix}/done/{msg['producer']}/{me}", b"")
                    if until_ends and until_ends <= ended:
                        break
                    continue
                if schema_id != a.schema:
                    continue
                got += 1
                if until_ends:
                    continue
                print(
                    json.dumps({"key": str(sample.key_expr), "schema": schema_id, "msg": msg}),
                    flush=True,
                )
                if got >= a.count:
                    break
            if until_ends:
                print(json.dumps({"predictions": got}), flush=True)
            if a.linger_while:
                gone.wait()
                del watch
            del token
            del subs
    except zenoh.ZError as e:
        # zenoh's close can time out on a TLS link; everything received is printed already.
        if "close" not in str(e):
            raise
        print(f"closing the session: {e}", file=sys.stderr)
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
