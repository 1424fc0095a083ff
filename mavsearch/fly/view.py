"""The operator's live view (rich): one row per vehicle, swarm lines, a progress bar."""

from __future__ import annotations

import time

from rich.console import Group
from rich.progress import BarColumn, Progress, TextColumn
from rich.table import Table

from mavsearch.fly.runner import Runner
from mavsearch.report import CLASSES

_STYLE = {"searching": "green", "lost": "bold red", "ready": "cyan", "connecting": "yellow",
          "done": "dim", "relaunching": "magenta", "failed": "bold red"}


def vehicle_table(runner: Runner) -> Table:
    t = Table(title="vehicles", expand=False, padding=(0, 1))
    for col in ("#", "link", "heard", "mode", "armed", "cell", "hdg", "nbrs", "decision",
                "uploads", "dropped"):
        t.add_column(col, no_wrap=True)
    for c in runner.crafts:
        silent = c.link.silent_for()
        heard = "never" if silent == float("inf") else f"{silent:.1f}s"
        dec = c.last_decision
        last = f"{dec.u:+d} {dec.mode[:3]}" if dec is not None else "-"
        st = c.agent.state
        style = _STYLE.get(c.status, "")
        t.add_row(str(c.number), f"[{style}]{c.status}[/]", heard, c.mode.removeprefix("AUTO."),
                  "yes" if c.armed else "no", f"{st.x},{st.y}", str(st.heading * 45),
                  str(c.neighbours), last, f"{c.uploads}/{c.upload_failures}", str(c.dropped))
    return t


def swarm_lines(runner: Runner) -> str:
    res = runner.result
    sc = runner.scenario
    cov = res.coverage[-1] if res.coverage else 0.0
    caps = {k: 0 for k in CLASSES}
    for cap in res.captures.values():
        caps[str(cap.target_class)] += 1
    targets = {k: 0 for k in CLASSES}
    for tg in sc.targets:
        targets[str(tg.target_class)] += 1
    cap_text = " ".join(f"c{k}:{caps[k]}/{targets[k]}" for k in CLASSES if targets[k])
    ex = sum(r.exchanges for r in res.records)
    radio = {"local": "radio local (sharing gated by reported positions in the planner)"}.get(
        runner.radio_mode, f"radio {runner.radio_mode}")
    return (f"mission {res.mission_s:7.1f} s   speed x{res.speed_factor:5.1f}   coverage "
            f"{100 * cov:5.1f} %   captures {cap_text or '-'}   exchanges {ex}   {radio}")


class LiveView:
    """Renders on every step; rich.live.Live redraws it a few times a second."""

    def __init__(self, runner: Runner) -> None:
        self.runner = runner
        self.progress = Progress(TextColumn("mission time"), BarColumn(),
                                 TextColumn("{task.completed:.0f}/{task.total:.0f} s"))
        self.task = self.progress.add_task("mission", total=runner.steps * runner.scenario.step_s)
        self._last = 0.0

    def __rich__(self) -> Group:
        done = len(self.runner.result.records) * self.runner.scenario.step_s
        self.progress.update(self.task, completed=done)
        return Group(vehicle_table(self.runner), swarm_lines(self.runner), self.progress)

    def throttle(self) -> bool:
        now = time.monotonic()
        if now - self._last < 0.1:
            return False
        self._last = now
        return True
