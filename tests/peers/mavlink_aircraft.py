"""MAVLink peers for touchdown's tests, on pymavlink (not the Rust crate touchdown parses with).

``send``: several aircraft, each with its own system id, MAVLink version and position message,
fly straight lines in the site's east-north-up frame and send them over a real UDP socket; each
finally reports ON_GROUND (touchdown). GLOBAL_POSITION_INT positions are made from ENU with
pymap3d's ``enu2geodetic`` (an independent geodesy). Options add bad input: garbage datagrams,
corrupted CRCs, truncated frames, unknown message ids, a flood from one aircraft, a position
jump and a reboot (vehicle time starting again). Every fix sent is printed as one JSON line.

``geodesy``: reads ``{"origin": [lat, lon, alt], "points": [[lat, lon, alt], ...]}`` on stdin,
prints pymap3d's ``geodetic2enu`` of each point as JSON.

``readtlog``: reads a ``.tlog`` with pymavlink's own log reader and prints one JSON line per
message: its type, system id, the record's timestamp and, for positions, the fields.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import time
from typing import Any

import pymap3d
from pymavlink import mavutil
from pymavlink.dialects.v10 import common as mav1
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mav2


def link(version: int, sysid: int) -> Any:
    mod = mav1 if version == 1 else mav2
    return mod.MAVLink(None, srcSystem=sysid, srcComponent=1)


def enu_at(sysid: int, t: float) -> tuple[float, float, float]:
    """Aircraft `sysid`'s straight line: east, north, up (m) at time t (s)."""
    return (float(sysid) + 0.5 * t, -2.0 + 0.25 * t, 10.0 - 0.3 * t)


def send(args: argparse.Namespace) -> None:
    host, port = args.to.rsplit(":", 1)
    dest = (host, int(port))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lat0, lon0, alt0 = args.origin
    aircraft = []
    for spec in args.aircraft:
        sysid, version, message = spec.split(":")
        aircraft.append((int(sysid), int(version), message))
    links = {a[0]: link(a[1], a[0]) for a in aircraft}
    out = sys.stdout

    def fix(
        sysid: int,
        version: int,
        message: str,
        t_ms: int,
        enu: tuple[float, float, float],
        rebooted: bool,
    ) -> bytes:
        m = links[sysid]
        e, n, u = enu
        if message == "local":
            msg = m.local_position_ned_encode(t_ms, n, e, -u, 0.0, 0.0, 0.0)
            rec: dict[str, Any] = {"x": e, "y": n, "z": u}
        else:
            lat, lon, alt = pymap3d.enu2geodetic(e, n, u, lat0, lon0, alt0)
            lat_e7, lon_e7, alt_mm = round(lat * 1e7), round(lon * 1e7), round(alt * 1e3)
            msg = m.global_position_int_encode(
                t_ms, lat_e7, lon_e7, alt_mm, round(u * 1e3), 0, 0, 0, 65535
            )
            # What the wire carries, back in ENU by pymap3d: the receiver must agree to ~1 cm.
            x, y, z = pymap3d.geodetic2enu(
                lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3, lat0, lon0, alt0
            )
            rec = {
                "x": float(x),
                "y": float(y),
                "z": float(z),
                "lat_e7": lat_e7,
                "lon_e7": lon_e7,
                "alt_mm": alt_mm,
            }
        rec.update(
            {
                "sysid": sysid,
                "version": version,
                "message": message,
                "t_ms": t_ms,
                "rebooted": rebooted,
            }
        )
        out.write(json.dumps(rec) + "\n")
        return bytes(msg.pack(m))

    gap = 1.0 / args.rate
    for i in range(args.count):
        for sysid, version, message in aircraft:
            t_ms = 1000 + i * 50
            enu = enu_at(sysid, t_ms / 1000.0)
            if args.jump is not None and sysid == args.jump and i == args.count // 2:
                enu = (enu[0] + 1000.0, enu[1], enu[2])  # 1 km in 50 ms
                out.write(json.dumps({"jump": sysid, "t_ms": t_ms}) + "\n")
                sock.sendto(fix_bytes_only(links[sysid], t_ms, enu), dest)
                continue
            rebooted = args.reboot is not None and sysid == args.reboot and i >= args.count // 2
            if rebooted:
                t_ms = 100 + (i - args.count // 2) * 50  # boot time from 0.1 s again
            sock.sendto(fix(sysid, version, message, t_ms, enu, rebooted), dest)
        time.sleep(gap)
    bad(sock, dest, args)
    if args.flood is not None:
        # Many frames a datagram (allowed by MAVLink over UDP), so the kernel's buffer is not
        # what limits them: the source's rate cap must.
        m = links[args.flood]
        for d in range(args.flood_datagrams):
            frames = b""
            for k in range(50):
                t_ms = 1_000_000 + (d * 50 + k) * 5
                e, n, u = enu_at(args.flood, 1000.0)
                frames += bytes(m.local_position_ned_encode(t_ms, n, e, -u, 0, 0, 0).pack(m))
            sock.sendto(frames, dest)
        out.write(json.dumps({"flood": args.flood, "fixes": args.flood_datagrams * 50}) + "\n")
    for sysid, version, _ in aircraft:
        mod = mav1 if version == 1 else mav2
        m = links[sysid]
        sock.sendto(
            bytes(m.extended_sys_state_encode(0, mod.MAV_LANDED_STATE_ON_GROUND).pack(m)), dest
        )
    out.flush()


def fix_bytes_only(m: Any, t_ms: int, enu: tuple[float, float, float]) -> bytes:
    e, n, u = enu
    return bytes(m.local_position_ned_encode(t_ms, n, e, -u, 0.0, 0.0, 0.0).pack(m))


def bad(sock: socket.socket, dest: tuple[str, int], args: argparse.Namespace) -> None:
    m = mav2.MAVLink(None, srcSystem=200, srcComponent=1)
    good = bytes(m.local_position_ned_encode(5, 0.0, 0.0, 0.0, 0, 0, 0).pack(m))
    for _ in range(args.garbage):
        sock.sendto(os.urandom(40).replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00"), dest)
    for _ in range(args.bad_crc):
        frame = bytearray(good)
        frame[-1] ^= 0xFF
        sock.sendto(bytes(frame), dest)
    for _ in range(args.truncated):
        sock.sendto(good[:-4], dest)
    a = apm.MAVLink(None, srcSystem=200, srcComponent=1)
    for _ in range(args.unknown):
        # AHRS (163) is ardupilotmega's, not common's.
        sock.sendto(bytes(a.ahrs_encode(0.1, 0, 0, 0, 0, 0, 0).pack(a)), dest)


def geodesy() -> None:
    q = json.load(sys.stdin)
    lat0, lon0, alt0 = q["origin"]
    out = []
    for lat, lon, alt in q["points"]:
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt, lat0, lon0, alt0)
        out.append([float(e), float(n), float(u)])
    json.dump(out, sys.stdout)


def readtlog(path: str) -> None:
    conn = mavutil.mavlink_connection(path)
    while True:
        msg = conn.recv_match()
        if msg is None:
            break
        rec: dict[str, Any] = {
            "type": msg.get_type(),
            "sysid": msg.get_srcSystem(),
            "time_us": round(msg._timestamp * 1e6),
        }
        if msg.get_type() == "LOCAL_POSITION_NED":
            rec.update({"t_ms": msg.time_boot_ms, "x": msg.x, "y": msg.y, "z": msg.z})
        sys.stdout.write(json.dumps(rec) + "\n")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("send")
    s.add_argument("--to", required=True, help="HOST:PORT")
    s.add_argument("--aircraft", nargs="+", required=True, help="SYSID:VERSION:local|global")
    s.add_argument("--origin", type=float, nargs=3, default=[47.397742, 8.545594, 488.0])
    s.add_argument("--count", type=int, default=40, help="fixes per aircraft")
    s.add_argument("--rate", type=float, default=100.0, help="rounds of fixes a second")
    s.add_argument("--garbage", type=int, default=0)
    s.add_argument("--bad-crc", type=int, default=0)
    s.add_argument("--truncated", type=int, default=0)
    s.add_argument("--unknown", type=int, default=0)
    s.add_argument("--flood", type=int, help="system id that floods")
    s.add_argument("--flood-datagrams", type=int, default=10)
    s.add_argument("--jump", type=int, help="system id that jumps 1 km once")
    s.add_argument("--reboot", type=int, help="system id whose time restarts halfway")
    sub.add_parser("geodesy")
    t = sub.add_parser("readtlog")
    t.add_argument("path")
    a = p.parse_args()
    if a.cmd == "send":
        send(a)
    elif a.cmd == "geodesy":
        geodesy()
    else:
        readtlog(a.path)


if __name__ == "__main__":
    main()
