"""Bad --vehicles strings and unreachable vehicles: one clear line, exit status 2."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from mavsearch.errors import UsageError
from mavsearch.fly.link import parse_url, parse_vehicles

ROOT = Path(__file__).resolve().parents[3]
DEMO = str(ROOT / "missions" / "demo.toml")


def _fly(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mavsearch", "fly", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize(
    ("vehicles", "why"),
    [
        ("udp:notaport", "not a number"),
        ("udp:14550,udp:70000,udp:14570", "outside 1..65535"),
        ("carrier-pigeon:14550,udp:14560,udp:14570", "unknown scheme"),
        ("udpout:14550,udp:14560,udp:14570", "HOST:PORT"),
        ("tcp::5760,udp:14560,udp:14570", "host is empty"),
        ("/dev/does-not-exist-0,udp:14560,udp:14570", "does not exist"),
        ("udp:14550,udp:0.0.0.0:14550,udp:14570", "same connection"),
        (",", "no connection string"),
    ],
)
def test_bad_vehicle_strings_exit_2_naming_the_string(vehicles: str, why: str) -> None:
    proc = _fly("--vehicles", vehicles, "--mission", DEMO)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert why in lines[0]
    assert "Traceback" not in proc.stderr


def test_refused_tcp_connection_exit_2() -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # Tried again in the background until --connect-timeout, then named with its reason.
    proc = _fly("--vehicles", f"tcp:127.0.0.1:{port},udp:14560,udp:14570", "--mission", DEMO,
                "--connect-timeout", "1")
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.strip() == (f"mavsearch fly: error: cannot connect to tcp:127.0.0.1:{port} "
                                   "(Connection refused) within 1 s")


def test_wrong_number_of_vehicles_exit_2() -> None:
    proc = _fly("--vehicles", "udp:14550", "--mission", DEMO)
    assert proc.returncode == 2
    assert "3 vehicles" in proc.stderr


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_unreachable_vehicle_times_out_with_its_url(tmp_path: Path) -> None:
    ports = [_free_udp_port() for _ in range(3)]
    urls = ",".join(f"udpin:127.0.0.1:{p}" for p in ports)
    out = tmp_path / "out"
    proc = _fly("--vehicles", urls, "--mission", DEMO, "--connect-timeout", "1", "--out", str(out))
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert "no heartbeat" in line
    assert f"udpin:127.0.0.1:{ports[0]}" in line
    assert not out.exists()  # nothing half-written


def test_parse_url_forms() -> None:
    assert parse_url("udp:14550").device == "udpin:0.0.0.0:14550"
    assert parse_url("udpin://127.0.0.1:14551").device == "udpin:127.0.0.1:14551"
    assert parse_url("udpout:10.0.0.2:14550").kind == "udpout"
    assert parse_url("tcp:127.0.0.1:5760").device == "tcp:127.0.0.1:5760"
    assert [e.device for e in parse_vehicles("udp:1, udp:2")] == ["udpin:0.0.0.0:1",
                                                                    "udpin:0.0.0.0:2"]
    with pytest.raises(UsageError, match="baud"):
        parse_url("serial:/dev/null:fast")
