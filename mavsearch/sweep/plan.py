"""What a sweep runs: ``--vary KEY=V1,V2,...`` applied to the scenario, crossed with seeds.

A KEY is a dotted path into the scenario's TOML document (``planner.horizon``,
``sensor.pd``, ``time.steps``; ``vehicles.speed_mps`` sets the field in every
``[[vehicles]]`` entry, ``vehicles[1].speed_mps`` in one; ``planner={eta=0.4,horizon=4}`` sets
several fields of a table together, one point per inline table).  Three keys are
not fields of the file (docs/sweeps.md):

- ``radio.range_m``: a constant communication distance R (replaces the R(t)
  schedule, as ``simulate --range-m`` does);
- ``planner.policy``: the decision policy (``simulate --policy``);
- ``vehicles.count`` (any list of tables: ``targets.count``, ``faults.count``):
  keep the first N entries the file lists.

Every variant is parsed by the scenario schema (:mod:`mavsearch.scenario`)
when the plan is built, so a bad key or value is a :class:`UsageError`
before anything runs.  Values are TOML values (``0.5``, ``inf``, ``true``,
``[0.0, 1.0, 0.0]``); a bare word that is no TOML value is a string.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mavsearch.errors import UsageError
from mavsearch.scenario import (
    Scenario,
    ScenarioError,
    find_scenario,
    load_document,
    parse_scenario,
)
from mavsearch.simulate import POLICIES

__all__ = ["CHECKPOINTS", "PLAN_FORMAT", "Plan", "Point", "Run", "Vary", "build_plan",
           "parse_vary"]

PLAN_FORMAT = 1
CHECKPOINTS = 20  # coverage columns per run, evenly spread over the longest mission
POLICY_KEY = "planner.policy"
RANGE_KEY = "radio.range_m"
_PART = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


@dataclass(frozen=True)
class Vary:
    """One ``--vary``: the key and its values, as typed (labels) and as TOML values."""

    key: str
    labels: tuple[str, ...]
    values: tuple[Any, ...]


@dataclass(frozen=True)
class Point:
    """One combination of varied values: the scenario and policy its runs use."""

    labels: tuple[str, ...]  # one per Vary, in --vary order
    scenario: Scenario
    policy: str


@dataclass(frozen=True)
class Run:
    index: int  # position in the plan; runs.csv's ``run`` column
    point: int
    seed: int


@dataclass(frozen=True)
class Plan:
    source: str
    document_sha256: str
    varies: tuple[Vary, ...]
    points: tuple[Point, ...]
    seeds: int
    policy: str | None  # --policy, None when not given
    steps: int | None  # --steps, None when not given
    checkpoints: tuple[int, ...]  # decision steps k whose coverage each row records

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(v.key for v in self.varies)

    @property
    def runs(self) -> list[Run]:
        """Seed-major order: a sweep stopped half-way has every point at the first seeds."""
        n = len(self.points)
        return [Run(s * n + p, p, s) for s in range(self.seeds) for p in range(n)]

    def identity(self) -> dict[str, Any]:
        """What makes two sweeps the same (sweep.json; ``--resume`` compares it)."""
        return {
            "format": PLAN_FORMAT,
            "scenario": self.source,
            "scenario_sha256": self.document_sha256,
            "vary": [[v.key, list(v.labels)] for v in self.varies],
            "seeds": self.seeds,
            "policy": self.policy,
            "steps": self.steps,
            "runs": len(self.points) * self.seeds,
        }


def split_values(text: str) -> list[str]:
    """Split ``V1,V2,...`` at commas outside brackets and quotes (``[0,1,0],[1,0,0]``)."""
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def _toml_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string (a policy name, say)


def parse_vary(text: str) -> Vary:
    """``KEY=V1,V2,...`` -> :class:`Vary`; the key is checked against the schema later."""
    key, sep, rest = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise UsageError(f"--vary {text!r}: expected KEY=V1,V2,...")
    parts = key.split(".")
    if not all(_PART.match(p) for p in parts):
        raise UsageError(f"--vary {key}: not a dotted key (like planner.horizon or "
                         f"vehicles[0].speed_mps)")
    labels = split_values(rest)
    if any(not v for v in labels):
        raise UsageError(f"--vary {key}: empty value in {rest!r}")
    seen = set()
    for v in labels:
        if v in seen:
            raise UsageError(f"--vary {key}: value {v} given twice")
        seen.add(v)
    return Vary(key, tuple(labels), tuple(_toml_value(v) for v in labels))


def _set(node: Any, parts: list[str], value: Any, where: str) -> None:
    """Set ``value`` at the dotted ``parts`` below ``node`` (a TOML table), in place."""
    name, index = _PART.match(parts[0]).groups()  # type: ignore[union-attr]
    here = f"{where}.{name}" if where else name
    if not isinstance(node, dict):
        raise UsageError(f"{where} is not a table")
    if len(parts) == 1 and index is None:
        if isinstance(value, dict) and isinstance(node.get(name), dict):
            node[name] = {**node[name], **value}  # an inline table sets several fields at once
        else:
            node[name] = value
        return
    child = node.get(name)
    if child is None and index is None:
        child = node[name] = {}  # an optional table the file leaves out ([sensor], say)
    if isinstance(child, list):
        if index is not None:
            if int(index) >= len(child):
                raise UsageError(f"{here} has {len(child)} entries, no [{index}]")
            if len(parts) == 1:
                child[int(index)] = value
            else:
                _set(child[int(index)], parts[1:], value, f"{here}[{index}]")
            return
        if parts[1] == "count" and len(parts) == 2:
            _count(node, name, child, value, here)
            return
        for i, item in enumerate(child):  # every entry of a list of tables
            _set(item, parts[1:], value, f"{here}[{i}]")
        return
    if index is not None:
        raise UsageError(f"{here} is not a list")
    _set(child, parts[1:], value, here)


def _count(node: dict[str, Any], name: str, items: list[Any], value: Any, here: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise UsageError(f"{here}.count must be a whole number >= 0, got {value!r}")
    if value > len(items):
        raise UsageError(f"{here}.count = {value}, but the scenario lists {len(items)} "
                         f"(add entries to the file to sweep beyond that)")
    node[name] = items[:value]


def apply(document: dict[str, Any], key: str, value: Any) -> None:
    """Apply one varied value to a (copied) TOML document."""
    if key == RANGE_KEY:
        radio = document.setdefault("radio", {})
        if not isinstance(radio, dict):
            raise UsageError("radio is not a table")
        radio["schedule"] = [{"t_s": 0.0, "range_m": value}]
        return
    _set(document, key.split("."), value, "")


def _checkpoints(longest: int) -> tuple[int, ...]:
    every = max(1, longest // CHECKPOINTS)
    ks = list(range(every - 1, longest, every))
    if ks[-1] != longest - 1:
        ks.append(longest - 1)
    return tuple(ks)


def build_plan(
    scenario_path: str | Path,
    varies: list[Vary],
    seeds: int,
    policy: str | None = None,
    steps: int | None = None,
) -> Plan:
    """Every point of the cross product, each parsed by the schema; raises UsageError or
    ScenarioError (both exit 2) naming the key and value that are wrong."""
    source = str(find_scenario(scenario_path))  # a path, or a bundled scenario's name
    document = load_document(scenario_path)
    parse_scenario(document, source)  # the file itself is valid, before any --vary
    keys = [v.key for v in varies]
    for i, key in enumerate(keys):
        if key in keys[:i]:
            raise UsageError(f"--vary {key} given twice")
    if policy is not None and POLICY_KEY in keys:
        raise UsageError(f"--policy and --vary {POLICY_KEY} both set the policy")
    if steps is not None and "time.steps" in keys:
        raise UsageError("--steps and --vary time.steps both set the mission length")
    if policy is not None and policy not in POLICIES:
        raise UsageError(f"--policy: must be one of {', '.join(POLICIES)}, got {policy!r}")

    points = []
    for combo in itertools.product(*(range(len(v.values)) for v in varies)):
        doc = copy.deepcopy(document)
        if steps is not None:
            doc.setdefault("time", {})["steps"] = steps
        run_policy = policy or "horizon"
        for vary, i in zip(varies, combo, strict=True):
            value, label = vary.values[i], vary.labels[i]
            if vary.key == POLICY_KEY:
                if value not in POLICIES:
                    raise UsageError(f"--vary {POLICY_KEY}={label}: must be one of "
                                     f"{', '.join(POLICIES)}")
                run_policy = value
                continue
            try:
                apply(doc, vary.key, value)
            except UsageError as exc:
                raise UsageError(f"--vary {vary.key}={label}: {exc}") from None
        try:
            scenario = parse_scenario(doc, source)
        except ScenarioError as exc:
            where = ", ".join(f"{v.key}={v.labels[i]}" for v, i in zip(varies, combo, strict=True))
            raise UsageError(f"--vary {where}: {exc}") from None
        points.append(Point(tuple(v.labels[i] for v, i in zip(varies, combo, strict=True)),
                            scenario, run_policy))

    digest = hashlib.sha256(json.dumps(document, sort_keys=True, default=str).encode())
    return Plan(
        source=source,
        document_sha256=digest.hexdigest(),
        varies=tuple(varies),
        points=tuple(points),
        seeds=seeds,
        policy=policy,
        steps=steps,
        checkpoints=_checkpoints(max(p.scenario.steps for p in points)),
    )

