"""Point-mass flight models: what the vehicle does between two ticks.

Sans-IO and in a local flat plane: east/north metres in the fleet's
azimuthal-equidistant frame (mavsearch.geo.GridGeo, so lat/lon agree with
pyproj), altitude in metres above home.  Headings are compass angles
(0 = north, clockwise) in radians.

Fixed-wing: holds its commanded airspeed (acceleration-limited), turns at the
bank-limited rate ``omega = g tan(phi_max) / v``, pursues the target point,
climbs and sinks within limits, circles a loiter centre with a vector field.
Multicopter: flies straight to the point, brakes to stop on it and hovers.
A tick is integrated in sub-steps of at most ``MAX_SUBSTEP_S`` of vehicle time
so that a fast clock (large ticks) flies the same paths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

G = 9.80665
TWO_PI = 2.0 * math.pi
MAX_SUBSTEP_S = 0.1

# Guidance kinds.
GROUND = "ground"  # on the ground, or hold still if it is one
TAKEOFF = "takeoff"  # climb to alt; fixed-wing straight ahead, multicopter vertically
GOTO = "goto"  # fly to (east, north, alt)
LOITER = "loiter"  # circle (fixed-wing) / hover (multicopter) at (east, north, alt)
LAND = "land"  # descend at (east, north) to the ground
FALL = "fall"  # dead: drop straight down


@dataclass
class Guidance:
    kind: str = GROUND
    east: float = 0.0
    north: float = 0.0
    alt: float = 0.0
    speed: float = 0.0
    radius: float = 80.0
    clockwise: bool = True
    takeoff_climb: float = 0.0  # multicopter take-off climb rate (PX4 MPC_TKO_SPEED); 0: the limit


@dataclass
class Limits:
    fixed_wing: bool
    bank_rad: float = math.radians(50.0)
    climb_mps: float = 5.0
    sink_mps: float = 5.0
    accel_mps2: float = 3.0
    yaw_rate_mc: float = math.radians(90.0)


def wrap_pi(a: float) -> float:
    return (a + math.pi) % TWO_PI - math.pi


class Kinematics:
    """The state of one airframe and its integrator."""

    def __init__(self, limits: Limits, east: float, north: float, yaw: float) -> None:
        self.limits = limits
        self.east = east
        self.north = north
        self.alt = 0.0  # above home
        self.yaw = yaw % TWO_PI
        self.speed = 0.0  # horizontal, m/s
        self.climb = 0.0  # m/s, up positive
        self.yaw_rate = 0.0
        self.airborne = False

    # ------------------------------------------------------------ queries

    @property
    def roll(self) -> float:
        """Bank angle of a coordinated turn, tan(phi) = v omega / g."""
        if not self.limits.fixed_wing:
            return 0.0
        return math.atan(self.speed * self.yaw_rate / G)

    @property
    def pitch(self) -> float:
        return (
            math.atan2(self.climb, self.speed) if self.limits.fixed_wing and self.speed > 1 else 0.0
        )

    def turn_radius(self, speed: float | None = None) -> float:
        v = self.speed if speed is None else speed
        return v * v / (G * math.tan(self.limits.bank_rad))

    def distance_to(self, east: float, north: float) -> float:
        return math.hypot(east - self.east, north - self.north)

    def reached(self, east: float, north: float, acceptance_m: float) -> bool:
        """Inside the acceptance radius, or (fixed-wing) passing a point it cannot turn onto.

        A point inside the turning circle would otherwise be orbited forever;
        PX4's fixed-wing guidance likewise switches once the point is abeam.
        """
        d = self.distance_to(east, north)
        if d <= acceptance_m:
            return True
        if self.limits.fixed_wing and d < 2.0 * self.turn_radius():
            bearing = math.atan2(east - self.east, north - self.north)
            return abs(wrap_pi(bearing - self.yaw)) > math.pi / 2
        return False

    # ------------------------------------------------------------ integration

    def step(self, dt: float, g: Guidance) -> None:
        """Advance by dt seconds of vehicle time under guidance g."""
        if dt <= 0:
            return
        n = max(1, math.ceil(dt / MAX_SUBSTEP_S))
        h = dt / n
        fly = self._fixed_wing_step if self.limits.fixed_wing else self._multicopter_step
        for _ in range(n):
            if g.kind == FALL:
                self._fall(h)
            elif g.kind == GROUND and not self.airborne:
                self.speed = self.climb = self.yaw_rate = 0.0
            else:
                fly(h, g)

    def _fall(self, h: float) -> None:
        self.speed = max(0.0, self.speed - 5.0 * h)
        self.climb = max(self.climb - G * h, -50.0)
        self.yaw_rate = 0.0
        self._move(h)
        if self.alt <= 0.0:
            self.alt, self.climb, self.speed, self.airborne = 0.0, 0.0, 0.0, False

    def _move(self, h: float) -> None:
        self.east += self.speed * math.sin(self.yaw) * h
        self.north += self.speed * math.cos(self.yaw) * h
        self.alt += self.climb * h

    def _vertical(self, h: float, target_alt: float, up: float, down: float) -> None:
        err = target_alt - self.alt
        self.climb = max(-down, min(up, err / h))

    def _touchdown(self) -> None:
        if self.alt <= 0.0:
            self.alt = 0.0
            self.climb = self.speed = self.yaw_rate = 0.0
            self.airborne = False

    def _fixed_wing_step(self, h: float, g: Guidance) -> None:
        lim = self.limits
        self.airborne = True
        # Airspeed: acceleration-limited towards the command (Eq.-free: kinematic model).
        dv = g.speed - self.speed
        self.speed += max(-lim.accel_mps2 * h, min(lim.accel_mps2 * h, dv))
        v = max(self.speed, 1.0)
        if g.kind == TAKEOFF:
            course = self.yaw  # runway heading until the altitude is made
        elif g.kind in (LOITER, LAND):
            radius = max(g.radius, 1.2 * self.turn_radius(v))
            de, dn = self.east - g.east, self.north - g.north
            d = math.hypot(de, dn)
            theta = math.atan2(de, dn)
            alpha = math.atan2(d - radius, 0.5 * radius)  # pull towards the circle
            course = theta + (math.pi / 2 + alpha) * (1.0 if g.clockwise else -1.0)
        else:
            course = math.atan2(g.east - self.east, g.north - self.north)
        omega = G * math.tan(lim.bank_rad) / v
        err = wrap_pi(course - self.yaw)
        turn = max(-omega * h, min(omega * h, err))
        self.yaw = (self.yaw + turn) % TWO_PI
        self.yaw_rate = turn / h
        if g.kind == LAND:
            self.climb = -lim.sink_mps * 0.5
        else:
            # No climbing before flying speed (a takeoff run).
            up = lim.climb_mps if self.speed >= 0.6 * g.speed else 0.0
            self._vertical(h, g.alt, up, lim.sink_mps)
        self._move(h)
        if g.kind == LAND:
            self._touchdown()
        else:
            self.alt = max(self.alt, 0.0)

    def _multicopter_step(self, h: float, g: Guidance) -> None:
        lim = self.limits
        if g.kind == TAKEOFF:
            self.airborne = True
            self.speed = 0.0
            up = min(lim.climb_mps, g.takeoff_climb) if g.takeoff_climb > 0 else lim.climb_mps
            self._vertical(h, g.alt, up, lim.sink_mps)
            self._move(h)
            return
        self.airborne = True
        de, dn = g.east - self.east, g.north - self.north
        d = math.hypot(de, dn)
        if d > 0.05:
            want_yaw = math.atan2(de, dn)
            err = wrap_pi(want_yaw - self.yaw)
            turn = max(-lim.yaw_rate_mc * h, min(lim.yaw_rate_mc * h, err))
            self.yaw = (self.yaw + turn) % TWO_PI
            self.yaw_rate = turn / h
            # Brake so as to stop on the point; never overshoot in one sub-step.
            v_want = min(g.speed, math.sqrt(2.0 * lim.accel_mps2 * d), d / h)
            dv = v_want - self.speed
            self.speed = max(
                0.0, self.speed + max(-lim.accel_mps2 * h, min(lim.accel_mps2 * h, dv))
            )
            step = min(self.speed * h, d)
            self.east += de / d * step
            self.north += dn / d * step
        else:
            self.east, self.north = g.east, g.north
            self.speed = 0.0
            self.yaw_rate = 0.0
        if g.kind == LAND and d < 1.0:
            self.climb = -lim.sink_mps
            self.alt += self.climb * h
            self._touchdown()
        else:
            self._vertical(h, g.alt, lim.climb_mps, lim.sink_mps)
            self.alt = max(0.0, self.alt + self.climb * h)
