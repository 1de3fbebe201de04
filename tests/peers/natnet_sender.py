#!/usr/bin/env python3
"""Send NatNet FrameOfData (message id 7) datagrams carrying rigid bodies by UDP.

The frames are packed here with :mod:`struct` from the NatNet SDK bitstream
layout (no NatNet library does the packing: no PyPI package can serialize a
frame). With ``--self-check`` every datagram is first decoded by the official
OptiTrack Python sample decoder (PyPI ``natnetsdk==4.1.1``) and compared with
the values put in, so the bytes on the wire are confirmed by an implementation
other than the receiver's.

Each body starts at its ``--bodies`` position and moves at its ``--velocity``
(m/s). Frame ``n`` is stamped at ``t = n / rate`` seconds, and the position is
``start + velocity * t``. One JSON line per body and frame goes to stdout, with
the values as they are on the wire (rounded to float32). Write a value that
starts with "-" (a negative body id) as ``--velocity=-7:0,1,0``.
"""

from __future__ import annotations

import argparse
import json
import socket
import struct
import sys
import time
from dataclasses import dataclass

NAT_FRAMEOFDATA = 7
SUPPORTED_VERSIONS = ("3.0", "3.1", "4.0", "4.1")
# natnetsdk 4.1.1 reads the 4.1 precision timestamp for every major >= 4, so
# it cannot decode a 4.0 frame; the self-check covers the other layouts.
SELF_CHECK_VERSIONS = ("3.0", "3.1", "4.1")
HIGH_RES_CLOCK_HZ = 10_000_000
DESCRIPTION = "Send NatNet FrameOfData datagrams carrying rigid bodies by UDP."
TRACKING_VALID = 0x0001

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True)
class BodyPose:
    """One rigid body's pose in one frame, already rounded to float32."""

    body_id: int
    position: Vec3
    orientation: Quat


def f32(value: float) -> float:
    """Round a float to the nearest float32, as it travels on the wire."""
    rounded: float = struct.unpack("<f", struct.pack("<f", value))[0]
    return rounded


def parse_version(text: str) -> tuple[int, int]:
    """Parse ``MAJOR.MINOR`` into a supported NatNet bitstream version."""
    if text not in SUPPORTED_VERSIONS:
        raise argparse.ArgumentTypeError(
            f"unsupported NatNet version {text!r}; use one of {SUPPORTED_VERSIONS}"
        )
    major, minor = text.split(".")
    return int(major), int(minor)


def parse_dest(text: str) -> tuple[str, int]:
    """Parse ``HOST:PORT``."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def parse_id_floats(text: str, count: int) -> tuple[int, tuple[float, ...]]:
    """Parse ``ID:a,b,c`` with exactly ``count`` numbers after the colon."""
    ident, sep, rest = text.partition(":")
    values = rest.split(",") if sep else []
    if len(values) != count:
        raise argparse.ArgumentTypeError(f"expected ID:{','.join(['v'] * count)}, got {text!r}")
    try:
        return int(ident), tuple(float(v) for v in values)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"bad number in {text!r}") from err


def parse_vec3_list(text: str) -> list[tuple[int, Vec3]]:
    """Parse ``ID:x,y,z[,ID:x,y,z...]`` (a comma before each further ID)."""
    items: list[tuple[int, Vec3]] = []
    parts = text.split(",")
    if len(parts) % 3 != 0:
        raise argparse.ArgumentTypeError(f"expected ID:x,y,z[,...], got {text!r}")
    for i in range(0, len(parts), 3):
        ident, values = parse_id_floats(",".join(parts[i : i + 3]), 3)
        items.append((ident, (values[0], values[1], values[2])))
    return items


def parse_quat_list(text: str) -> list[tuple[int, Quat]]:
    """Parse ``ID:qx,qy,qz,qw[,ID:qx,qy,qz,qw...]``."""
    items: list[tuple[int, Quat]] = []
    parts = text.split(",")
    if len(parts) % 4 != 0:
        raise argparse.ArgumentTypeError(f"expected ID:qx,qy,qz,qw[,...], got {text!r}")
    for i in range(0, len(parts), 4):
        ident, v = parse_id_floats(",".join(parts[i : i + 4]), 4)
        items.append((ident, (v[0], v[1], v[2], v[3])))
    return items


def section(count: int, body: bytes, sized: bool) -> bytes:
    """A frame section: int32 count, int32 byte size (4.1 only), entries."""
    if sized:
        return struct.pack("<ii", count, len(body)) + body
    return struct.pack("<i", count) + body


def pack_frame(
    frame_number: int, timestamp: float, bodies: list[BodyPose], version: tuple[int, int]
) -> bytes:
    """Pack one FrameOfData datagram (4-byte header and payload)."""
    sized = version >= (4, 1)
    rigid = b"".join(
        struct.pack(
            "<i3f4ffH",
            body.body_id,
            *body.position,
            *body.orientation,
            0.0,  # mean marker error
            TRACKING_VALID,
        )
        for body in bodies
    )
    ticks = max(0, round(timestamp * HIGH_RES_CLOCK_HZ))
    payload = struct.pack("<i", frame_number)
    payload += section(0, b"", sized)  # marker sets
    payload += section(0, b"", sized)  # legacy other markers
    payload += section(len(bodies), rigid, sized)
    payload += section(0, b"", sized)  # skeletons
    if sized:
        payload += section(0, b"", sized)  # assets (4.1)
    payload += section(0, b"", sized)  # labeled markers
    payload += section(0, b"", sized)  # force plates
    payload += section(0, b"", sized)  # devices
    payload += struct.pack("<IIdQQQ", 0, 0, timestamp, ticks, ticks, ticks)
    if sized:
        payload += struct.pack("<II", 0, 0)  # precision timestamp (4.1)
    payload += struct.pack("<Hi", 0, 0)  # frame params, end-of-data marker
    if len(payload) > 0xFFFF:
        raise ValueError("frame payload exceeds the 65535-byte NatNet limit")
    return struct.pack("<HH", NAT_FRAMEOFDATA, len(payload)) + payload


def self_check(
    datagram: bytes, frame_number: int, bodies: list[BodyPose], version: tuple[int, int]
) -> None:
    """Decode with natnetsdk (OptiTrack's Python sample) and compare."""
    from natnetsdk.NatNetClient import NatNetClient

    client = NatNetClient()  # the constructor opens no socket
    packet_size = int.from_bytes(datagram[2:4], "little", signed=True)
    _, mocap = client._NatNetClient__unpack_mocap_data(
        datagram[4:], packet_size, version[0], version[1]
    )
    decoded = [
        (rb.id_num, tuple(rb.pos), tuple(rb.rot), rb.tracking_valid)
        for rb in mocap.rigid_body_data.rigid_body_list
    ]
    expected = [(b.body_id, b.position, b.orientation, True) for b in bodies]
    if mocap.prefix_data.frame_number != frame_number or decoded != expected:
        raise AssertionError(
            f"natnetsdk decoded frame {mocap.prefix_data.frame_number} {decoded}, "
            f"expected frame {frame_number} {expected}"
        )


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    parser = argparse.ArgumentParser(description=DESCRIPTION)
    parser.add_argument("--dest", type=parse_dest, required=True, help="HOST:PORT")
    parser.add_argument("--multicast-ttl", type=int, default=None, metavar="N")
    parser.add_argument("--frames", type=int, required=True, metavar="N")
    parser.add_argument("--rate", type=float, required=True, metavar="HZ")
    parser.add_argument("--bodies", type=parse_vec3_list, required=True, help="ID:x,y,z[,...]")
    parser.add_argument(
        "--velocity",
        type=parse_vec3_list,
        action="append",
        default=[],
        help="ID:vx,vy,vz[,...] in m/s (default 0)",
    )
    parser.add_argument(
        "--orientation",
        type=parse_quat_list,
        action="append",
        default=[],
        help="ID:qx,qy,qz,qw[,...] (default identity)",
    )
    parser.add_argument(
        "--version",
        type=parse_version,
        default=(4, 1),
        help=f"NatNet bitstream version of the frames {SUPPORTED_VERSIONS} (4.1)",
    )
    parser.add_argument(
        "--self-check",
        action="store_true",
        help="decode each datagram with natnetsdk before sending",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Send the frames and print one JSON line per body and frame."""
    args = build_parser().parse_args(argv)
    version: tuple[int, int] = args.version
    version_text = f"{version[0]}.{version[1]}"
    if args.frames < 0 or not args.rate > 0:
        print("--frames must be >= 0 and --rate > 0", file=sys.stderr)
        return 2
    if args.self_check and version_text not in SELF_CHECK_VERSIONS:
        print(f"--self-check cannot decode NatNet {version_text}", file=sys.stderr)
        return 2
    starts: dict[int, Vec3] = dict(args.bodies)
    velocities: dict[int, Vec3] = {i: v for group in args.velocity for i, v in group}
    orientations: dict[int, Quat] = {i: q for group in args.orientation for i, q in group}
    unknown = (set(velocities) | set(orientations)) - set(starts)
    if unknown or len(starts) != len(args.bodies):
        print(f"duplicate or unknown body ids: {sorted(unknown)}", file=sys.stderr)
        return 2
    print(f"natnet version {version_text}", file=sys.stderr, flush=True)

    host, port = args.dest
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        if args.multicast_ttl is not None:
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, args.multicast_ttl)
        t0 = time.monotonic()
        for n in range(args.frames):
            t = n / args.rate
            bodies = []
            for body_id, start in starts.items():
                vel = velocities.get(body_id, (0.0, 0.0, 0.0))
                pos = (
                    f32(start[0] + vel[0] * t),
                    f32(start[1] + vel[1] * t),
                    f32(start[2] + vel[2] * t),
                )
                quat = orientations.get(body_id, (0.0, 0.0, 0.0, 1.0))
                rot = (f32(quat[0]), f32(quat[1]), f32(quat[2]), f32(quat[3]))
                bodies.append(BodyPose(body_id, pos, rot))
            datagram = pack_frame(n, t, bodies, version)
            if args.self_check:
                self_check(datagram, n, bodies, version)
            delay = t0 + t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            sock.sendto(datagram, (host, port))
            for body in bodies:
                line = {
                    "frame": n,
                    "id": body.body_id,
                    "x": body.position[0],
                    "y": body.position[1],
                    "z": body.position[2],
                    "qx": body.orientation[0],
                    "qy": body.orientation[1],
                    "qz": body.orientation[2],
                    "qw": body.orientation[3],
                    "t": t,
                }
                print(json.dumps(line), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
