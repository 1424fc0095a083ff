"""Hostile datagrams for a MAVLink UDP port, and a long run of them as a script.

:func:`datagrams` yields a seeded, repeatable stream of what a broken radio or a
hostile sender puts on the wire: random bytes, valid frames truncated or with
flipped bits, frames whose length byte lies, MAVLink 1 frames, frames for
other systems, and valid frames with absurd fields (NaN and infinite
coordinates and parameters, huge counts, out-of-range sequence numbers,
TUNNEL payloads whose declared length is wrong, garbage parameter names).
The tests send a short share of it at the emulator's and at fly's ports; the
long run is

    python tests/wire_fuzz.py --datagrams 100000

which starts the emulator, fuzzes one vehicle's port, then checks that the
vehicle is alive, still answers a mission upload, and how its memory moved.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import socket
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M

from mavsearch.protocol import CAMERA_FRAME, RADIO_RX, RADIO_TX

HEARTBEAT = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
ABSURD_FLOATS = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, -1.0, 0.0, 65535.0)
ABSURD_INTS = (0, -1, 1, 2**31 - 1, -(2**31), 900_000_000, -900_000_000)
COMMANDS = (
    M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_MISSION_START,
    M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_IMAGE_START_CAPTURE, M.MAV_CMD_IMAGE_STOP_CAPTURE,
    M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_DO_REPOSITION,
    M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LOITER_UNLIM,
    M.MAV_CMD_DO_SET_HOME, 0, 65535,
)


def _f(rng: random.Random) -> float:
    return rng.choice(ABSURD_FLOATS) if rng.random() < 0.7 else rng.uniform(-1e6, 1e6)


def _i32(rng: random.Random) -> int:
    return rng.choice(ABSURD_INTS)


def _u16(rng: random.Random) -> int:
    return rng.choice((0, 1, 2, 254, 255, 65534, 65535, rng.randrange(65536)))


def _absurd(rng: random.Random, target: int) -> M.MAVLink_message:
    """One valid frame (good CRC) with fields nobody should send."""
    kind = rng.randrange(13)
    if kind == 0:
        return M.MAVLink_command_long_message(target, 1, rng.choice(COMMANDS), rng.randrange(256),
                                              *(_f(rng) for _ in range(7)))
    if kind == 1:
        return M.MAVLink_command_int_message(target, 1, rng.randrange(32), rng.choice(COMMANDS),
                                             0, 0, *(_f(rng) for _ in range(4)), _i32(rng),
                                             _i32(rng), _f(rng))
    if kind == 2:
        return M.MAVLink_mission_count_message(target, 1, _u16(rng), rng.randrange(256))
    if kind == 3:
        return M.MAVLink_mission_item_int_message(
            target, 1, _u16(rng), rng.randrange(256), rng.choice(COMMANDS), rng.randrange(2),
            rng.randrange(2), *(_f(rng) for _ in range(4)), _i32(rng), _i32(rng), _f(rng),
            rng.randrange(256))
    if kind == 4:
        return M.MAVLink_mission_item_message(
            target, 1, _u16(rng), rng.randrange(256), rng.choice(COMMANDS), rng.randrange(2),
            rng.randrange(2), *(_f(rng) for _ in range(7)), rng.randrange(256))
    if kind == 5:
        return M.MAVLink_mission_request_int_message(target, 1, _u16(rng), rng.randrange(256))
    if kind == 6:
        return M.MAVLink_mission_set_current_message(target, 1, _u16(rng))
    if kind == 7:
        name = bytes(rng.randrange(1, 256) for _ in range(16))
        return M.MAVLink_param_set_message(target, 1, name, _f(rng), rng.randrange(256))
    if kind == 8:
        return M.MAVLink_param_request_read_message(target, 1, b"\xff" * 16,
                                                    rng.choice((-1, 32767, -32768, 5)))
    if kind == 9:  # a TUNNEL whose declared length disagrees with what it holds
        payload = [rng.randrange(256) for _ in range(128)]
        return M.MAVLink_tunnel_message(target, 1, rng.choice((CAMERA_FRAME, RADIO_TX, RADIO_RX,
                                                               rng.randrange(65536))),
                                        rng.randrange(256), payload)
    if kind == 10:
        return M.MAVLink_set_mode_message(target, rng.randrange(256), rng.randrange(2**32))
    if kind == 11:
        return M.MAVLink_set_position_target_global_int_message(
            0, target, 1, rng.randrange(256), rng.randrange(65536), _i32(rng), _i32(rng),
            *(_f(rng) for _ in range(9)))
    return M.MAVLink_file_transfer_protocol_message(
        rng.randrange(256), target, 1, [rng.randrange(256) for _ in range(251)])


def datagrams(seed: int, target: int = 1, source: int | None = None) -> Iterator[bytes]:
    """An endless, repeatable stream of hostile datagrams for system ``target``.

    Valid frames come from system ``source`` (default: one drawn from the seed).
    """
    rng = random.Random(seed)
    src = rng.randrange(1, 256) if source is None else source
    mav = M.MAVLink(None, srcSystem=src, srcComponent=190)
    while True:
        shape = rng.randrange(8)
        if shape == 0:
            yield bytes(rng.randrange(256) for _ in range(rng.randrange(0, 300)))
            continue
        msg = _absurd(rng, target if rng.random() < 0.85 else rng.randrange(256))
        v1 = shape == 1 and msg.get_msgId() < 256  # MAVLink 1 has one byte of message id
        frame = bytearray(msg.pack(mav, force_mavlink1=v1))
        if shape == 2:  # truncated
            yield bytes(frame[: rng.randrange(len(frame))])
        elif shape == 3:  # bit flips
            for _ in range(rng.randrange(1, 4)):
                frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
            yield bytes(frame)
        elif shape == 4:  # the length byte lies
            frame[1] = rng.randrange(256)
            yield bytes(frame)
        elif shape == 5:  # two frames and some garbage in one datagram
            yield bytes(frame) + bytes(rng.randrange(256) for _ in range(7)) + bytes(frame)
        else:
            yield bytes(frame)


def blast(sock: socket.socket, address: tuple[str, int], count: int, seed: int,
          target: int = 1, burst: int = 100, pause_s: float = 0.002,
          on_burst: Callable[[int], None] | None = None, source: int | None = None) -> int:
    """Send ``count`` hostile datagrams to ``address`` in paced bursts; returns bytes sent."""
    sent = 0
    stream = datagrams(seed, target, source)
    for i in range(count):
        data = next(stream)
        try:
            sock.sendto(data, address)
            sent += len(data)
        except OSError:  # a full buffer or an ICMP error from an earlier datagram: go on
            pass
        if (i + 1) % burst == 0:
            time.sleep(pause_s)
            if on_burst is not None:
                on_burst(i + 1)
    return sent


def restore_heartbeat(gcs: Any) -> None:
    """Ask the vehicle for its heartbeat at 1 Hz again and wait for one (a harness Gcs)."""
    gcs.send(HEARTBEAT)
    ack = gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT, 1e6, 0, 0,
                      0, 0, 0)
    assert ack is not None, "the vehicle no longer answers commands"
    gcs.connect()


def rss_bytes(pid: int) -> int:
    """Resident memory of a process (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for {pid}")


def main(argv: list[str] | None = None) -> int:
    from emulator_harness import control, start_emulator, waypoint

    p = argparse.ArgumentParser(description="Fuzz the emulator's vehicle port, then fly a mission.")
    p.add_argument("--datagrams", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    emu = start_emulator("--control-port", "0", vehicles=3, speed=5.0,
                         scenario=Path(__file__).parents[1] / "missions" / "demo.toml")
    try:
        gcs = emu.gcs(1)
        gcs.connect()
        before = rss_bytes(emu.proc.pid)
        t0 = time.monotonic()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            blast(s, ("127.0.0.1", emu.vehicle_ports[0]), args.datagrams, args.seed,
                  on_burst=lambda n: print(f"\r{n} datagrams", end="", file=sys.stderr)
                  if n % 10_000 == 0 else None)
        print(file=sys.stderr)
        wall = time.monotonic() - t0
        time.sleep(1.0)
        alive = emu.proc.poll() is None
        after = rss_bytes(emu.proc.pid) if alive else 0
        counters = control(emu, cmd="counters", vehicle=1)
        restore_heartbeat(gcs)
        ack = gcs.upload([waypoint(0, 47.0, 8.0), waypoint(1, 47.001, 8.0)])
        print(f"{args.datagrams} datagrams in {wall:.1f} s; emulator alive: {alive}; "
              f"RSS {before / 1e6:.1f} -> {after / 1e6:.1f} MB; counters: {counters}; "
              f"mission upload afterwards: {ack}")
        return 0 if alive and ack is not None else 1
    finally:
        emu.stop()


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).parent))
    sys.exit(main())
