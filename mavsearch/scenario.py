"""Scenario files: the one schema every part of the project reads.

A scenario (``missions/*.toml``, shipped as package data: a bare name such
as ``demo`` finds it, see :func:`find_scenario`) fixes a whole run: the area and its geographic
origin, the grid, the vehicles, the true targets with their prior class, the
sensor, the planner's weights and horizon, the radio range schedule R(t) and
the fault schedule.  This is a leaf module: the planner core, both drivers and
the emulator read scenarios through it, and it imports nothing of ours.

Conventions (see also ``docs/architecture.md``, "Conventions"):

- Cells are ``(x, y)`` with x east ``0..width-1`` and y north ``0..height-1``;
  cell ``(0, 0)`` has its south-west corner at ``area.origin``.
- Positions given in cells may be fractional (``[5.5, 0.5]`` is the centre of
  cell (5, 0)); integer starts of vehicles name a cell.
- Headings are degrees counter-clockwise from east, multiples of 45 for
  vehicles (heading index ``psi = deg / 45``: 0 = east, 2 = north, 4 = west).
- Distances are metres, times are seconds of vehicle time.

Every problem raises :class:`ScenarioError`, whose message names the file, the
field and what is wrong; the CLIs turn it into exit status 2.
"""

from __future__ import annotations

import importlib.resources
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

__all__ = [
    "MAX_STEPS",
    "PLANNER_ALGORITHMS",
    "Area",
    "Fault",
    "PlannerSpec",
    "RangeStep",
    "Scenario",
    "ScenarioError",
    "SensorSpec",
    "TargetSpec",
    "VehicleSpec",
    "bundled_scenarios",
    "find_scenario",
    "load_document",
    "load_scenario",
    "parse_scenario",
]

DIRECTIONS = ("both", "up", "down")  # up = vehicle -> ground, down = ground -> vehicle
WEIGHT_TOLERANCE = 1e-6
MAX_SIGMA_M = 1e7  # 10 000 km: wider than any search area
MAX_STEPS = 1_000_000  # decision steps of one run
MAX_CELLS_SIDE = 10_000


class ScenarioError(ValueError):
    """A scenario file that cannot be used: names the file, the field, the problem."""

    def __init__(self, source: str, field_name: str, problem: str) -> None:
        self.source = source
        self.field = field_name
        self.problem = problem
        super().__init__(f"{source}: {field_name}: {problem}")


@dataclass(frozen=True)
class Area:
    origin_lat: float
    origin_lon: float
    origin_alt_m: float
    cell_m: float
    width: int
    height: int


@dataclass(frozen=True)
class VehicleSpec:
    start: tuple[int, int]
    heading_deg: int
    max_turn_deg: int
    speed_mps: float
    altitude_m: float

    @property
    def heading(self) -> int:
        """Heading index psi in 0..7 (0 = east, counter-clockwise)."""
        return (self.heading_deg // 45) % 8

    @property
    def max_turn_steps(self) -> int:
        """Largest |u| per decision step, in 45-degree steps (paper Eq. 4)."""
        return self.max_turn_deg // 45


@dataclass(frozen=True)
class TargetSpec:
    """One true target and what the planner is told about it (its prior class).

    ``target_class`` 1: nothing known; 2: start known (Wiener spread); 3: start
    and speed known, heading unknown; 4: start, speed and heading known.
    ``heading_deg`` is the true heading; for class 3 it may be omitted and is
    then drawn from the run's seed.  ``sigma0_m`` is the prior's initial
    standard deviation, ``sigma_e_m`` its spread rate (variance grows by
    ``sigma_e_m**2`` per second, Eq. 18).  ``start`` is None only in
    :meth:`Scenario.planner_view` for class 1 (nobody knows where it starts).
    """

    target_class: int
    start: tuple[float, float] | None
    speed_mps: float
    heading_deg: float | None
    sigma0_m: float
    sigma_e_m: float


@dataclass(frozen=True)
class SensorSpec:
    pd: float
    pf: float
    footprint_radius: int  # cells; 0 = the cell the vehicle is in


@dataclass(frozen=True)
class PlannerSpec:
    """The planner section.  The last four fields are the search choices of
    ``docs/algorithm.md``; their defaults here are the paper's algorithm, and
    ``[planner] algorithm`` picks the set a scenario file starts from
    (:data:`PLANNER_ALGORITHMS`; explicit keys override it)."""

    horizon: int
    eta: float
    autonomous_weights: tuple[float, float, float]
    interactive_weights: tuple[float, float, float, float]
    min_safe_distance_m: float
    share_evidence: bool
    algorithm: str = "paper"
    # Smallest spans the min-max normalisation divides J1..J4 by (raw units).
    span_floors: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    j4_reach_m: float = math.inf     # J4 counts only neighbours this close
    tie_break: str = "order"         # see TIE_BREAKS
    target_map: str = "posterior"    # what J1/J3 sum, see TARGET_MAPS
    lookahead_weight: float = 0.0    # weight of the look-ahead value (0: none)
    lookahead_cells: float = 4.0     # its reach, the Gaussian's sigma in cells
    share_split: str = "voronoi"     # how UAVs split the area into shares, see SHARE_SPLITS

    def with_algorithm(self, algorithm: str) -> PlannerSpec:
        """This spec with every search choice of ``algorithm`` (weights etc. kept)."""
        if algorithm not in PLANNER_ALGORITHMS:
            raise ValueError(f"unknown planner algorithm {algorithm!r}")
        base = PLANNER_ALGORITHMS[algorithm]
        return replace(self, algorithm=algorithm, horizon=base["horizon"],
                       span_floors=tuple(base["span_floors"]), j4_reach_m=base["j4_reach_m"],
                       tie_break=base["tie_break"], target_map=base["target_map"],
                       lookahead_weight=base["lookahead_weight"],
                       lookahead_cells=base["lookahead_cells"],
                       share_split=base["share_split"])


@dataclass(frozen=True)
class RangeStep:
    t_s: float
    range_m: float


@dataclass(frozen=True)
class Fault:
    """A scheduled fault. ``vehicle`` is 1-based.

    vehicle_failure: at ``start_s`` the vehicle dies for good.
    link_*: from ``start_s`` to ``end_s`` (None = forever) on ``direction``;
    ``rate`` for loss/corruption, ``latency_ms``/``jitter_ms`` for latency.
    """

    kind: str
    vehicle: int
    start_s: float
    end_s: float | None = None
    direction: str = "both"
    rate: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0


@dataclass(frozen=True)
class FaultKind:
    """One kind of scheduled fault, all of it in one place (:data:`FAULT_KINDS`): the keys
    its ``[[faults]]`` table takes, those it must have, and for a link fault the link
    window it opens (keyword arguments of the emulator's ``sim_autopilot.links.Window``,
    from the fault); ``window`` None is a vehicle's death."""

    keys: tuple[str, ...]
    required: tuple[str, ...] = ()
    window: Callable[[Fault], dict[str, float | bool]] | None = None


_LINK_KEYS = ("kind", "vehicle", "start_s", "end_s", "direction")

# The registry of fault kinds: a new kind is one entry here.
FAULT_KINDS: dict[str, FaultKind] = {
    "vehicle_failure": FaultKind(("kind", "vehicle", "at_s")),
    "link_cut": FaultKind(_LINK_KEYS, window=lambda f: {"cut": True}),
    "link_loss": FaultKind((*_LINK_KEYS, "rate"), ("rate",), lambda f: {"loss": f.rate}),
    "link_latency": FaultKind((*_LINK_KEYS, "latency_ms", "jitter_ms"), window=lambda f: {
        "latency_s": f.latency_ms / 1000.0, "jitter_s": f.jitter_ms / 1000.0}),
    "link_corrupt": FaultKind((*_LINK_KEYS, "rate"), ("rate",), lambda f: {"corrupt": f.rate}),
}


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    source: str
    area: Area
    step_s: float
    steps: int
    planner: PlannerSpec
    sensor: SensorSpec
    vehicles: tuple[VehicleSpec, ...]
    targets: tuple[TargetSpec, ...]
    range_schedule: tuple[RangeStep, ...]
    faults: tuple[Fault, ...] = ()
    sweep_range_m: tuple[float, ...] = ()
    notes: str = ""

    @property
    def duration_s(self) -> float:
        return self.step_s * self.steps

    def range_at(self, t_s: float) -> float:
        """Effective communication distance R(t) in metres (paper §5.3)."""
        current = self.range_schedule[0].range_m
        for step in self.range_schedule:
            if step.t_s <= t_s + 1e-9:
                current = step.range_m
            else:
                break
        return current

    def failure_time(self, vehicle: int) -> float | None:
        """Vehicle time at which 1-based ``vehicle`` dies, or None."""
        times = [f.start_s for f in self.faults
                 if FAULT_KINDS[f.kind].window is None and f.vehicle == vehicle]
        return min(times) if times else None

    def planner_view(self) -> Scenario:
        """The scenario as the agents are told it: without what only the world knows.

        Gone are the failure schedule (``faults``: an agent learns of a failure
        only by hearing no more from the vehicle), everything of a class-1
        target but its class (nothing is known of it, the prior is uniform,
        Eq. 16: no start, no motion, no spread), a class-2 target's speed and
        heading (only its start and spread are, Eq. 17-18) and a class-3
        target's true heading (start and speed only, Eq. 19-20).  Everything
        the priors, the evidence decay and the objective read is kept as it
        is, so the agents decide exactly as before; tests/test_layering.py
        holds the drivers to building their agents from this view.
        """
        def told(t: TargetSpec) -> TargetSpec:
            if t.target_class == 1:
                return replace(t, start=None, speed_mps=0.0, heading_deg=None, sigma0_m=0.0,
                               sigma_e_m=0.0)
            if t.target_class == 2:
                return replace(t, speed_mps=0.0, heading_deg=None)
            if t.target_class == 3:
                return replace(t, heading_deg=None)
            return t

        return replace(self, targets=tuple(told(t) for t in self.targets), faults=())

    def with_range(self, range_m: float) -> Scenario:
        """The same scenario with a constant R (one point of a range sweep)."""
        return replace(self, range_schedule=(RangeStep(0.0, float(range_m)),))


# --------------------------------------------------------------------------
# Parsing


class _Reader:
    """Typed access to one TOML table that remembers its dotted path."""

    def __init__(self, source: str, path: str, table: Any) -> None:
        self.source = source
        self.path = path
        if not isinstance(table, Mapping):
            raise ScenarioError(source, path or "<top>", "must be a table")
        self.table: Mapping[str, Any] = table
        self.used: set[str] = set()

    def fail(self, key: str, problem: str) -> ScenarioError:
        return ScenarioError(self.source, self._name(key), problem)

    def _name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.table:
            if default is ...:
                raise self.fail(key, "is required but missing")
            return default
        return self.table[key]

    def number(
        self,
        key: str,
        default: Any = ...,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        allow_inf: bool = False,
    ) -> float:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"must be a number, got {value!r}")
        value = float(value)
        if math.isnan(value) or (math.isinf(value) and not (allow_inf and value > 0)):
            raise self.fail(key, f"must be finite, got {value!r}")
        if lo is not None and (value < lo or (lo_open and value == lo)):
            raise self.fail(key, f"must be {'>' if lo_open else '>='} {lo:g}, got {value:g}")
        if hi is not None and value > hi:
            raise self.fail(key, f"must be <= {hi:g}, got {value:g}")
        return value

    def integer(
        self, key: str, default: Any = ..., *, lo: int | None = None, hi: int | None = None
    ) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {value!r}")
        if lo is not None and value < lo:
            raise self.fail(key, f"must be >= {lo}, got {value}")
        if hi is not None and value > hi:
            raise self.fail(key, f"must be <= {hi}, got {value}")
        return value

    def string(
        self, key: str, default: Any = ..., *, choices: tuple[str, ...] | None = None
    ) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def boolean(self, key: str, default: Any = ...) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {value!r}")
        return value

    def numbers(
        self, key: str, length: int | None = None, default: Any = ..., *, allow_inf: bool = False
    ) -> tuple[float, ...]:
        value = self.raw(key, default)
        if not isinstance(value, list) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value
        ):
            raise self.fail(key, f"must be a list of numbers, got {value!r}")
        if length is not None and len(value) != length:
            raise self.fail(key, f"must have {length} values, got {len(value)}")
        out = tuple(float(v) for v in value)
        for i, v in enumerate(out):
            if math.isnan(v) or (math.isinf(v) and not (allow_inf and v > 0)):
                raise self.fail(f"{key}[{i}]", f"must be finite, got {v!r}")
        return out

    def sub(self, key: str, default: Any = ...) -> _Reader:
        return _Reader(self.source, self._name(key), self.raw(key, default))

    def items(self, key: str) -> list[_Reader]:
        value = self.raw(key, [])
        if not isinstance(value, list):
            raise self.fail(key, "must be a list of tables ([[...]])")
        return [
            _Reader(self.source, f"{self._name(key)}[{i}]", item) for i, item in enumerate(value)
        ]

    def done(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise self.fail(unknown[0], "unknown key")


BUNDLED = "mavsearch.missions"  # the top-level missions/ folder, mapped in pyproject.toml


def bundled_scenarios() -> dict[str, Path]:
    """The scenarios shipped with the package: name (file stem) -> file, sorted by name."""
    root = importlib.resources.files(BUNDLED)
    found = {Path(str(entry)).stem: Path(str(entry)) for entry in root.iterdir()
             if entry.name.endswith(".toml") and entry.is_file()}
    return dict(sorted(found.items()))


def find_scenario(name: str | Path) -> Path:
    """A scenario argument as a file: a path that exists is used as given; a bare
    name (``demo``, ``paper-5.2-moving-targets``, with or without ``.toml``)
    that is not a file here is the bundled scenario of that name.  Anything
    else is returned unchanged, for :func:`load_scenario` to report."""
    path = Path(name)
    if path.exists() or len(path.parts) != 1:
        return path
    return bundled_scenarios().get(path.name.removesuffix(".toml"), path)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file or bundled scenario name; raises :class:`ScenarioError`."""
    path = find_scenario(path)
    return parse_scenario(load_document(path), source=str(path))


def load_document(path: str | Path) -> dict[str, Any]:
    """A scenario file's (or bundled name's) TOML document, unvalidated: a sweep edits it
    before parsing."""
    path = find_scenario(path)
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        names = ", ".join(bundled_scenarios())
        hint = f" (nor a bundled scenario: {names})" if len(path.parts) == 1 else ""
        raise ScenarioError(source, "<file>", f"no such file{hint}") from None
    except OSError as exc:
        raise ScenarioError(source, "<file>", f"cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ScenarioError(source, "<file>", "is not UTF-8 text") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "<toml>", f"not valid TOML ({exc})") from None


def parse_scenario(data: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate an already-parsed TOML document."""
    top = _Reader(source, "", data)
    name = top.string("name")
    description = top.string("description", "")
    notes = top.string("notes", "")

    area = _area(top.sub("area"))
    time = top.sub("time")
    step_s = time.number("step_s", lo=0.0, lo_open=True, hi=86_400.0)
    steps = time.integer("steps", lo=1, hi=MAX_STEPS)
    time.done()

    planner = _planner(top.sub("planner", {}))
    sensor = _sensor(top.sub("sensor", {}))

    vehicle_tables = top.items("vehicles")
    if not vehicle_tables:
        raise top.fail("vehicles", "at least one [[vehicles]] entry is required")
    min_speed = math.sqrt(2.0) * area.cell_m / step_s
    vehicles = tuple(_vehicle(v, area, min_speed) for v in vehicle_tables)
    first_at: dict[tuple[int, int], int] = {}
    for i, v in enumerate(vehicles):
        j = first_at.setdefault(v.start, i)
        if j != i:  # they would take off into each other
            raise vehicle_tables[i].fail("start", f"is vehicles[{j}]'s start cell too")

    targets = tuple(_target(t, area) for t in top.items("targets"))

    radio = top.sub("radio", {"schedule": [{"t_s": 0.0, "range_m": math.inf}]})
    schedule = _schedule(radio)
    sweep = radio.numbers("sweep_range_m", default=[], allow_inf=True)  # inf: unlimited
    for i, r in enumerate(sweep):
        if r < 0:
            raise radio.fail(f"sweep_range_m[{i}]", f"must be >= 0, got {r:g}")
    radio.done()

    faults = tuple(_fault(f, len(vehicles)) for f in top.items("faults"))
    top.done()
    return Scenario(
        name=name,
        description=description,
        source=source,
        area=area,
        step_s=step_s,
        steps=steps,
        planner=planner,
        sensor=sensor,
        vehicles=vehicles,
        targets=targets,
        range_schedule=schedule,
        faults=faults,
        sweep_range_m=sweep,
        notes=notes,
    )


def _area(r: _Reader) -> Area:
    area = Area(
        origin_lat=r.number("origin_lat", lo=-85.0, hi=85.0),
        origin_lon=r.number("origin_lon", lo=-180.0, hi=180.0),
        origin_alt_m=r.number("origin_alt_m", 0.0, lo=-500.0, hi=9000.0),
        cell_m=r.number("cell_m", lo=1.0, hi=100_000.0),
        width=r.integer("width", lo=1, hi=MAX_CELLS_SIDE),
        height=r.integer("height", lo=1, hi=MAX_CELLS_SIDE),
    )
    r.done()
    return area


def _weights(r: _Reader, key: str, n: int, default: list[float]) -> tuple[float, ...]:
    w = r.numbers(key, n, default)
    if any(x < 0 or x > 1 for x in w):
        raise r.fail(key, f"each weight must be in [0, 1], got {list(w)}")
    # Paper Eq. 6 and 13: the weights sum to 1.
    if abs(sum(w) - 1.0) > WEIGHT_TOLERANCE:
        raise r.fail(key, f"weights must sum to 1 (paper Eq. 6/13), got {sum(w):g}")
    return w


# The planner choices each ``[planner] algorithm`` starts from (docs/algorithm.md):
# "paper" is the paper's algorithm with the documented fixes; "improved" is the
# shipped default, chosen by measurement (docs/results.md).
PLANNER_ALGORITHMS: dict[str, dict[str, Any]] = {
    "paper": {"horizon": 3, "span_floors": [0.0, 0.0, 0.0, 1.0], "j4_reach_m": math.inf,
              "tie_break": "order", "target_map": "posterior", "lookahead_weight": 0.0,
              "lookahead_cells": 4.0, "share_split": "voronoi"},
    "improved": {"horizon": 3, "span_floors": [0.25, 0.25, 0.05, 1.0], "j4_reach_m": 5000.0,
                 "tie_break": "unsearched", "target_map": "misses", "lookahead_weight": 0.5,
                 "lookahead_cells": 8.0, "share_split": "tiles"},
}
DEFAULT_ALGORITHM = "improved"
# order: the solver's table order (fewest turns); random: seeded, uniform among
# the best; unsearched: toward the nearest cell nobody is known to have seen,
# then seeded among what still ties.
TIE_BREAKS = ("order", "random", "unsearched")
# posterior: the paper's p (Eq. 15 with the Bayesian update); misses: the same
# with every look (this UAV's and those its neighbours shared) counted as a miss;
# undetected: the probability of a target nobody has detected yet, carried by
# hypotheses (mavsearch/core/undetected.py).
TARGET_MAPS = ("posterior", "misses", "undetected")
# How a UAV cuts its share of the area (the unsearched tie-break's and the
# look-ahead's): voronoi, the cells nearer to it than to the neighbours heard
# lately (all of them when nobody was heard); tiles, the same within its own tile
# and the heard neighbours' tiles of the split every UAV computes alike from the
# mission (mavsearch/core/tiles.py); tiles-solo, its own tile only while it
# heard nobody.
SHARE_SPLITS = ("voronoi", "tiles", "tiles-solo")


def _planner(r: _Reader) -> PlannerSpec:
    algorithm = r.string("algorithm", DEFAULT_ALGORITHM, choices=tuple(PLANNER_ALGORITHMS))
    base = PLANNER_ALGORITHMS[algorithm]
    floors = r.numbers("span_floors", 4, base["span_floors"])
    if any(f < 0 for f in floors):
        raise r.fail("span_floors", f"each floor must be >= 0, got {list(floors)}")
    spec = PlannerSpec(
        algorithm=algorithm,
        span_floors=floors,  # type: ignore[arg-type]
        j4_reach_m=r.number("j4_reach_m", base["j4_reach_m"], lo=0.0, lo_open=True,
                            allow_inf=True),
        tie_break=r.string("tie_break", base["tie_break"], choices=TIE_BREAKS),
        target_map=r.string("target_map", base["target_map"], choices=TARGET_MAPS),
        lookahead_weight=r.number("lookahead_weight", base["lookahead_weight"], lo=0.0),
        lookahead_cells=r.number("lookahead_cells", base["lookahead_cells"], lo=0.0,
                                 lo_open=True),
        share_split=r.string("share_split", base["share_split"], choices=SHARE_SPLITS),
        horizon=r.integer("horizon", base["horizon"], lo=1, hi=12),
        eta=r.number("eta", 0.5, lo=0.0, hi=1.0),
        autonomous_weights=_weights(r, "autonomous_weights", 3, [0.3, 0.3, 0.4]),  # type: ignore[arg-type]
        interactive_weights=_weights(r, "interactive_weights", 4, [0.2, 0.2, 0.2, 0.4]),  # type: ignore[arg-type]
        min_safe_distance_m=r.number("min_safe_distance_m", 0.0, lo=0.0),
        share_evidence=r.boolean("share_evidence", False),
    )
    r.done()
    return spec


def _sensor(r: _Reader) -> SensorSpec:
    pd = r.number("pd", 0.9, lo=0.0, hi=1.0)
    pf = r.number("pf", 0.05, lo=0.0, hi=1.0)
    if pf >= pd:
        raise r.fail(
            "pf", f"false-alarm probability {pf:g} must be below detection probability {pd:g}"
        )
    spec = SensorSpec(pd=pd, pf=pf, footprint_radius=r.integer("footprint_radius", 0, lo=0, hi=50))
    r.done()
    return spec


def _cell_pair(r: _Reader, key: str, area: Area, *, integer: bool) -> tuple[float, float]:
    raw = r.raw(key)
    if integer and (
        not isinstance(raw, list)
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in raw)
    ):
        raise r.fail(key, f"must be a cell [x, y] of two integers, got {raw!r}")
    x, y = r.numbers(key, 2)
    limit_x, limit_y = (area.width - 1, area.height - 1) if integer else (area.width, area.height)
    if not (0 <= x <= limit_x and 0 <= y <= limit_y):
        raise r.fail(
            key,
            f"{[x, y] if not integer else [int(x), int(y)]} lies outside the "
            f"{area.width}x{area.height} grid",
        )
    return x, y


def _vehicle(r: _Reader, area: Area, min_speed: float) -> VehicleSpec:
    x, y = _cell_pair(r, "start", area, integer=True)
    heading = r.integer("heading_deg", 0)
    if heading % 45:
        raise r.fail("heading_deg", f"must be a multiple of 45, got {heading}")
    turn = r.integer("max_turn_deg", 45, lo=45, hi=180)
    if turn % 45:
        raise r.fail("max_turn_deg", f"must be a multiple of 45, got {turn}")
    # One cell per decision step, diagonals included, must be flyable.
    speed = r.number("speed_mps", math.ceil(min_speed), lo=0.0, lo_open=True)
    if speed + 1e-9 < min_speed:
        raise r.fail(
            "speed_mps",
            f"{speed:g} m/s cannot fly a diagonal cell ({min_speed:.1f} m/s needed for "
            f"cell_m and step_s)",
        )
    spec = VehicleSpec(
        start=(int(x), int(y)),
        heading_deg=heading % 360,
        max_turn_deg=turn,
        speed_mps=speed,
        altitude_m=r.number("altitude_m", 100.0, lo=1.0, hi=10_000.0),
    )
    r.done()
    return spec


def _target(r: _Reader, area: Area) -> TargetSpec:
    cls = r.integer("class", lo=1, hi=4)
    start = _cell_pair(r, "start", area, integer=False)
    speed = r.number("speed_mps", 0.0, lo=0.0, hi=1000.0)
    heading = r.raw("heading_deg", None)
    if heading is not None:
        heading = r.number("heading_deg")
    if cls == 4 and heading is None:
        raise r.fail("heading_deg", "is required for a class-4 target (heading known)")
    if cls in (3, 4) and speed <= 0:
        raise r.fail("speed_mps", f"must be > 0 for a class-{cls} target (speed known)")
    spec = TargetSpec(
        target_class=cls,
        start=start,
        speed_mps=speed,
        heading_deg=heading,
        # Bounded so that the prior's variance stays a float over any mission.
        sigma0_m=r.number("sigma0_m", area.cell_m, lo=0.0, lo_open=True, hi=MAX_SIGMA_M),
        sigma_e_m=r.number("sigma_e_m", 0.0, lo=0.0, hi=MAX_SIGMA_M),
    )
    r.done()
    return spec


def _schedule(r: _Reader) -> tuple[RangeStep, ...]:
    steps = []
    for item in r.items("schedule"):
        t_s = item.number("t_s", lo=0.0)
        # range_m = inf (the default schedule) means no distance limit.
        steps.append(RangeStep(t_s, item.number("range_m", lo=0.0, allow_inf=True)))
        item.done()
    if not steps:
        raise r.fail("schedule", "needs at least one {t_s, range_m} entry")
    if steps[0].t_s != 0.0:
        raise r.fail("schedule[0].t_s", f"the first entry must start at 0, got {steps[0].t_s:g}")
    for i in range(1, len(steps)):
        if steps[i].t_s <= steps[i - 1].t_s:
            raise r.fail(f"schedule[{i}].t_s", "times must increase")
    return tuple(steps)


def _fault(r: _Reader, n_vehicles: int) -> Fault:
    kind = r.string("kind", choices=tuple(FAULT_KINDS))
    vehicle = r.integer("vehicle", lo=1)
    if vehicle > n_vehicles:
        raise r.fail("vehicle", f"names vehicle {vehicle} but the scenario has {n_vehicles}")
    spec = FAULT_KINDS[kind]
    allowed = spec.keys
    for key in r.table:
        if key not in allowed:
            raise r.fail(key, f"unknown key for a {kind} fault")
    num: Callable[..., float] = r.number
    if spec.window is None:
        fault = Fault(kind, vehicle, num("at_s", lo=0.0))
    else:
        start = num("start_s", 0.0, lo=0.0)
        end = r.raw("end_s", None)
        if end is not None:
            end = num("end_s", lo=0.0)
            if end <= start:
                raise r.fail("end_s", f"must be after start_s ({start:g}), got {end:g}")
        fault = Fault(
            kind,
            vehicle,
            start,
            end,
            direction=r.string("direction", "both", choices=DIRECTIONS),
            rate=num("rate", 0.0, lo=0.0, hi=1.0) if "rate" in allowed else 0.0,
            latency_ms=num("latency_ms", 0.0, lo=0.0, hi=60_000.0)
            if "latency_ms" in allowed
            else 0.0,
            jitter_ms=num("jitter_ms", 0.0, lo=0.0, hi=60_000.0) if "jitter_ms" in allowed else 0.0,
        )
        for key in spec.required:
            if key not in r.table:
                raise r.fail(key, f"is required for a {kind} fault")
    r.done()
    return fault
