"""The one rule for MAVLink 2 signing keys, for fly and the emulator alike.

A key is given as a file (``--signing-key-file F``) or, when no file is
given, in the environment variable ``MAVSEARCH_SIGNING_KEY``.  Neither the
key nor anything derived from it is ever printed or logged.

- A file of exactly 32 bytes is the key itself.
- Otherwise its text (UTF-8, surrounding white space ignored) is read: 64 hex
  digits, spaces and line breaks between them allowed, are the key in hex;
  anything else is a passphrase and the key is SHA-256(passphrase), as
  MAVProxy's ``signing setup`` makes it, so one key file serves both tools.
- The environment variable holds text, read by the same rule.

A leaf module (docs/protocol.md, "Signing").
"""

from __future__ import annotations

import hashlib
import os
import re
import string
from pathlib import Path

from mavsearch.errors import UsageError

ENV_VAR = "MAVSEARCH_SIGNING_KEY"
KEY_BYTES = 32
_HEX = set(string.hexdigits)


def is_signed(frame: bytes | bytearray) -> bool:
    """Whether a MAVLink frame carries a signature block (MAVLink 2, incompat flag 1)."""
    return len(frame) > 2 and frame[0] == 0xFD and bool(frame[2] & 0x01)


def signature_matches(key: bytes, frame: bytes | bytearray) -> bool:
    """Whether a signed MAVLink 2 frame carries ``key``'s signature (its last 6 bytes
    are the first 6 of SHA-256(key + the frame up to them), as the spec defines)."""
    h = hashlib.sha256()
    h.update(key)
    h.update(frame[:-6])
    return h.digest()[:6] == bytes(frame[-6:])


def key_from_text(text: str) -> bytes | None:
    """The key a text names (hex or passphrase), or None for empty text."""
    text = text.strip()
    if not text:
        return None
    digits = re.sub(r"\s+", "", text)
    if len(digits) == 2 * KEY_BYTES and set(digits) <= _HEX:
        return bytes.fromhex(digits)
    return hashlib.sha256(text.encode("utf-8")).digest()


def read_key_file(path: str | Path, flag: str = "--signing-key-file") -> bytes:
    """The key in ``path``; :class:`UsageError` naming ``flag`` and the file otherwise."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise UsageError(f"{flag} {p}: cannot be read ({exc.strerror})") from None
    if len(raw) == KEY_BYTES:
        return raw
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise UsageError(f"{flag} {p}: neither {KEY_BYTES} raw bytes nor text "
                         f"(hex digits or a passphrase)") from None
    key = key_from_text(text)
    if key is None:
        raise UsageError(f"{flag} {p}: is empty")
    return key


def load_key(path: str | Path | None, flag: str = "--signing-key-file") -> bytes | None:
    """The key from ``path`` if given, else from ``$MAVSEARCH_SIGNING_KEY``, else None."""
    if path is not None:
        return read_key_file(path, flag)
    text = os.environ.get(ENV_VAR)
    if text is None:
        return None
    key = key_from_text(text)
    if key is None:
        raise UsageError(f"${ENV_VAR} is set but empty")
    return key
