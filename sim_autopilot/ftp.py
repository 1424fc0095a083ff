"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) over an empty file system.

The emulated vehicles have no files: no parameter file, no logs, no component
metadata. Without any answer a client that tries FTP first waits out its
retries (MAVProxy spends about 7 s before falling back to PARAM_REQUEST_LIST);
with the NAKs a PX4 gives for a path it does not have, it falls back at once.
AUTOPILOT_VERSION does not advertise MAV_PROTOCOL_CAPABILITY_FTP, so clients
that read the capability never ask.

Payload layout (the MAVLink FTP service): seq u16, session u8, opcode u8,
size u8, req_opcode u8, burst_complete u8, padding u8, offset u32, data.
A reply carries seq + 1 and the request's opcode in req_opcode; a NAK's data
is the error code, plus errno after FAIL_ERRNO.
"""

from __future__ import annotations

import errno
import struct

from pymavlink.dialects.v20 import common as M

HEADER = struct.Struct("<HBBBBBBI")
PAYLOAD_LEN = 251

# Opcodes.
TERMINATE_SESSION = 1
RESET_SESSIONS = 2
LIST_DIRECTORY = 3
OPEN_FILE_RO = 4
READ_FILE = 5
CREATE_FILE = 6
WRITE_FILE = 7
REMOVE_FILE = 8
CREATE_DIRECTORY = 9
REMOVE_DIRECTORY = 10
OPEN_FILE_WO = 11
TRUNCATE_FILE = 12
RENAME = 13
CALC_FILE_CRC32 = 14
BURST_READ_FILE = 15
ACK = 128
NAK = 129

# NAK error codes.
ERR_FAIL_ERRNO = 2
ERR_INVALID_SESSION = 4
ERR_EOF = 6
ERR_UNKNOWN_COMMAND = 7

_PATH_OPS = {OPEN_FILE_RO, OPEN_FILE_WO, REMOVE_FILE, REMOVE_DIRECTORY, TRUNCATE_FILE,
             RENAME, CALC_FILE_CRC32}
_WRITE_OPS = {CREATE_FILE, CREATE_DIRECTORY}
_SESSION_OPS = {READ_FILE, WRITE_FILE, BURST_READ_FILE}


def _reply(seq: int, session: int, req_opcode: int, opcode: int, data: bytes = b"") -> bytes:
    head = HEADER.pack((seq + 1) & 0xFFFF, session, opcode, len(data), req_opcode, 0, 0, 0)
    return (head + data).ljust(PAYLOAD_LEN, b"\0")


def answer_payload(payload: bytes) -> bytes | None:
    """A request payload -> the reply payload (None for a payload too short to
    hold a header: nothing to answer)."""
    if len(payload) < HEADER.size:
        return None
    seq, session, opcode, size, _req, _burst, _pad, _offset = HEADER.unpack_from(payload)
    if opcode in (TERMINATE_SESSION, RESET_SESSIONS):
        return _reply(seq, session, opcode, ACK)
    if opcode == LIST_DIRECTORY:
        path = payload[HEADER.size:HEADER.size + size].rstrip(b"\0")
        if path in (b"", b"/", b"."):
            return _reply(seq, session, opcode, NAK, bytes([ERR_EOF]))  # empty root
        return _reply(seq, session, opcode, NAK, bytes([ERR_FAIL_ERRNO, errno.ENOENT]))
    if opcode in _PATH_OPS:
        return _reply(seq, session, opcode, NAK, bytes([ERR_FAIL_ERRNO, errno.ENOENT]))
    if opcode in _WRITE_OPS:
        return _reply(seq, session, opcode, NAK, bytes([ERR_FAIL_ERRNO, errno.EROFS]))
    if opcode in _SESSION_OPS:
        return _reply(seq, session, opcode, NAK, bytes([ERR_INVALID_SESSION]))  # none open
    return _reply(seq, session, opcode, NAK, bytes([ERR_UNKNOWN_COMMAND]))


def answer(msg: M.MAVLink_file_transfer_protocol_message
           ) -> list[M.MAVLink_file_transfer_protocol_message]:
    """FILE_TRANSFER_PROTOCOL from a ground side -> the reply, addressed back to it."""
    reply = answer_payload(bytes(msg.payload))
    if reply is None:
        return []
    return [M.MAVLink_file_transfer_protocol_message(
        msg.target_network, msg.get_srcSystem(), msg.get_srcComponent(), list(reply))]
