"""Who may import whom (docs/architecture.md), checked on the source itself."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

from mavsearch.scenario import TargetSpec, load_scenario

REPO = Path(__file__).resolve().parents[1]
# Leaf modules import nothing of ours but other leaves; the world is a leaf package.
LEAF_MODULES = {"mavsearch.scenario", "mavsearch.geo", "mavsearch.protocol", "mavsearch.errors",
                "mavsearch.argtypes", "mavsearch.signing"}
LEAF_PACKAGES = {"mavsearch.world"}
STDLIB = set(sys.stdlib_module_names)
# What only the world knows; the planner core never names it (agents are built
# from Scenario.planner_view(), which holds none of it).
WORLD_ONLY_NAMES = {"faults", "failure_time", "vehicles_alive", "alive_at", "World",
                    "TargetTruth"}


def imports(path: Path) -> set[str]:
    """Every module a file imports, at any depth (lazy imports count too)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
    return found


def files(package: str) -> list[Path]:
    return sorted((REPO / package).rglob("*.py"))


def is_leaf(module: str) -> bool:
    return module in LEAF_MODULES or any(module == p or module.startswith(p + ".")
                                         for p in LEAF_PACKAGES)


@pytest.mark.parametrize("path", files("mavsearch/core"), ids=lambda p: p.name)
def test_planner_core_knows_no_mavlink_and_no_world(path: Path) -> None:
    for module in imports(path):
        top = module.split(".")[0]
        ok = (top in STDLIB or top in {"numpy", "scipy", "threadpoolctl", "__future__"}
              or (top in {"numba", "llvmlite"} and path.name == "_compiled.py")
              or module.startswith("mavsearch.core") or module == "mavsearch.scenario")
        assert ok, f"{path.relative_to(REPO)} imports {module}"


@pytest.mark.parametrize("path", files("mavsearch/core"), ids=lambda p: p.name)
def test_planner_core_reads_nothing_only_the_world_knows(path: Path) -> None:
    """No failure schedule, no world object: the names are not even spelt in the core."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    named = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    named |= {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    read = named & WORLD_ONLY_NAMES
    assert not read, f"{path.relative_to(REPO)} reads {sorted(read)}"


@pytest.mark.parametrize("path", files("mavsearch"), ids=lambda p: str(p.relative_to(REPO)))
def test_mavsearch_never_imports_the_emulator(path: Path) -> None:
    bad = {m for m in imports(path) if m.split(".")[0] == "sim_autopilot"}
    assert not bad, f"{path.relative_to(REPO)} imports {sorted(bad)}"


def module_file(module: str) -> Path | None:
    base = REPO / module.replace(".", "/")
    for p in (base.with_suffix(".py"), base / "__init__.py"):
        if p.is_file():
            return p
    return None


def reachable(path: Path) -> set[str]:
    """Every module of ours a file imports, directly or through other modules of ours
    (a package's __init__ counts for its submodules, as Python runs it)."""
    seen: set[str] = set()
    todo = [path]
    while todo:
        for m in imports(todo.pop()):
            parts = m.split(".")
            if parts[0] not in {"mavsearch", "sim_autopilot"}:
                continue
            for n in range(1, len(parts) + 1):
                name = ".".join(parts[:n])
                if name not in seen and (f := module_file(name)) is not None:
                    seen.add(name)
                    todo.append(f)
    return seen


@pytest.mark.parametrize("path", files("mavsearch/fly"), ids=lambda p: p.name)
def test_fly_imports_no_world_model(path: Path) -> None:
    """fly gets camera frames over MAVLink only; the truth is the emulator's (or attach's).
    Not directly, nor through simulate or anything else of ours."""
    bad = {m for m in reachable(path) if m.startswith("mavsearch.world")}
    assert not bad, f"{path.relative_to(REPO)} reaches {sorted(bad)}"


@pytest.mark.parametrize("path", files("mavsearch/swarm"), ids=lambda p: p.name)
def test_the_engine_knows_no_mavlink_no_world_and_no_driver(path: Path) -> None:
    for module in imports(path):
        top = module.split(".")[0]
        ok = (top in STDLIB or top in {"numpy", "__future__"}
              or module.startswith(("mavsearch.core", "mavsearch.swarm"))
              or module in {"mavsearch.scenario", "mavsearch.report.result"})
        assert ok, f"{path.relative_to(REPO)} imports {module}"


def test_agents_are_made_in_one_place() -> None:
    """Only the engine's make_agents builds agents, and it tells them the planner view."""
    makers = []
    for path in files("mavsearch"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "Agent":
                makers.append(str(path.relative_to(REPO)))
    assert makers == ["mavsearch/swarm/engine.py"], makers


@pytest.mark.parametrize("path", files("sim_autopilot"), ids=lambda p: p.name)
def test_emulator_uses_only_the_leaf_modules_of_mavsearch(path: Path) -> None:
    for module in imports(path):
        if module.split(".")[0] == "mavsearch":
            assert is_leaf(module), f"{path.relative_to(REPO)} imports {module}"


def _leaf_files() -> list[tuple[str, Path]]:
    out = [(m, REPO / (m.replace(".", "/") + ".py")) for m in sorted(LEAF_MODULES)]
    for p in sorted(LEAF_PACKAGES):
        out += [(p, f) for f in files(p.replace(".", "/"))]
    return out


@pytest.mark.parametrize(("leaf", "path"), _leaf_files(),
                         ids=lambda v: v if isinstance(v, str) else v.name)
def test_leaf_modules_import_nothing_of_ours(leaf: str, path: Path) -> None:
    ours = {m for m in imports(path) if m.split(".")[0] in {"mavsearch", "sim_autopilot"}}
    others = {m for m in ours if not (m == leaf or m.startswith(leaf + "."))}
    assert all(is_leaf(m) for m in others), f"{path.relative_to(REPO)} imports {sorted(others)}"


def test_the_planner_view_holds_none_of_the_truth() -> None:
    """What the agents are told (docs/algorithm.md, "Prior maps"): no failure schedule;
    of a class-1 target only its class (uniform prior, Eq. 16: no start, no motion); no
    class-2 motion, no class-3 heading; class 4's heading and class 3's speed are the
    prior's, and so are the starts and spreads of classes 2-4."""
    class_1 = 0
    for name in ("paper-5.2-moving-targets", "paper-5.4-member-failure",
                 "bench-hard-6uav-30targets"):
        sc = load_scenario(REPO / "missions" / f"{name}.toml")
        view = sc.planner_view()
        assert view.faults == () and all(view.failure_time(i + 1) is None
                                         for i in range(len(view.vehicles)))
        for told, true in zip(view.targets, sc.targets, strict=True):
            assert told.target_class == true.target_class
            if told.target_class == 1:
                class_1 += 1
                assert true.start is not None
                assert told == TargetSpec(1, None, 0.0, None, 0.0, 0.0)
            else:
                assert told.start == true.start and told.sigma0_m == true.sigma0_m
                assert told.sigma_e_m == true.sigma_e_m
            if told.target_class == 2:
                assert told.speed_mps == 0.0 and told.heading_deg is None
            if told.target_class == 3:
                assert told.heading_deg is None and told.speed_mps == true.speed_mps
            if told.target_class == 4:
                assert told == true
    assert class_1 > 0  # the missions above have class-1 targets to hide
    assert any(f.kind == "vehicle_failure" for f in
               load_scenario(REPO / "missions" / "paper-5.4-member-failure.toml").faults)
