"""How the agents' snapshots reach each other (step 2 of docs/architecture.md).

An exchange is an object with three calls, made by :class:`~mavsearch.swarm.
engine.SwarmEngine` in this order every step:

- ``post(k, snaps, cells, alive, range_m)``: the step-k snapshots of the live
  agents go out (``cells``: where each UAV is reported at step k);
- ``await settle(k)``: wait, bounded, for what is still on its way (a driver
  that cannot wait, ``simulate``, flies only exchanges that never need to);
- ``collect(k, alive) -> Delivery``: per receiver, the step-k snapshots it got
  and the late ones from earlier steps.

``local`` (:class:`LocalExchange`) decides who hears whom from the cells and
R(k·step_s) (Eq. 26-27, :func:`mavsearch.core.comm.comm_matrix`): ``simulate``
always, ``fly --radio local`` from the vehicles' reported cells.  ``fly
--radio mesh`` sends them through the vehicles' radios
(:class:`mavsearch.fly.radio.MeshExchange`).  A new way is one class
registered under its name with :func:`register_exchange`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from mavsearch.core.agent import SharedState
from mavsearch.core.comm import comm_matrix

__all__ = ["EXCHANGES", "Delivery", "Exchange", "LocalExchange", "register_exchange"]


@dataclass
class Delivery:
    """What each receiver (0-based) got at one step: ``now[i]`` the step-k snapshots,
    fused and counted as exchanges; ``late[i]`` older ones, fused but not counted."""

    now: list[list[SharedState]]
    late: list[list[SharedState]]


class Exchange(Protocol):
    name: str
    note: str | None  # said once at a flight's start (fly), None: nothing to say
    vehicle_radios: bool  # carried by the vehicles' radios (a demo's emulator keeps its own on)

    def post(self, k: int, snaps: dict[int, SharedState], cells: np.ndarray,
             alive: np.ndarray, range_m: float) -> None: ...

    async def settle(self, k: int) -> None: ...

    def collect(self, k: int, alive: np.ndarray) -> Delivery: ...

    # For a driver that flies vehicles (fly): ``join(index, link)`` hands the
    # exchange vehicle ``index``'s link and returns the listener for what the
    # link brings it (or None); ``step_log`` and ``totals`` are what
    # flight.jsonl and the report say of it.
    def join(self, index: int, link: Any) -> Callable[[int, Any], None] | None: ...

    def step_log(self, snaps: dict[int, SharedState], fused: int) -> dict[str, Any]: ...

    def totals(self) -> dict[str, Any]: ...


# name -> factory(**context): each driver passes what it has (cell_m always).
EXCHANGES: dict[str, Callable[..., Exchange]] = {}


def register_exchange(name: str) -> Callable[[type], type]:
    """Class decorator: the exchange ``name`` is made by ``cls(**context)``."""
    def put(cls: type) -> type:
        EXCHANGES[name] = cls
        return cls
    return put


@register_exchange("local")
class LocalExchange:
    """Eq. 26-27 on cells: i hears j when both are alive and within R of each other."""

    name = "local"
    vehicle_radios = False
    note: str | None = ("radio local: map sharing is gated inside the planner by the "
                        "vehicles' reported cells and the scenario's R(t), not by a real radio")

    def __init__(self, cell_m: float, **_context: Any) -> None:
        self.cell_m = cell_m
        self._snaps: dict[int, SharedState] = {}
        self.links = np.zeros((0, 0), dtype=bool)

    def post(self, k: int, snaps: dict[int, SharedState], cells: np.ndarray,
             alive: np.ndarray, range_m: float) -> None:
        self._snaps = snaps
        self.links = comm_matrix(cells, range_m, self.cell_m, alive)

    async def settle(self, k: int) -> None:
        return None  # nothing is on its way: the cells decided it

    def collect(self, k: int, alive: np.ndarray) -> Delivery:
        n = len(alive)
        # In sender order, as simulate always fused them.
        now = [[self._snaps[int(j)] for j in np.flatnonzero(self.links[i])] if alive[i] else []
               for i in range(n)]
        return Delivery(now, [[] for _ in range(n)])

    def join(self, index: int, link: Any) -> None:
        return None  # it needs no link: the cells decide

    def step_log(self, snaps: dict[int, SharedState], fused: int) -> dict[str, Any]:
        return {"bytes": sum(len(s.to_bytes()) for s in snaps.values()) if fused else 0}

    def totals(self) -> dict[str, Any]:
        return {"radio_bytes_per_message": None, "radio_late": 0, "radio_garbage": 0,
                "radio_rebroadcasts": 0, "radio_duplicates": 0, "radio_missing": 0}
