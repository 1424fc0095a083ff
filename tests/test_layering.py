"""Who may import whom (docs/architecture.md), checked on the source itself."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LEAVES = {"mavsearch.scenario", "mavsearch.geo", "mavsearch.protocol", "mavsearch.errors",
          "mavsearch.argtypes", "mavsearch.signing"}
STDLIB = set(sys.stdlib_module_names)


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


@pytest.mark.parametrize("path", files("mavsearch/core"), ids=lambda p: p.name)
def test_planner_core_knows_no_mavlink_and_no_world(path: Path) -> None:
    for module in imports(path):
        top = module.split(".")[0]
        ok = (top in STDLIB or top in {"numpy", "scipy", "threadpoolctl", "__future__"}
              or module.startswith("mavsearch.core") or module == "mavsearch.scenario")
        assert ok, f"{path.relative_to(REPO)} imports {module}"


@pytest.mark.parametrize("path", files("sim_autopilot"), ids=lambda p: p.name)
def test_emulator_uses_only_the_leaf_modules_of_mavsearch(path: Path) -> None:
    for module in imports(path):
        if module.split(".")[0] == "mavsearch":
            assert module in LEAVES, f"{path.relative_to(REPO)} imports {module}"


@pytest.mark.parametrize("leaf", sorted(LEAVES))
def test_leaf_modules_import_nothing_of_ours(leaf: str) -> None:
    path = REPO / (leaf.replace(".", "/") + ".py")
    ours = {m for m in imports(path) if m.split(".")[0] in {"mavsearch", "sim_autopilot"}}
    assert ours <= LEAVES - {leaf}, f"{leaf} imports {sorted(ours)}"
