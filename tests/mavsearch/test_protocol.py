"""TUNNEL payloads: camera frames and chunked radio messages."""

from __future__ import annotations

import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavsearch.protocol import (
    CHUNK_DATA_MAX,
    MAX_DETECTIONS,
    RADIO_TX_MAX,
    TUNNEL_PAYLOAD_MAX,
    CameraFrame,
    Detection,
    PayloadError,
    Reassembler,
    chunk_message,
    decode_radio_rx,
    encode_radio_rx,
)


def test_camera_frame_round_trip_fits_a_tunnel() -> None:
    dets = tuple(Detection(x, x + 1, x - 3) for x in range(MAX_DETECTIONS))
    frame = CameraFrame(frame=599, time_boot_ms=6_012_345, x=39, y=29, detections=dets)
    data = frame.encode()
    assert len(data) <= TUNNEL_PAYLOAD_MAX
    assert CameraFrame.decode(data) == frame
    with pytest.raises(ValueError):
        CameraFrame(0, 0, 0, 0, (*dets, Detection(0, 0, -1))).encode()


def test_truncated_frame_is_rejected() -> None:
    data = CameraFrame(1, 2, 3, 4, (Detection(3, 4, -1),)).encode()
    for cut in (0, 5, len(data) - 1):
        with pytest.raises(PayloadError):
            CameraFrame.decode(data[:cut])


@settings(max_examples=40, deadline=None)
@given(st.binary(min_size=0, max_size=4000), st.integers(0, 70000), st.randoms())
def test_chunks_reassemble_in_any_order(data: bytes, mid: int, rnd) -> None:
    chunks = chunk_message(mid, data)
    assert all(len(c) <= RADIO_TX_MAX for c in chunks)
    assert len(chunks) == max(1, -(-len(data) // CHUNK_DATA_MAX))
    rnd.shuffle(chunks)
    r = Reassembler()
    out = [r.add(7, c) for c in chunks]
    assert out[:-1] == [None] * (len(chunks) - 1)
    assert out[-1] == data


def test_lost_chunk_loses_only_its_message() -> None:
    r = Reassembler(max_pending=2)
    big = os.urandom(3 * CHUNK_DATA_MAX)
    first = chunk_message(1, big)
    assert r.add(3, first[0]) is None  # the rest of message 1 never arrives
    for mid in range(2, 6):
        *head, last = chunk_message(mid, big)
        for c in head:
            r.add(3, c)
        assert r.add(3, last) == big
    assert r.dropped == 1


def test_radio_rx_prefixes_sender() -> None:
    payload = chunk_message(9, b"hello")[0]
    sender, inner = decode_radio_rx(encode_radio_rx(4, payload))
    assert (sender, inner) == (4, payload)
    with pytest.raises(PayloadError):
        decode_radio_rx(b"")
    with pytest.raises(PayloadError):
        Reassembler().add(1, b"\x01")
