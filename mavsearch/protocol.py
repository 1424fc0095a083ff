"""Private MAVLink payloads shared by the emulator and the ``fly`` driver.

A leaf module (no MAVLink import: it packs bytes that travel in TUNNEL
messages, id 385).  Payload types above 32767 are "local experiments" in the
MAVLink spec, which is what these are.  Full description: ``docs/protocol.md``.

- ``CAMERA_FRAME`` (vehicle -> ground): one frame of the vehicle's camera:
  frame index (= decision step since capture started), vehicle time, the cell
  the vehicle was in, and what it detected in its footprint.  A detection
  carries the world's target id (-1 for a false alarm) so that reports can
  score captures; the planner uses only the cell.
- ``CAMERA_ACK`` (ground -> vehicle): "frame n arrived".  A camera whose
  ground side acknowledges repeats each frame until it is acknowledged (or
  half an interval has passed), so a lossy link still delivers it within its
  step; :data:`ACK_HELLO` says "I acknowledge" before any frame has come.
- ``RADIO_TX`` (ground -> vehicle): "broadcast this over the inter-vehicle
  radio".  Opaque to the vehicle.
- ``RADIO_RX`` (vehicle -> ground): a broadcast another vehicle's radio
  delivered; the first byte is the sender's system id, the rest is the
  sender's RADIO_TX payload unchanged.

Radio payloads larger than one TUNNEL are split into chunks by
:func:`chunk_message` and put back together by :class:`Reassembler`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

TUNNEL_PAYLOAD_MAX = 128

CAMERA_FRAME = 0x8D01
RADIO_TX = 0x8D02
RADIO_RX = 0x8D03
CAMERA_ACK = 0x8D04
ACK_HELLO = 0xFFFFFFFF  # CAMERA_ACK of no frame: "this ground side acknowledges frames"

_FRAME_HEAD = struct.Struct("<IIhhB")  # frame, time_boot_ms, cell x, cell y, n detections
_DETECTION = struct.Struct("<hhh")  # cell x, cell y, target id (-1 = false alarm)
MAX_DETECTIONS = (TUNNEL_PAYLOAD_MAX - _FRAME_HEAD.size) // _DETECTION.size

_ACK = struct.Struct("<I")  # the frame number, as the camera numbered it
_CHUNK_HEAD = struct.Struct("<HBB")  # message id, chunk index, chunk count
RADIO_TX_MAX = TUNNEL_PAYLOAD_MAX - 1  # RADIO_RX prepends the sender's system id
CHUNK_DATA_MAX = RADIO_TX_MAX - _CHUNK_HEAD.size
MAX_CHUNKS = 255


class PayloadError(ValueError):
    """Bytes that do not decode as the payload they claim to be."""


@dataclass(frozen=True)
class Detection:
    x: int
    y: int
    target_id: int  # -1: false alarm


@dataclass(frozen=True)
class CameraFrame:
    frame: int
    time_boot_ms: int
    x: int
    y: int
    detections: tuple[Detection, ...] = ()

    def encode(self) -> bytes:
        if len(self.detections) > MAX_DETECTIONS:
            raise ValueError(f"at most {MAX_DETECTIONS} detections fit a frame")
        head = _FRAME_HEAD.pack(self.frame, self.time_boot_ms, self.x, self.y, len(self.detections))
        return head + b"".join(_DETECTION.pack(d.x, d.y, d.target_id) for d in self.detections)

    @classmethod
    def decode(cls, data: bytes) -> CameraFrame:
        if len(data) < _FRAME_HEAD.size:
            raise PayloadError(f"camera frame of {len(data)} bytes is too short")
        frame, t_ms, x, y, n = _FRAME_HEAD.unpack_from(data)
        if len(data) < _FRAME_HEAD.size + n * _DETECTION.size:
            raise PayloadError(f"camera frame announces {n} detections but is {len(data)} bytes")
        dets = tuple(
            Detection(*_DETECTION.unpack_from(data, _FRAME_HEAD.size + i * _DETECTION.size))
            for i in range(n)
        )
        return cls(frame, t_ms, x, y, dets)


def encode_camera_ack(frame: int) -> bytes:
    return _ACK.pack(frame & 0xFFFFFFFF)


def decode_camera_ack(data: bytes) -> int:
    if len(data) != _ACK.size:
        raise PayloadError(f"camera ack of {len(data)} bytes (expected {_ACK.size})")
    return int(_ACK.unpack(data)[0])


def encode_radio_rx(sender_sysid: int, tx_payload: bytes) -> bytes:
    return bytes([sender_sysid & 0xFF]) + tx_payload[:RADIO_TX_MAX]


def decode_radio_rx(data: bytes) -> tuple[int, bytes]:
    if not data:
        raise PayloadError("empty radio payload")
    return data[0], bytes(data[1:])


def chunk_message(message_id: int, data: bytes) -> list[bytes]:
    """Split ``data`` into RADIO_TX payloads of at most :data:`RADIO_TX_MAX` bytes."""
    pieces = [data[i : i + CHUNK_DATA_MAX] for i in range(0, len(data), CHUNK_DATA_MAX)] or [b""]
    if len(pieces) > MAX_CHUNKS:
        raise ValueError(f"message of {len(data)} bytes needs more than {MAX_CHUNKS} chunks")
    mid = message_id & 0xFFFF
    return [_CHUNK_HEAD.pack(mid, i, len(pieces)) + p for i, p in enumerate(pieces)]


@dataclass
class Reassembler:
    """Puts chunked radio messages back together, per sender.

    An incomplete message is kept until ``max_pending`` newer messages from
    the same sender have started, then dropped and counted: a lost chunk
    loses its message, never the stream.
    """

    max_pending: int = 8
    dropped: int = 0
    _parts: dict[tuple[int, int], dict[int, bytes]] = field(default_factory=dict)
    _meta: dict[tuple[int, int], tuple[int, int]] = field(default_factory=dict)  # count, serial
    _started: dict[int, int] = field(default_factory=dict)  # messages begun per sender

    def add(self, sender: int, payload: bytes) -> bytes | None:
        """Feed one chunk; returns the whole message when its last chunk arrives."""
        if len(payload) < _CHUNK_HEAD.size:
            raise PayloadError(f"radio chunk of {len(payload)} bytes is too short")
        mid, index, count = _CHUNK_HEAD.unpack_from(payload)
        if count == 0 or index >= count:
            raise PayloadError(f"radio chunk {index} of {count} is inconsistent")
        key = (sender, mid)
        if key not in self._meta:
            serial = self._started.get(sender, 0) + 1
            self._started[sender] = serial
            self._meta[key] = (count, serial)
            self._parts[key] = {}
            self._expire(sender, serial)
        elif self._meta[key][0] != count:
            raise PayloadError("radio chunk count changed within one message")
        parts = self._parts[key]
        parts[index] = payload[_CHUNK_HEAD.size :]
        if len(parts) < count:
            return None
        del self._parts[key], self._meta[key]
        return b"".join(parts[i] for i in range(count))

    def _expire(self, sender: int, newest: int) -> None:
        stale = [
            k
            for k, (_, serial) in self._meta.items()
            if k[0] == sender and serial <= newest - self.max_pending
        ]
        for key in stale:
            del self._parts[key], self._meta[key]
            self.dropped += 1
