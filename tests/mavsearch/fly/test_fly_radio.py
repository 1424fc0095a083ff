"""Map snapshots arriving by radio: another grid or a cell outside is refused and counted."""

from __future__ import annotations

import numpy as np
import pytest

from mavsearch.core.agent import SharedState
from mavsearch.fly.link import mavlink
from mavsearch.fly.radio import MeshRadio
from mavsearch.protocol import RADIO_RX, TUNNEL_PAYLOAD_MAX, chunk_message, encode_radio_rx

SHAPE = (16, 12)


def _radio_rx(sender_sysid: int, state: SharedState) -> list[object]:
    """The TUNNEL RADIO_RX messages a receiving vehicle would hand its ground side."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for chunk in chunk_message(state.step, state.to_bytes()):
        payload = encode_radio_rx(sender_sysid, chunk)
        data = list(payload) + [0] * (TUNNEL_PAYLOAD_MAX - len(payload))
        msg = mav.tunnel_encode(255, 190, RADIO_RX, len(payload), data)
        # Through the codec both ways, as the link hands it over.
        out.append(mavlink.MAVLink(None).decode(bytearray(msg.pack(mav))))
    return out


def _state(shape: tuple[int, int], cell: tuple[int, int] = (3, 4), index: int = 1) -> SharedState:
    counts = np.zeros(shape, dtype=np.uint16)
    counts[0, 0] = 2
    return SharedState(index=index, step=5, cell=cell, counts=counts, heading=2)


def test_a_snapshot_of_this_grid_is_taken() -> None:
    radio = MeshRadio(3, SHAPE)
    for msg in _radio_rx(2, _state(SHAPE)):
        radio.on_tunnel(0, msg)
    now, late = radio.take(0, 5)
    assert [s.index for s in now] == [1] and late == []
    assert radio.counters.garbage == 0


@pytest.mark.parametrize(("shape", "cell"), [((40, 30), (3, 4)), ((16, 13), (3, 4)),
                                             (SHAPE, (16, 4)), (SHAPE, (3, -1))])
def test_another_grid_or_a_cell_outside_is_refused_and_counted(
    shape: tuple[int, int], cell: tuple[int, int],
) -> None:
    radio = MeshRadio(3, SHAPE)
    for msg in _radio_rx(2, _state(shape, cell)):
        radio.on_tunnel(0, msg)
    assert radio.take(0, 5) == ([], [])
    assert radio.counters.garbage == 1
    assert radio.dropped >= 1
