"""One attack, or one authorised action, against a running secured zenoh router
(ops/zenoh/router-secure.json5), with the eclipse-zenoh Python client in client mode.

Prints ONE JSON line and exits 0 whenever the probe ran, whatever its outcome:
  {"as": "none", "reachable": true, "opened": false, "error": "..."}    the session was refused
  {"as": "user", "reachable": true, "opened": true, "received": 0, "keys": []}   --subscribe
  {"as": "user", "reachable": true, "opened": true, "put": 50}                   --put
"reachable": a plain TCP connect to the endpoint's address succeeded (zenoh's error is the same
"Unable to connect" whether the router refused the session or nothing listens, so a refusal test
should also require reachable: true).
"received" counts the PUT samples delivered within --seconds ("keys": the distinct keys, sorted,
at most 20). "put" counts the puts the client attempted: the router may still have dropped them
(its ACL is silent), so a test checks delivery with a second probe subscribed as an authorised
identity. Exit 2: bad arguments; 3: the probe itself did not finish within --timeout.

Identities (--as), all over TLS, verifying the router's certificate with --ca:
  none      no client certificate and no user/password.
  foreign   --cert/--key (a certificate from another CA); --user/--password-file optional, so
            that the certificate alone is what gets it refused.
  wrongpw   --user, and a password that is certainly wrong: the --password-file's content with
            "-wrong" appended (or "wrong" without a file); --cert/--key optional.
  user      --user with its --password-file (the file holds the password; surrounding blanks and
            a final newline are ignored); --cert/--key optional (a host presents both).
--put uses session.put by default (each sample reaches the router, so the router's ACL is what
stops a forged one); --publisher uses declare_publisher, as touchdown's producers do.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

IDENTITIES = ["none", "foreign", "wrongpw", "user"]


def config(a: argparse.Namespace) -> zenoh.Config:
    """A client-mode config for the identity and endpoint the arguments name."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
    conf.insert_json5("connect/timeout_ms", "0")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    tls: dict[str, Any] = {"root_ca_certificate": str(a.ca)}
    if a.cert is not None:
        tls.update(
            enable_mtls=True,
            connect_certificate=str(a.cert),
            connect_private_key=str(a.key),
        )
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    if a.user:
        secret = a.password_file.read_text().strip() if a.password_file else ""
        password = secret + "-wrong" if a.as_ == "wrongpw" else secret
        if a.as_ == "wrongpw" and not secret:
            password = "wrong"
        usrpwd = {"user": a.user, "password": password}
        conf.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    return conf


def reachable(endpoint: str) -> bool:
    """Whether a plain TCP connection to the endpoint's address succeeds: tells "the router
    refused the session" from "nothing listens there", which zenoh reports alike."""
    address = endpoint.partition("/")[2].split("#")[0].split("?")[0]
    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=2.0):
            return True
    except (OSError, ValueError):
        return False


def check(a: argparse.Namespace, ap: argparse.ArgumentParser) -> None:
    """Rejects combinations that would not probe what --as says."""
    if (a.cert is None) != (a.key is None):
        ap.error("--cert and --key go together")
    if a.as_ == "none" and (a.cert or a.user or a.password_file):
        ap.error("--as none takes no --cert/--key/--user/--password-file")
    if a.as_ == "foreign" and a.cert is None:
        ap.error("--as foreign needs --cert/--key (from another CA)")
    if a.as_ in ("wrongpw", "user") and not a.user:
        ap.error(f"--as {a.as_} needs --user")
    if a.as_ == "user" and a.password_file is None:
        ap.error("--as user needs --password-file")
    if a.password_file and not a.user:
        ap.error("--password-file needs --user")
    if (a.subscribe is None) == (a.put is None):
        ap.error("give exactly one of --subscribe KEYEXPR, --put KEY")


def subscribe(session: zenoh.Session, keyexpr: str, seconds: float) -> dict[str, Any]:
    """Counts the PUT samples delivered on `keyexpr` within `seconds`."""
    keys: set[str] = set()
    received = 0
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        nonlocal received
        if sample.kind == zenoh.SampleKind.PUT:
            with lock:
                received += 1
                keys.add(str(sample.key_expr))

    sub = session.declare_subscriber(keyexpr, on_sample)
    time.sleep(seconds)
    with lock:
        result: dict[str, Any] = {"received": received, "keys": sorted(keys)[:20]}
    del sub
    return result


def put(session: zenoh.Session, a: argparse.Namespace) -> int:
    """Puts --count samples on --put; returns how many were attempted."""
    time.sleep(a.settle)
    publisher = session.declare_publisher(a.put) if a.publisher else None
    if publisher is not None:
        time.sleep(a.settle)  # the router's answer to its interest (matching subscribers)
    attempted = 0
    for i in range(a.count):
        payload = json.dumps({"probe": a.as_, "seq": i}).encode()
        if publisher is not None:
            publisher.put(payload)
        else:
            session.put(a.put, payload)
        attempted += 1
        time.sleep(a.interval)
    return attempted


def main() -> int:
    ap = argparse.ArgumentParser(description="One attack or authorised action on a router.")
    ap.add_argument("--as", dest="as_", required=True, choices=IDENTITIES)
    ap.add_argument("--connect", required=True, help="e.g. tls/127.0.0.1:7448")
    ap.add_argument("--ca", required=True, type=Path, help="CA that signed the router's cert")
    ap.add_argument("--cert", type=Path, help="client certificate (PEM): mutual TLS")
    ap.add_argument("--key", type=Path, help="its private key (PEM)")
    ap.add_argument("--user", default="")
    ap.add_argument("--password-file", type=Path)
    ap.add_argument("--subscribe", metavar="KEYEXPR")
    ap.add_argument("--seconds", type=float, default=2.0, help="how long to subscribe")
    ap.add_argument("--put", metavar="KEY")
    ap.add_argument("--count", type=int, default=50)
    ap.add_argument("--interval", type=float, default=0.02, help="seconds between puts")
    ap.add_argument("--settle", type=float, default=0.5, help="seconds before the first put")
    ap.add_argument("--publisher", action="store_true", help="put through declare_publisher")
    ap.add_argument("--timeout", type=float, default=60.0)
    a = ap.parse_args()
    check(a, ap)

    # Watchdog: never hang the test.
    threading.Timer(a.timeout, lambda: os._exit(3)).start()

    out: dict[str, Any] = {"as": a.as_, "reachable": reachable(a.connect)}
    try:
        session = zenoh.open(config(a))
    except zenoh.ZError as e:  # refused (TLS, usrpwd), unreachable, or a bad config value
        out.update(opened=False, error=str(e))
        print(json.dumps(out), flush=True)
        os._exit(0)
    out["opened"] = True
    with session:
        if a.subscribe is not None:
            out.update(subscribe(session, a.subscribe, a.seconds))
        else:
            out["put"] = put(session, a)
    print(json.dumps(out), flush=True)
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
