"""The installed commands run our code, not pymavlink's ``mavsearch.py`` log tool.

pymavlink installs ``bin/mavsearch.py`` beside our scripts; before the
launcher both ``mavsearch`` and ``sim-autopilot`` imported it instead of our
package and printed its usage.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[2]


def _script(name: str) -> Path:
    exe = BIN / name
    if not exe.exists():
        pytest.skip(f"{name} is not installed in {BIN} (pip install -e .)")
    return exe


@pytest.mark.parametrize(("script", "expect"), [("mavsearch", "simulate"),
                                                ("sim-autopilot", "--gcs-port-base")])
def test_console_scripts_run_our_code(script: str, expect: str) -> None:
    out = subprocess.run([str(_script(script)), "--help"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert expect in out.stdout


def test_bad_flag_through_the_console_script_exits_2() -> None:
    out = subprocess.run([str(_script("mavsearch")), "simulate", "missions/demo.toml",
                          "--steps", "0"], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert out.returncode == 2
    assert "--steps" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
