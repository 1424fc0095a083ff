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

from pathlib import Path

from mavsearch.core.agent import Agent
from mavsearch.fly.craft import SEARCHING, Craft
from mavsearch.fly.link import VehicleLink, parse_url
from mavsearch.fly.loss import FOUND_ON_RETURN, LINK_FLOOR_WALL_S, SILENT, LossRule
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
