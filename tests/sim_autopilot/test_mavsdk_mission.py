"""MAVSDK-Python 4.x (an independent MAVLink client) flies a mission on the emulator."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import pytest

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.mission import MissionItem, MissionPlan  # noqa: E402

from mavsearch.geo import GridGeo  # noqa: E402


async def _first(gen: Any, cond: Any = lambda _x: True, timeout: float = 20.0) -> Any:
    async def take() -> Any:
        async for x in gen:
            if cond(x):
                return x
        return None

    return await asyncio.wait_for(take(), timeout)


def _item(lat: float, lon: float, speed: float | None = None) -> MissionItem:
    return MissionItem(
        latitude_deg=lat,
        longitude_deg=lon,
        relative_altitude_m=40.0,
        speed_m_s=speed,
        is_fly_through=True,
        acceptance_radius_m=15.0,
    )


async def _fly(port: int) -> dict[str, Any]:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(15.0)
        assert system is not None, "MAVSDK saw no autopilot"
        telemetry, mission, action = (
            TelemetryAsync(system),
            MissionAsync(system),
            ActionAsync(system),
        )
        pos = await _first(telemetry.subscribe_position(), lambda p: abs(p.latitude_deg) > 1)
        home = await _first(telemetry.subscribe_home(), lambda h: abs(h.latitude_deg) > 1)
        geo = GridGeo(home.latitude_deg, home.longitude_deg, 1.0)
        legs = [(0.0, 300.0), (300.0, 300.0), (300.0, 0.0)]  # east, north metres from home
        items = [
            _item(*geo.metres_to_latlon(e, n)[::1], speed=25.0 if i == 1 else None)
            for i, (e, n) in enumerate(legs)
        ]
        await mission.upload_mission(MissionPlan(items))
        downloaded = await mission.download_mission()
        await action.arm()
        await mission.start_mission()
        progress = await _first(
            mission.subscribe_mission_progress(),
            lambda p: p.total > 0 and p.current == p.total,
            timeout=60.0,
        )
        finished = await mission.is_mission_finished()
        end = await _first(telemetry.subscribe_position())
        armed = await _first(telemetry.subscribe_armed())
        return {
            "pos": pos,
            "home": home,
            "items": items,
            "downloaded": downloaded,
            "progress": progress,
            "finished": finished,
            "end": end,
            "armed": armed,
            "geo": geo,
        }


@pytest.mark.timeout(120)
def test_mavsdk_connects_uploads_arms_and_finishes_the_mission(emulator_factory: Any) -> None:
    emu = emulator_factory(vehicles=1, speed=10.0)
    r = asyncio.run(_fly(emu.gcs_ports[0]))
    # Position and home as PX4 SITL's default home, on the ground.
    assert r["pos"].latitude_deg == pytest.approx(47.397742, abs=1e-5)
    assert r["home"].longitude_deg == pytest.approx(8.545594, abs=1e-5)
    assert r["pos"].relative_altitude_m == pytest.approx(0.0, abs=0.5)
    # The round trip keeps the waypoints (MAVSDK rebuilds its items from the wire).
    got = r["downloaded"].mission_items
    assert len(got) == 3
    for a, b in zip(got, r["items"], strict=True):
        assert a.latitude_deg == pytest.approx(b.latitude_deg, abs=1e-6)
        assert a.longitude_deg == pytest.approx(b.longitude_deg, abs=1e-6)
    assert got[1].speed_m_s == pytest.approx(25.0)
    assert r["progress"].current == r["progress"].total == 3
    assert r["finished"] is True
    assert r["armed"] is True
    # It is where the last waypoint is (loitering around it), at mission altitude.
    e, n = r["geo"].latlon_to_metres(r["end"].latitude_deg, r["end"].longitude_deg)
    assert math.hypot(e - 300.0, n - 0.0) < 400.0
    assert r["end"].relative_altitude_m == pytest.approx(40.0, abs=10.0)


async def _health_params_takeoff(port: int) -> dict[str, Any]:
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.plugins.telemetry import FlightMode

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(15.0)
        assert system is not None
        telemetry, action, param = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
        healthy = await _first(telemetry.subscribe_health_all_ok(), lambda ok: ok)
        await param.set_param_float("NAV_ACC_RAD", 12.5)
        # PX4 integers travel bytewise. A long COM_DL_LOSS_T also keeps MAVSDK's 1 Hz
        # wall-clock heartbeat (10 s of vehicle time at 10x) from tripping a failsafe.
        await param.set_param_int("COM_DL_LOSS_T", 300)
        acc, dll = (
            await param.get_param_float("NAV_ACC_RAD"),
            await param.get_param_int("COM_DL_LOSS_T"),
        )
        await action.arm()
        await action.takeoff()
        in_air = await _first(telemetry.subscribe_in_air(), lambda x: x)
        mode = await _first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)
        return {"healthy": healthy, "acc": acc, "dll": dll, "in_air": in_air, "mode": mode}


@pytest.mark.timeout(90)
def test_mavsdk_health_params_and_takeoff_to_hold(emulator_factory: Any) -> None:
    from mavsdk.plugins.telemetry import FlightMode

    emu = emulator_factory(vehicles=1, speed=10.0)
    r = asyncio.run(_health_params_takeoff(emu.gcs_ports[0]))
    assert r["healthy"] is True  # SYS_STATUS health and pre-arm bits as PX4
    assert r["acc"] == pytest.approx(12.5)
    assert r["dll"] == 300
    assert r["in_air"] is True
    assert r["mode"] == FlightMode.HOLD  # PX4: a takeoff ends in Hold
