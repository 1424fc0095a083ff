"""The swarm clock: offsets and rates of separate vehicle clocks."""

from __future__ import annotations

import pytest

from mavsearch.fly.clock import SwarmClock


def test_offsets_and_rates_carry_times_between_vehicle_clocks() -> None:
    swarm = SwarmClock.of(2)
    for i in range(50):
        wall = 100.0 + 0.05 * i
        swarm.feed(0, wall, 5.0 * (wall - 100.0) + 20.0)  # 5x, booted 20 s before
        swarm.feed(1, wall, 4.5 * (wall - 100.0) + 3.0)  # 4.5x (a loaded process), later boot
    a, b = swarm.clocks
    assert a.rate == pytest.approx(5.0) and b.rate == pytest.approx(4.5)
    wall = 102.45
    assert swarm.now(wall) == pytest.approx(5.0 * 2.45 + 20.0)
    # The same instant on vehicle 2's own clock, and back.
    on_2 = swarm.to_vehicle(1, swarm.now(wall), wall)
    assert on_2 == pytest.approx(4.5 * 2.45 + 3.0)
    assert swarm.to_swarm(1, on_2, wall) == pytest.approx(swarm.now(wall))


def test_a_reboot_restarts_the_fit() -> None:
    swarm = SwarmClock.of(1)
    for i in range(20):
        swarm.feed(0, 0.1 * i, 500.0 + 0.1 * i)
    swarm.feed(0, 2.1, 0.1)  # rebooted
    assert len(swarm.clocks[0].samples) == 1 and swarm.now(2.1) == pytest.approx(0.1)


def test_a_links_rate_is_known_after_a_twentieth_of_a_second_and_refined_after_one() -> None:
    # At 200x connecting, take-off and the run-in take under a wall second; the waits in
    # vehicle time (wall_for) must not run at the unmeasured rate of 1 meanwhile.
    from mavsearch.fly.link import RATE_FIRST_SPAN_S, RATE_SPAN_S, VehicleLink, parse_url

    link = VehicleLink(parse_url("udpin:127.0.0.1:9"))
    link._measure_rate(100.0, 50.0)
    link._measure_rate(100.0 + 0.5 * RATE_FIRST_SPAN_S, 55.0)
    assert link.rate == 1.0  # too short a span to tell
    link._measure_rate(100.0 + 1.2 * RATE_FIRST_SPAN_S, 50.0 + 240.0 * RATE_FIRST_SPAN_S)
    assert link.rate == pytest.approx(200.0)
    assert link.wall_for(5.0, 0.0) == pytest.approx(0.025)
    # The first estimate keeps its reference: the next one spans the full second.
    link._measure_rate(100.0 + 1.2 * RATE_SPAN_S, 50.0 + 228.0 * RATE_SPAN_S)
    assert link.rate == pytest.approx(190.0)
