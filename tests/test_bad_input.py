"""Bad input across every command: one line naming it, exit status 2, nothing written.

A table of what a careless or hostile user types into ``simulate``, ``fly``,
``demo`` and ``sim-autopilot``: wrong types and ranges, non-finite numbers,
missing and unknown keys, grids too large for memory, weights of the wrong
sum, start cells outside the area, schedules out of order, unreadable files,
directories, a port already in use and unreachable vehicles.  Each is run
through the real command-line entry point, in-process, in an empty folder.
"""

from __future__ import annotations

import socket
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from emulator_harness import free_udp_ports

from mavsearch import cli as mavsearch_cli
from sim_autopilot import cli as emulator_cli

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "missions" / "demo.toml"
DEMO_TEXT = DEMO.read_text(encoding="utf-8")


def _edited(old: str, new: str) -> Callable[[Path], str]:
    """A scenario file: the demo with one edit (the edit must still match the demo)."""

    def make(tmp: Path) -> str:
        assert old in DEMO_TEXT, old
        path = tmp / "bad.toml"
        path.write_text(DEMO_TEXT.replace(old, new, 1), encoding="utf-8")
        return str(path)

    return make


def _file(name: str, data: bytes) -> Callable[[Path], str]:
    def make(tmp: Path) -> str:
        (tmp / name).write_bytes(data)
        return str(tmp / name)

    return make


def _directory(tmp: Path) -> str:
    (tmp / "missions.toml").mkdir()
    return str(tmp / "missions.toml")


def _under_a_file(tmp: Path) -> str:
    (tmp / "plain").write_text("x")
    return str(tmp / "plain" / "demo.toml")


def _missing(tmp: Path) -> str:
    return str(tmp / "nope.toml")


def _demo(_tmp: Path) -> str:
    return str(DEMO)


@pytest.fixture
def busy_udp_port() -> Iterator[int]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        yield int(s.getsockname()[1])


WEIGHTS = "autonomous_weights = [0.3, 0.3, 0.4]"

# (id, command, scenario maker or None, extra argv, text the one line must hold)
# "{out}" in argv is the output folder that must not appear; "{ports}", "{busy}" are ports.
CASES: list[tuple[str, str, Callable[[Path], str] | None, list[str], str]] = [
    # simulate: flags
    ("sim-steps-zero", "simulate", _demo, ["--steps", "0"], "--steps"),
    ("sim-steps-huge", "simulate", _demo, ["--steps", "1000000000000"], "--steps"),
    ("sim-steps-word", "simulate", _demo, ["--steps", "many"], "--steps"),
    ("sim-range-inf", "simulate", _demo, ["--range-m", "inf"], "--range-m"),
    ("sim-range-nan", "simulate", _demo, ["--range-m", "nan"], "--range-m"),
    ("sim-range-negative", "simulate", _demo, ["--range-m", "-5"], "--range-m"),
    ("sim-seed-negative", "simulate", _demo, ["--seed", "-1"], "--seed"),
    ("sim-policy-unknown", "simulate", _demo, ["--policy", "best"], "--policy"),
    ("sim-out-is-a-file", "simulate", _demo, ["--out", "{file}"], "--out"),
    # simulate: files
    ("sim-directory", "simulate", _directory, [], "missions.toml"),
    ("sim-missing", "simulate", _missing, [], "no such file"),
    ("sim-not-utf8", "simulate", _file("latin.toml", b'name = "caf\xe9"\n'), [], "UTF-8"),
    ("sim-under-a-file", "simulate", _under_a_file, [], "cannot be read"),
    ("sim-grid-too-large", "simulate", lambda t: _huge(t), [], "GB"),
    ("sim-weights-sum", "simulate", _edited(WEIGHTS, "autonomous_weights = [0.5, 0.3, 0.4]"),
     [], "planner.autonomous_weights"),
    ("sim-unknown-key", "simulate", _edited("[time]", "[time]\nstep_ms = 3"), [], "time.step_ms"),
    ("sim-start-outside", "simulate", _edited("start = [", "start = [99, "), [], "start"),
    # fly
    ("fly-link-timeout-nan", "fly", _demo, ["--link-timeout", "nan"], "--link-timeout"),
    ("fly-link-timeout-zero", "fly", _demo, ["--link-timeout", "0"], "--link-timeout"),
    ("fly-area-margin-nan", "fly", _demo, ["--area-margin", "nan"], "--area-margin"),
    ("demo-area-margin-negative", "demo", _demo, ["--area-margin", "-1"], "--area-margin"),
    ("fly-connect-timeout-inf", "fly", _demo, ["--connect-timeout", "inf"], "--connect-timeout"),
    ("fly-connect-timeout-nan", "fly", _demo, ["--connect-timeout", "nan"], "--connect-timeout"),
    ("fly-steps-past-the-mission", "fly", _demo, ["--steps", "1000000000000"], "--steps"),
    ("fly-seed-negative", "fly", _demo, ["--seed", "-3"], "--seed"),
    ("fly-scheme", "fly", _demo, ["--vehicles", "pigeon:1,udp:2,udp:3"], "unknown scheme"),
    ("fly-vehicle-count", "fly", _demo, ["--vehicles", "udp:14550"], "3 vehicles"),
    ("fly-key-missing", "fly", _demo, ["--signing-key-file", "{missing}"], "--signing-key-file"),
    ("fly-key-empty", "fly", _demo, ["--signing-key-file", "{empty}"], "--signing-key-file"),
    ("fly-mission-start-outside", "fly", _edited("start = [", "start = [99, "), [], "start"),
    ("fly-mission-directory", "fly", _directory, [], "missions.toml"),
    ("fly-grid-too-large", "fly", lambda t: _huge(t), [], "GB"),
    ("fly-unreachable", "fly", _demo, ["--connect-timeout", "0.5"], "no heartbeat"),
    # demo
    ("demo-speed-zero", "demo", _demo, ["--speed", "0"], "--speed"),
    ("demo-speed-nan", "demo", _demo, ["--speed", "nan"], "--speed"),
    ("demo-speed-inf", "demo", _demo, ["--speed", "inf"], "--speed"),
    ("demo-link-timeout-negative", "demo", _demo, ["--link-timeout", "-1"], "--link-timeout"),
    ("demo-schedule-out-of-order", "demo",
     _edited("[radio]", "[radio]\nschedule = [{ t_s = 5.0, range_m = 1.0 }, "
                        "{ t_s = 1.0, range_m = 2.0 }]\n[unused]"), [], "radio"),
    ("demo-missing", "demo", _missing, [], "no such file"),
    # sim-autopilot
    ("emu-speed-nan", "sim-autopilot", _demo, ["--speed", "nan"], "--speed"),
    ("emu-duration-nan", "sim-autopilot", _demo, ["--duration", "nan"], "--duration"),
    ("emu-duration-negative", "sim-autopilot", _demo, ["--duration", "-1"], "--duration"),
    ("emu-control-port-busy", "sim-autopilot", _demo, ["--control-port", "{busy}",
                                                       "--duration", "5"], "--control-port"),
    ("emu-vehicles-zero", "sim-autopilot", None, ["--vehicles", "0"], "--vehicles"),
    ("emu-param-unknown", "sim-autopilot", None, ["--param", "BOGUS=1"], "BOGUS"),
    ("emu-port-base-range", "sim-autopilot", None, ["--gcs-port-base", "70000"],
     "--gcs-port-base"),
    ("emu-scenario-directory", "sim-autopilot", _directory, [], "missions.toml"),
    ("emu-key-missing", "sim-autopilot", None, ["--signing-key-file", "{missing}"],
     "--signing-key-file"),
]


def _huge(tmp: Path) -> str:
    """The demo on a 10 000 x 10 000 grid: valid, but more than this machine holds."""
    text = DEMO_TEXT.replace("width = 16", "width = 10000", 1).replace("height = 12",
                                                                       "height = 10000", 1)
    assert text != DEMO_TEXT
    path = tmp / "huge.toml"
    path.write_text(text, encoding="utf-8")
    return str(path)


def _run(argv: list[str], emulator: bool) -> int:
    try:
        return emulator_cli.main(argv) if emulator else mavsearch_cli.main(argv)
    except SystemExit as exc:  # argparse's own errors
        return int(exc.code or 0)


@pytest.mark.parametrize(("command", "scenario", "argv", "why"), [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2_and_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], busy_udp_port: int,
    command: str, scenario: Callable[[Path], str] | None, argv: list[str], why: str,
) -> None:
    work = tmp_path / "work"
    work.mkdir()
    (tmp_path / "empty.key").write_bytes(b"")
    (tmp_path / "a-file").write_text("not a folder")
    out = work / "out"
    subs = {"{out}": str(out), "{busy}": str(busy_udp_port), "{file}": str(tmp_path / "a-file"),
            "{missing}": str(tmp_path / "missing.key"), "{empty}": str(tmp_path / "empty.key")}
    argv = [subs.get(a, a) for a in argv]
    path = scenario(work) if scenario is not None else None
    before = sorted(p.name for p in work.iterdir())
    if command == "sim-autopilot":
        full = ([path] if path else []) + argv
        code = _run(full, emulator=True)
    else:
        full = [command]
        if command == "fly":
            if "--vehicles" not in argv:
                ports = free_udp_ports(3)
                full += ["--vehicles", ",".join(f"udpin:127.0.0.1:{p}" for p in ports)]
            full += ["--mission", path or str(DEMO)]
        elif path is not None:
            full.append(path)
        if "--out" not in argv:
            full += ["--out", str(out)]
        full += argv
        if command != "simulate" and "--connect-timeout" not in argv:
            full += ["--connect-timeout", "0.5"]
        code = _run(full, emulator=False)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 2, captured.err
    assert len(lines) == 1, captured.err
    assert why in lines[0], lines[0]
    assert "Traceback" not in captured.err
    assert captured.out == ""
    assert not out.exists()
    assert sorted(p.name for p in work.iterdir()) == before


def test_the_table_is_at_least_thirty_inputs_across_all_commands() -> None:
    commands = {c[1] for c in CASES}
    assert commands == {"simulate", "fly", "demo", "sim-autopilot"}
    assert len(CASES) >= 30
