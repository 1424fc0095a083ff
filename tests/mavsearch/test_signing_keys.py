"""One rule reads signing keys for fly and the emulator: raw, hex (spaced too), passphrase."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from mavsearch.errors import UsageError
from mavsearch.signing import ENV_VAR, load_key, read_key_file

HEX = "0123456789abcdef" * 4
SPACED = " ".join(HEX[i:i + 2] for i in range(0, 64, 2)) + "\n"
PHRASE = hashlib.sha256(b"correct horse").digest()


@pytest.mark.parametrize(("content", "key"), [
    (bytes(range(32)), bytes(range(32))),  # exactly 32 bytes: the key itself
    (HEX.encode() + b"\n", bytes.fromhex(HEX)),
    (HEX.upper().encode(), bytes.fromhex(HEX)),
    (SPACED.encode(), bytes.fromhex(HEX)),  # fly read this as hex, the emulator as a passphrase
    ((HEX[:32] + "\n" + HEX[32:] + "\n").encode(), bytes.fromhex(HEX)),
    (b"correct horse\n", PHRASE),  # MAVProxy's `signing setup` passphrase
    (b"  correct horse  ", PHRASE),
    (HEX[:62].encode() + b"zz", hashlib.sha256((HEX[:62] + "zz").encode()).digest()),
], ids=["raw", "hex", "HEX", "spaced-hex", "hex-two-lines", "passphrase", "padded-passphrase",
        "not-quite-hex"])
def test_key_file_forms(tmp_path: Path, content: bytes, key: bytes) -> None:
    path = tmp_path / "key"
    path.write_bytes(content)
    assert read_key_file(path) == key


@pytest.mark.parametrize(("content", "why"), [(b"", "is empty"), (b" \n\t\n", "is empty"),
                                              (b"\xff\xfe\x00bad", "neither 32 raw bytes")])
def test_bad_key_files_name_the_file(tmp_path: Path, content: bytes, why: str) -> None:
    path = tmp_path / "key"
    path.write_bytes(content)
    with pytest.raises(UsageError, match=why) as err:
        read_key_file(path)
    assert str(path) in str(err.value) and "--signing-key-file" in str(err.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="cannot be read"):
        read_key_file(tmp_path / "nope")


def test_the_environment_is_read_by_the_same_rule(monkeypatch: pytest.MonkeyPatch,
                                                  tmp_path: Path) -> None:
    monkeypatch.delenv(ENV_VAR, raising=False)
    assert load_key(None) is None
    monkeypatch.setenv(ENV_VAR, SPACED)
    assert load_key(None) == bytes.fromhex(HEX)
    monkeypatch.setenv(ENV_VAR, "correct horse")
    assert load_key(None) == PHRASE
    path = tmp_path / "key"
    path.write_bytes(bytes(range(32)))
    assert load_key(path) == bytes(range(32))  # a file wins over the environment
    monkeypatch.setenv(ENV_VAR, "  ")
    with pytest.raises(UsageError, match=ENV_VAR):
        load_key(None)
