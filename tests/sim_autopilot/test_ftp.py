"""MAVLink FTP on the emulator's empty file system: the NAKs PX4 gives, over UDP too."""

from __future__ import annotations

import errno
from typing import Any

import pytest
from emulator_harness import GCS_COMPID, GCS_SYSID
from pymavlink.dialects.v20 import common as M

from sim_autopilot import ftp

NOENT = bytes([ftp.ERR_FAIL_ERRNO, errno.ENOENT])


def request(opcode: int, seq: int = 7, session: int = 0, data: bytes = b"") -> bytes:
    return ftp.HEADER.pack(seq, session, opcode, len(data), 0, 0, 0, 0) + data


def parse(reply: bytes) -> tuple[int, int, int, bytes]:
    seq, _session, opcode, size, req_opcode, _b, _p, _off = ftp.HEADER.unpack_from(reply)
    return seq, opcode, req_opcode, reply[ftp.HEADER.size:ftp.HEADER.size + size]


@pytest.mark.parametrize(
    ("opcode", "data", "reply_opcode", "reply_data"),
    [
        (ftp.OPEN_FILE_RO, b"@PARAM/param.pck?withdefaults=1", ftp.NAK, NOENT),
        (ftp.OPEN_FILE_RO, b"/fs/microsd/params", ftp.NAK, NOENT),
        (ftp.CALC_FILE_CRC32, b"/etc/x", ftp.NAK, NOENT),
        (ftp.CREATE_FILE, b"/new", ftp.NAK, bytes([ftp.ERR_FAIL_ERRNO, errno.EROFS])),
        (ftp.LIST_DIRECTORY, b"/", ftp.NAK, bytes([ftp.ERR_EOF])),
        (ftp.LIST_DIRECTORY, b"/fs/microsd", ftp.NAK, NOENT),
        (ftp.READ_FILE, b"", ftp.NAK, bytes([ftp.ERR_INVALID_SESSION])),
        (ftp.BURST_READ_FILE, b"", ftp.NAK, bytes([ftp.ERR_INVALID_SESSION])),
        (ftp.TERMINATE_SESSION, b"", ftp.ACK, b""),
        (ftp.RESET_SESSIONS, b"", ftp.ACK, b""),
        (99, b"", ftp.NAK, bytes([ftp.ERR_UNKNOWN_COMMAND])),
    ],
)
def test_answers(opcode: int, data: bytes, reply_opcode: int, reply_data: bytes) -> None:
    reply = ftp.answer_payload(request(opcode, seq=7, data=data).ljust(251, b"\0"))
    assert reply is not None and len(reply) == ftp.PAYLOAD_LEN
    assert parse(reply) == (8, reply_opcode, opcode, reply_data)


def test_sequence_wraps_and_short_payloads_are_ignored() -> None:
    reply = ftp.answer_payload(request(ftp.RESET_SESSIONS, seq=0xFFFF))
    assert reply is not None and parse(reply)[0] == 0
    assert ftp.answer_payload(b"\x01\x02") is None


def test_over_udp_to_its_sender(emulator: Any) -> None:
    g = emulator.gcs(1)
    g.connect()
    ask = request(ftp.OPEN_FILE_RO, seq=41, data=b"@PARAM/param.pck").ljust(251, b"\0")
    g.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(ask)))
    got = g.wait("FILE_TRANSFER_PROTOCOL")
    assert got is not None
    assert (got.target_system, got.target_component) == (GCS_SYSID, GCS_COMPID)
    assert parse(bytes(got.payload)) == (42, ftp.NAK, ftp.OPEN_FILE_RO, NOENT)
    # Addressed to another component: not ours to answer.
    g.send(M.MAVLink_file_transfer_protocol_message(0, 1, 190, list(ask)))
    assert g.wait("FILE_TRANSFER_PROTOCOL", timeout=1.0) is None
