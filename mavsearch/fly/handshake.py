"""The one handshake helper: send, then await an expected reply, with retries.

"Send this, then expect a message of type T whose fields match these values
from system S within t seconds, retrying n times" serves mission upload,
command ACKs and parameter sets alike; there are no ad-hoc polling loops.
Expectations are asyncio futures resolved by the link's receive path
(:meth:`Expectations.feed` is a link listener).

Timeouts are wall-clock seconds.  They guard the protocol exchange itself
(a reply to a datagram), which takes the same wall time whatever the
vehicle's speed factor; mission timing is in vehicle time elsewhere.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

Message = Any
Predicate = Callable[[Message], bool]


def addressed_to(msg: Message, me: tuple[int, int]) -> bool:
    """A reply is for ``me`` (system, component) unless it names another target
    (0 = broadcast; old autopilots leave COMMAND_ACK's target fields 0).  What a
    vehicle says to another ground station on the same link is never ours."""
    ts = getattr(msg, "target_system", 0)
    tc = getattr(msg, "target_component", 0)
    return ts in (0, me[0]) and tc in (0, me[1])


class HandshakeTimeout(TimeoutError):
    """No matching reply after all retries."""


@dataclass
class _Pending:
    types: frozenset[str]
    fields: dict[str, Any]
    predicate: Predicate | None
    future: asyncio.Future[Message]

    def matches(self, msg: Message) -> bool:
        if msg.get_type() not in self.types:
            return False
        for name, value in self.fields.items():
            if getattr(msg, name, None) != value:
                return False
        return self.predicate is None or bool(self.predicate(msg))


@dataclass
class Expectations:
    """Pending expectations on one link (the link has already filtered by system)."""

    _pending: list[_Pending] = field(default_factory=list)

    def expect(
        self,
        types: str | Iterable[str],
        fields: dict[str, Any] | None = None,
        predicate: Predicate | None = None,
    ) -> asyncio.Future[Message]:
        names = frozenset([types] if isinstance(types, str) else types)
        fut: asyncio.Future[Message] = asyncio.get_running_loop().create_future()
        self._pending.append(_Pending(names, dict(fields or {}), predicate, fut))
        return fut

    def feed(self, msg: Message) -> None:
        """Link listener: resolve every pending expectation this message satisfies."""
        if not self._pending:
            return
        keep = []
        for p in self._pending:
            if p.future.done():
                continue
            if p.matches(msg):
                p.future.set_result(msg)
            else:
                keep.append(p)
        self._pending = keep


async def request(
    expectations: Expectations,
    send: Callable[[int], None] | None,
    types: str | Iterable[str],
    fields: dict[str, Any] | None = None,
    predicate: Predicate | None = None,
    *,
    progress: Predicate | None = None,
    progress_limit: int = 0,
    timeout_s: float = 0.5,
    retries: int = 3,
    vehicle_clock: Callable[[], float] | None = None,
    vehicle_s: float = 0.0,
    cap_s: float = 30.0,
    floor_s: float = 0.2,
    what: str = "",
) -> Message:
    """Send (``send(attempt)``, attempt = 0, 1, ...) and await the matching reply.

    The expectation is registered before sending so that a reply that comes
    back at once cannot be missed.  ``send=None`` only waits.  A message of
    ``types``/``fields`` that satisfies ``progress`` (e.g. COMMAND_ACK
    IN_PROGRESS) means the request arrived: from then on a silence extends
    the wait instead of re-sending, at most ``progress_limit`` times.
    Each attempt waits ``timeout_s`` of wall time; with ``vehicle_clock`` it waits
    ``vehicle_s`` of the vehicle's time instead (so the result does not depend on
    the speed-up: a loaded vehicle whose clock runs slow gets longer, a fast one
    shorter), at least ``floor_s`` wall seconds against scheduling noise, and
    ``timeout_s`` wall seconds at most while its clock stands still (silent, or
    a lockstep simulator stopped), at most ``cap_s`` wall seconds in all.  The
    reply is awaited across attempts, so a late one is never lost.
    Raises :class:`HandshakeTimeout` after ``1 + retries`` silent attempts,
    naming ``what`` was asked.
    """
    heard = 0

    def check(msg: Message) -> bool:
        nonlocal heard
        if progress is not None and progress(msg):
            heard += 1
            return False
        return predicate is None or bool(predicate(msg))

    async def wait_once() -> bool:
        if vehicle_clock is None:
            done, _ = await asyncio.wait({fut}, timeout=timeout_s)
            return bool(done)
        began, v0 = time.monotonic(), vehicle_clock()
        await asyncio.wait({fut}, timeout=min(floor_s, timeout_s))
        mark, moved = vehicle_clock(), time.monotonic()
        while not fut.done() and vehicle_clock() - v0 < vehicle_s and \
                time.monotonic() - began < cap_s:
            if vehicle_clock() != mark:
                mark, moved = vehicle_clock(), time.monotonic()
            elif time.monotonic() - moved > timeout_s:
                break  # a silent vehicle: its clock stands still, nothing to wait for
            await asyncio.wait({fut}, timeout=0.05)
        return fut.done()

    fut = expectations.expect(types, fields, check)
    wall0 = time.monotonic()
    try:
        attempt, extended = 0, 0
        while attempt <= retries:
            if send is not None:
                send(attempt)
            while True:
                if await wait_once():
                    return fut.result()
                if not heard or extended >= progress_limit:
                    break
                extended += 1  # the vehicle is working on it: wait on, do not re-send
            attempt += 1
        names = "/".join(sorted([types] if isinstance(types, str) else types))
        about = f" for {what}" if what else ""
        raise HandshakeTimeout(f"no {names}{about} after {retries + 1} tries "
                               f"({time.monotonic() - wall0:.1f} s)")
    finally:
        if not fut.done():
            fut.cancel()  # pruned from the pending list by the next feed()
