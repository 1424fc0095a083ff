"""The vehicle-loss rule measured on a vehicle's return (mavsearch/fly/loss.py), sans IO.

With every link silent no other clock says time went by; the rule is then measured
once the vehicle speaks again, from the jump of its own clock: a gap in its
positions over the threshold, with frames of steps inside it missing, was news that
far behind (a cut link); the same gap with every frame in (a vehicle process that
stalled and then sent what fell due, late) was not.  The flights are in
test_fly_missions.py (cut, heard late, a camera started late) and
test_fly_bad_links.py (every link cut at once).
"""

from __future__ import annotations

import time
from pathlib import Path

from mavsearch.core.agent import Agent
from mavsearch.fly.craft import SEARCHING, Craft
from mavsearch.fly.link import VehicleLink, parse_url
from mavsearch.fly.loss import FOUND_ON_RETURN, LATE, LINK_FLOOR_WALL_S, SILENT, LossRule
from mavsearch.protocol import CameraFrame
from mavsearch.scenario import load_scenario

SC = load_scenario(Path(__file__).resolve().parents[3] / "missions" / "demo.toml")
STEP_S = SC.step_s  # 5 s
T0 = 1000.0  # the vehicle's clock at mission time 0


def _craft(frames: range) -> Craft:
    c = Craft(0, VehicleLink(parse_url("udpin:127.0.0.1:9")), Agent(0, SC), step_s=STEP_S)
    c.status, c.mission_t0_s = SEARCHING, T0
    c.frames = {n: CameraFrame(n, round((T0 + n * STEP_S) * 1000), 0, 0) for n in frames}
    return c


def test_a_gap_with_frames_missing_is_a_loss_found_on_return() -> None:
    rule = LossRule.of(1.0, 1)
    c = _craft(range(0, 13))  # frames 0-12 in, then nothing until 120 s
    rule.gap(c, (T0 + 60.2, 50.0), (T0 + 120.1, 56.0))  # 60 s of its clock, 6 wall s
    assert c.silence == (T0 + 60.2, T0 + 120.1)
    # A frame from before its return (a late one) does not settle it yet.
    assert rule.on_return(c, T0 + 60.0, STEP_S) is None and c.silence is not None
    v = rule.on_return(c, T0 + 125.0, STEP_S)
    assert v is not None and c.silence is None
    assert (v.reason, v.found) == (SILENT, FOUND_ON_RETURN)
    assert v.last_s == T0 + 60.2 and v.back_s == T0 + 120.1
    assert round(v.behind_s, 1) == 59.9
    assert v.since_step == 13 and v.facts["frames_missing"] == 12  # steps 13-24 (at 120 s)


def test_a_stalled_vehicle_that_sends_every_frame_late_is_not_lost() -> None:
    rule = LossRule.of(1.0, 1)
    c = _craft(range(0, 25))  # every frame that fell due came, late
    rule.gap(c, (T0 + 60.2, 50.0), (T0 + 120.1, 56.0))
    assert c.silence is not None
    assert rule.on_return(c, T0 + 125.0, STEP_S) is None and c.silence is None


def test_a_gap_under_the_threshold_is_no_silence() -> None:
    rule = LossRule.of(1.0, 1)
    c = _craft(range(0, 5))
    # More than the link timeout of its own time, but within the wall floor (a fast
    # emulator's scheduling noise) ...
    rule.gap(c, (T0 + 20.0, 50.0), (T0 + 30.0, 50.0 + LINK_FLOOR_WALL_S / 2))
    assert c.silence is None
    # ... or over the wall floor, but within the link timeout of its own time.
    rule.gap(c, (T0 + 20.0, 50.0), (T0 + 20.9, 50.0 + 2 * LINK_FLOOR_WALL_S))
    assert c.silence is None
    assert rule.on_return(c, T0 + 40.0, STEP_S) is None


def _heard(c: Craft, vehicle_s: float) -> None:
    """``c`` heard now (wall), its clock reading ``vehicle_s``."""
    c.link.vehicle_time_s = vehicle_s
    c.link.last_heard = c.link._last_message = time.monotonic()


def test_a_ground_station_stall_is_no_time_behind() -> None:
    """Our process starved for 2 s: afterwards the sockets are read link by link, so
    the link read first is 40 s (2 s at 40x) ahead of the one read last for a moment.
    The stall is nobody's time behind; a vehicle still behind a wall second after it is."""
    rule = LossRule.of(0.5, 2)
    a, b = _craft(range(0, 5)), _craft(range(0, 5))
    b.index = 1
    crafts = [a, b]
    now = time.monotonic()
    for c in crafts:
        c.in_time_wall = now - 2.0  # both in time when the stall began
    _heard(a, T0 + 100.0)  # its backlog not read yet
    _heard(b, T0 + 140.0)  # read first: in time
    # Without the stall taken out, the link read last is found lost at once.
    unjudged = LossRule.of(0.5, 2)
    in_time, verdict = unjudged.judge(a, crafts, now, 1.0, 40.0, 20)
    assert not in_time and verdict is not None and verdict.reason == LATE
    for c in crafts:
        c.in_time_wall = now - 2.0
    rule.unwatched(crafts, 1.95)
    assert rule.judge(a, crafts, now, 1.0, 40.0, 20) == (False, None)
    # Still behind more than a wall second after the stall: lost by the same rule.
    in_time, verdict = rule.judge(a, crafts, now + LINK_FLOOR_WALL_S, 1.0, 40.0, 28)
    assert not in_time and verdict is not None and verdict.reason == LATE
    assert verdict.behind_s == 40.0


def test_after_every_vehicle_stalled_at_once_the_first_heard_makes_no_one_late() -> None:
    """The emulator starved 1.5 s (every link silent, its clocks ran on): the first link
    heard after it is 60 s (1.5 s at 40x) ahead of the others, still unread.  That shared
    silence is no time behind; a vehicle still silent a wall second later is lost."""
    rule = LossRule.of(0.5, 3)
    crafts = [_craft(range(0, 5)) for _ in range(3)]
    now = time.monotonic()
    for i, c in enumerate(crafts):
        c.index = i
        _heard(c, T0 + 100.0)
        c.link.last_heard = c.link._last_message = now - 1.5  # the stall
        c.in_time_wall = now - 1.5
    for c in crafts:  # nobody heard: nobody judged behind
        assert rule.judge(c, crafts, now, 1.0, 40.0, 20) == (True, None)
    _heard(crafts[0], T0 + 160.0)
    assert rule.judge(crafts[1], crafts, now, 1.0, 40.0, 20) == (False, None)
    in_time, verdict = rule.judge(crafts[1], crafts, now + LINK_FLOOR_WALL_S + 0.01, 1.0,
                                  40.0, 28)
    assert not in_time and verdict is not None and verdict.reason == SILENT
