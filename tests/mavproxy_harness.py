"""MAVProxy as an operator runs it: ``mavproxy.py --master=udp:127.0.0.1:P``, typed at
over stdin, its console lines read back (tests/sim_autopilot/test_mavproxy.py,
tests/mavsearch/export/test_export_mavproxy.py)."""

from __future__ import annotations

import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest


def _mavproxy_cmd() -> list[str]:
    script = Path(sys.executable).with_name("mavproxy.py")
    if script.exists():
        return [sys.executable, str(script)]
    found = shutil.which("mavproxy.py")
    if found is None:
        pytest.skip("MAVProxy is installed but mavproxy.py is not on PATH")
    return [sys.executable, found]


class MavProxy:
    """mavproxy.py as a subprocess: commands on stdin, its console lines on stdout."""

    def __init__(self, port: int, home: Path) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1", HOME=str(home))  # no ~/.mavinit.scr
        self.proc = subprocess.Popen(
            [
                *_mavproxy_cmd(),
                f"--master=udp:127.0.0.1:{port}",
                f"--state-basedir={home / 'state'}",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
            cwd=home,
        )
        self.lines: list[str] = []
        self._q: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            self._q.put(raw.rstrip("\n"))
        self._q.put(None)

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.lines.append(f">> {command}")
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout: float = 10.0) -> re.Match[str]:
        """The first new console line matching ``pattern`` (a prompt like ``MAV> `` stripped)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            try:
                line = self._q.get(timeout=max(0.0, left)) if left > 0 else None
            except queue.Empty:
                line = None
            if line is None:
                raise AssertionError(
                    f"MAVProxy never printed /{pattern}/; it printed:\n" + "\n".join(self.lines)
                )
            self.lines.append(line)
            m = rx.search(re.sub(r"^(?:[A-Z0-9_.]+> )+", "", line))
            if m is not None:
                return m

    def close(self) -> None:
        """End of input, as an operator's Ctrl-D: MAVProxy stops."""
        if self.proc.poll() is None:
            try:
                assert self.proc.stdin is not None
                self.proc.stdin.close()
                self.proc.wait(10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()
