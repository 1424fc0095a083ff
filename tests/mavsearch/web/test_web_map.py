"""The browser map, in a real browser: headless Chromium (Debian's ``chromium`` and
``chromium-driver``: ``apt-get install chromium chromium-driver``) driven by Selenium
watches ``mavsearch demo --web`` fly and ``mavsearch view`` replay, and saves a
screenshot of each next to the test's output (its tmp_path)."""

from __future__ import annotations

import asyncio
import json
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from mavsearch import cli
from mavsearch.web.server import QUEUE_FRAMES, Broadcaster, parse_address

BIN = Path(sys.executable).parent
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1280,900")

needs_browser = pytest.mark.skipif(
    CHROMIUM is None or DRIVER is None,
    reason="no Chromium: apt-get install chromium chromium-driver (Debian)")


def test_parse_address_defaults_to_loopback() -> None:
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:8080") == ("0.0.0.0", 8080)
    assert parse_address("[::1]:9000") == ("::1", 9000)


@pytest.mark.parametrize("argv", [["demo", "--web", "nope"], ["demo", "--web", "1:99999"],
                                  ["view", "/nonexistent", "--web", "x:y"]])
def test_bad_web_address_is_exit_2_before_anything_flies(argv: list[str], capsys: Any) -> None:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "--web" in err and len(err.splitlines()) == 1


def test_a_slow_browser_loses_old_frames_and_holds_nobody_up() -> None:
    async def scenario() -> tuple[list[str], Broadcaster, float]:
        hub = Broadcaster()
        slow = hub.subscribe()  # never read
        t0 = time.perf_counter()
        for k in range(50):
            hub.publish({"k": k})
        spent = time.perf_counter() - t0
        return [slow.get_nowait() for _ in range(slow.qsize())], hub, spent

    kept, hub, _spent = asyncio.run(scenario())
    assert [json.loads(t)["k"] for t in kept] == list(range(50 - QUEUE_FRAMES, 50))
    assert hub.dropped == 50 - QUEUE_FRAMES


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Proc:
    """A mavsearch command in the background; its stderr lines read on a thread."""

    def __init__(self, *argv: str, cwd: Path) -> None:
        self.proc = subprocess.Popen([str(BIN / "mavsearch"), *argv], cwd=cwd, text=True,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.put(line)

    def url(self, timeout: float = 120.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=1.0)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            self.seen.append(line)
            if "http://" in line:
                return line[line.index("http://"):].split()[0]
        raise AssertionError(f"no URL from {self.proc.args}: {''.join(self.seen)}")

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        return self.proc.wait()


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Any]:
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in FLAGS:
        opts.add_argument(flag)
    opts.add_argument(f"--user-data-dir={tmp_path / 'chromium-profile'}")
    driver = webdriver.Chrome(options=opts, service=Service(DRIVER))
    driver.set_page_load_timeout(120)
    try:
        yield driver
    finally:
        driver.quit()


def _wait(driver: Any, script: str, timeout: float = 120.0) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = driver.execute_script(script)
        if value:
            return value
        time.sleep(0.3)
    raise AssertionError(f"never true in the page: {script}")


STATE = "return window.mavsearch && window.mavsearch.last"


@needs_browser
@pytest.mark.timeout(400)
def test_live_map_shows_the_demo_flying(browser: Any, tmp_path: Path) -> None:
    port = _free_tcp_port()
    demo = _Proc("demo", "--web", f"127.0.0.1:{port}", "--speed", "20", "--steps", "60",
                 "--json", cwd=tmp_path)
    try:
        url = demo.url()
        assert url == f"http://127.0.0.1:{port}/"
        browser.get(url)
        first = _wait(browser, f"{STATE} && window.mavsearch.last.k >= 0 && "
                               "window.mavsearch.last")
        assert len(first["vehicles"]) == 3
        assert len(browser.find_elements("css selector", "path.vehicle")) == 3
        assert browser.find_elements("css selector", "img.heat.psi")  # the uncertainty map
        figures = browser.find_element("id", "figures").text
        assert "coverage" in figures and "captures per class" in figures
        key = browser.find_element("id", "key").text  # what the marks mean, for a newcomer
        assert all(w in key for w in ("vehicle", "heading", "planned", "radio link",
                                      "R(t)", "detection", "false alarm", "capture"))
        # It changes: later steps, the vehicles elsewhere, the figures redrawn.
        later = _wait(browser, f"{STATE} && window.mavsearch.last.k >= {first['k'] + 3} && "
                               "window.mavsearch.last", timeout=200)
        moved = [(a["x"], a["y"]) != (b["x"], b["y"])
                 for a, b in zip(first["vehicles"], later["vehicles"], strict=True)]
        assert all(moved)
        assert later["coverage"] > first["coverage"]
        assert browser.find_element("id", "fig-time").text != f"mission time {first['t']:.0f} s"
        browser.find_element("css selector", "input[value=p]").click()
        _wait(browser, "return document.querySelector('img.heat.p') !== null", timeout=30)
        browser.save_screenshot(str(tmp_path / "live-map.png"))
    finally:
        code = demo.stop()
    assert (tmp_path / "live-map.png").stat().st_size > 10_000
    assert code in (0, 4)  # completed, or interrupted by our SIGINT (README's exit table)


@needs_browser
@pytest.mark.timeout(300)
def test_view_replays_a_run_with_a_time_slider(browser: Any, tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert cli.main(["simulate", "demo", "--steps", "30", "--out", str(out), "--json"]) == 0
    port = _free_tcp_port()
    view = _Proc("view", str(out), "--web", f"127.0.0.1:{port}", cwd=tmp_path)
    try:
        browser.get(view.url())
        _wait(browser, STATE)
        slider = browser.find_element("id", "slider")
        assert slider.get_attribute("max") == "29"
        assert "step 1/30" in browser.find_element("id", "fig-time").text
        browser.execute_script("const s = document.getElementById('slider'); s.value = 29;"
                               "s.dispatchEvent(new Event('input'));")
        last = _wait(browser, f"{STATE} && window.mavsearch.last.k === 29 && "
                              "window.mavsearch.last")
        assert "step 30/30" in browser.find_element("id", "fig-time").text
        summary = json.loads((out / "summary.json").read_text())
        assert last["coverage"] == pytest.approx(summary["coverage"], abs=1e-4)
        assert len(last["captures"]) == len(summary["captures"])
        assert len(browser.find_elements("css selector", "path.capture")) == len(
            summary["captures"])
        assert all(len(v["track"]) == 30 for v in last["vehicles"])
        assert len(browser.find_elements("css selector", "path.heading")) == 3
        assert browser.find_element("id", "fig-exchanges").text == \
            f"map exchanges {summary['exchanges']}"
        # simulate keeps no target-probability map: the page says so, not a blank layer.
        assert not browser.find_element("css selector", "input[value=p]").is_enabled()
        browser.save_screenshot(str(tmp_path / "replay.png"))
    finally:
        assert view.stop() == 0


@needs_browser
@pytest.mark.timeout(400)
def test_view_replays_a_flight_as_the_live_page_showed_it(browser: Any, tmp_path: Path) -> None:
    """A flight's replay has what a headless run's lacks: the target-probability map,
    headings, plans, map exchanges, and the radio links (flight.jsonl keeps them)."""
    out = tmp_path / "flight"
    assert cli.main(["demo", "--speed", "40", "--steps", "30", "--out", str(out),
                     "--json"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    port = _free_tcp_port()
    view = _Proc("view", str(out), "--web", f"127.0.0.1:{port}", cwd=tmp_path)
    try:
        url = view.url()
        browser.get(url)
        _wait(browser, STATE)
        assert browser.find_element("id", "slider").get_attribute("max") == "29"
        frames = browser.execute_script(
            "return fetch('/api/replay').then((r) => r.json())")
        assert len(frames) == 30 and all("p" in f for f in frames)  # the demo: every step
        # A step with vehicles in radio range (the demo's start within R = 600 m of each
        # other at some point: they exchanged maps), else the last one.
        linked = next((f["k"] for f in frames if f["links"]), 29)
        assert summary["exchanges"] == 0 or frames[linked]["links"]
        for k in (linked, 29):
            browser.execute_script(f"const s = document.getElementById('slider'); s.value = {k};"
                                   "s.dispatchEvent(new Event('input'));")
            shown = _wait(browser, f"{STATE} && window.mavsearch.last.k === {k} && "
                                   "window.mavsearch.last")
            assert len(browser.find_elements("css selector", "path.link")) == \
                len(shown["links"])
        assert len(browser.find_elements("css selector", "path.heading")) == 3
        assert len(browser.find_elements("css selector", "path.plan")) >= 1
        assert len(browser.find_elements("css selector", "path.track")) == 3
        assert browser.find_element("id", "fig-exchanges").text == \
            f"map exchanges {summary['exchanges']}"
        assert "step 30/30" in browser.find_element("id", "fig-time").text
        p_choice = browser.find_element("css selector", "input[value=p]")
        assert p_choice.is_enabled()
        p_choice.click()
        _wait(browser, "return document.querySelector('img.heat.p') !== null", timeout=30)
        browser.save_screenshot(str(tmp_path / "replay-flight.png"))
    finally:
        assert view.stop() == 0
    assert (tmp_path / "replay-flight.png").stat().st_size > 10_000
