"""How the headless step's cost grows: UAVs, cells and horizon q; the 64-UAV run; §5.2.

Not a test: prints rich tables (``--markdown`` also the rows for docs/performance.md,
section "At scale") and with ``--plot FILE`` draws the growth curves.

    nice -n 19 python benchmarks/bench_scale.py [--headline] [--sweeps] [--ref DIR]
        [--steps 100] [--plot docs/img/scaling.png] [--algorithm paper] [--markdown]

The scaled mission is the paper §5.2 one (``missions/paper-5.2-moving-targets.toml``:
its planner, sensor, 1 km cells, 10 s steps, R = 3 km, its twelve targets with their
starts stretched to the new area) on W x H cells with N UAVs on a regular lattice,
headings turning 45° from one to the next.  Everything else is the shipped default.

Each measurement runs in a fresh process (so its peak resident memory is its own) and
reports wall and CPU seconds; on a shared machine the CPU time is the figure to
compare.  The planner's compiled kernels (``mavsearch.core.kernels``, with numba
installed) are loaded before the run starts and their one-off cost per process
(numba's import and its cached machine code) is reported apart, "kernel load CPU s";
``MAVSEARCH_NUMBA=0`` measures the numpy paths.  ``--ref DIR`` also runs every
measurement with the source tree DIR (for example a worktree of an older commit),
interleaved with this tree's, so before and after are measured side by side under the
same load.

Terms: time inside the planner's and the driver's parts (exclusive of what they call
that is itself a term), by wrapping them with a timer:

    prior     PriorModel.existence (the prior prediction, once per step and time)
    maps      Agent._horizon_maps without the prior (p and psi where the horizon looks)
    solver    the horizon solver (evaluate, normalise, pick) without the frontier
    frontier  the 'unsearched' tie-break's distances (Agent._frontier_at)
    update    Agent.observe (Bayesian update, Eq. 22-23)
    share     Agent.share and Agent.fuse (Eq. 25)
    sensor    World.observe / observe_all (the world's sensor)
    driver    the rest of simulate (state bookkeeping, coverage, separation)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
TERMS = ("prior", "maps", "solver", "frontier", "update", "share", "sensor", "driver")


def scaled_scenario(n_uavs: int, width: int, height: int, steps: int,
                    horizon: int | None = None) -> Any:
    """The §5.2 mission on ``width`` x ``height`` cells with ``n_uavs`` UAVs (see above)."""
    from mavsearch.scenario import parse_scenario

    path = ROOT / "missions" / "paper-5.2-moving-targets.toml"
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    data["area"].update(width=width, height=height)
    data["time"]["steps"] = steps
    if horizon is not None:
        data["planner"]["horizon"] = horizon
    for t in data["targets"]:
        t["start"] = [t["start"][0] * width / 40, t["start"][1] * height / 30]
    side = math.ceil(math.sqrt(n_uavs))
    rows = math.ceil(n_uavs / side)
    v0 = data["vehicles"][0]
    data["vehicles"] = [
        dict(v0, start=[int((i % side + 0.5) * width / side),
                        int((i // side + 0.5) * height / rows)],
             heading_deg=45 * (i % 8))
        for i in range(n_uavs)]
    return parse_scenario(data, source=f"scaled {n_uavs} UAVs {width}x{height}")


# ------------------------------------------------------------------ one measurement


class _Terms:
    """Exclusive wall time per term: a stack of open timers, nested time is subtracted."""

    def __init__(self) -> None:
        import time

        self.clock = time.perf_counter
        self.total = dict.fromkeys(TERMS, 0.0)
        self.stack: list[list[Any]] = []

    def wrap(self, owner: Any, name: str, term: str) -> None:
        fn = getattr(owner, name)
        terms = self

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = terms.clock()
            terms.stack.append([term, 0.0])
            try:
                return fn(*args, **kwargs)
            finally:
                _, inner = terms.stack.pop()
                dt = terms.clock() - t0
                terms.total[term] += dt - inner
                if terms.stack:
                    terms.stack[-1][1] += dt

        setattr(owner, name, timed)


def _instrument() -> _Terms:
    import importlib

    from mavsearch.core import agent, priors, solvers

    try:  # the world model's home moved from the emulator to mavsearch
        world = importlib.import_module("mavsearch.world")
    except ImportError:
        world = importlib.import_module("sim_autopilot.world")

    terms = _Terms()
    terms.wrap(priors.PriorModel, "existence", "prior")
    for name in ("_horizon_maps", "p_map", "psi_map"):
        if hasattr(agent.Agent, name):
            terms.wrap(agent.Agent, name, "maps")
    for name in ("_frontier_at", "_frontier"):
        if hasattr(agent.Agent, name):
            terms.wrap(agent.Agent, name, "frontier")
    for name in ("exhaustive", "differential_evolution"):
        terms.wrap(solvers, name, "solver")
    terms.wrap(agent.Agent, "observe", "update")
    terms.wrap(agent.Agent, "share", "share")
    terms.wrap(agent.Agent, "fuse", "share")
    for name in ("observe", "observe_all"):  # one UAV at a time / every UAV of a step
        if hasattr(world.World, name):
            terms.wrap(world.World, name, "sensor")
    return terms


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    """One run in this process: {"wall_s", "cpu_s", "rss_mb", "terms", ...}."""
    import dataclasses
    import resource
    import time

    from mavsearch.scenario import load_scenario
    from mavsearch.simulate import simulate

    if spec["kind"] == "mission":
        sc = load_scenario(spec["mission"])
    elif spec["kind"] == "mission-steps":
        sc = dataclasses.replace(load_scenario(spec["mission"]), steps=spec["steps"])
    else:
        sc = scaled_scenario(spec["n"], spec["w"], spec["h"], spec["steps"], spec.get("q"))
    if spec.get("algorithm"):  # the planner's search choices of that [planner] algorithm
        sc = dataclasses.replace(sc, planner=sc.planner.with_algorithm(spec["algorithm"]))
    terms = _instrument() if spec.get("terms") else None
    # The compiled kernels' one-off cost per process (numba's import, its cached code),
    # measured apart from the run; code without them has nothing to load.
    try:
        from mavsearch.core import kernels
    except ImportError:
        kernels = None  # type: ignore[assignment]
    load_s = kernels.warm() if kernels is not None and hasattr(kernels, "warm") else 0.0
    if load_s:  # and the world sensor's compiled draws, which simulate uses with them
        c0 = time.process_time()
        try:
            import numpy as np

            from mavsearch.world import _compiled as world_kernels
            world_kernels.uniforms(np.zeros((1, 4), dtype=np.uint32), np.empty((1, 1)))
        except ImportError:
            pass  # older code: no compiled draws
        load_s += time.process_time() - c0
    if load_s:  # and the overloads the run's own arrays need (the planner's first decisions)
        c0 = time.process_time()
        try:
            from mavsearch.swarm.engine import make_agents, warm_decisions
            warm_decisions(make_agents(sc, "horizon", spec.get("seed", 0)))
        except ImportError:
            pass  # older code: kernels.warm alone
        load_s += time.process_time() - c0
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    c0, w0 = time.process_time(), time.perf_counter()
    r = simulate(sc, spec.get("seed", 0))
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    out = {"wall_s": wall, "cpu_s": cpu, "steps": r.steps, "n": r.n_uavs,
           "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
           "rss0_mb": rss0, "mission_s": r.steps * sc.step_s,
           "coverage": float(r.coverage_curve[-1]), "captures": len(r.captures),
           "exchanges": r.total_exchanges, "kernels_load_s": load_s,
           "code": str(Path(sys.modules[simulate.__module__].__file__ or "").parents[1])}
    if terms is not None:
        t = dict(terms.total)
        t["driver"] = max(wall - sum(t.values()), 0.0)
        out["terms"] = t
    return out


def run(spec: dict[str, Any], tree: Path, instructions: bool = False) -> dict[str, Any]:
    """``measure(spec)`` in a fresh process importing the code of source tree ``tree``.

    ``instructions``: under valgrind's callgrind, which counts the instructions the
    whole process executed ("ir", imports included): a figure the machine's load
    does not change, where wall and even CPU time (a loaded VM's stolen time counts
    as the guest's) do.
    """
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--one", json.dumps(spec)]
    if instructions:
        cmd = ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", *cmd]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"measurement {spec} in {tree} failed:\n{done.stderr}")
    out = json.loads(done.stdout.strip().splitlines()[-1])
    if instructions:
        found = re.search(r"Collected\s*:\s*(\d+)", done.stderr)
        out["ir"] = int(found.group(1)) if found else None
    return out


def instructions(args: argparse.Namespace, trees: list[tuple[str, Path]], out: Any) -> None:
    """Instruction counts of short runs, each tree, minus a one-step run (start-up)."""
    from tables import markdown, rich_table

    specs = [("§5.2, 4 UAVs", {"kind": "mission", "mission": "paper-5.2-moving-targets"}),
             ("64 UAVs, 256 x 256", {"kind": "scaled", "n": 64, "w": 256, "h": 256})]
    if args.ir_paper_only:
        specs = specs[:1]
    rows = []
    for label, spec in specs:
        base: dict[str, float] = {}
        for name, tree in trees:
            counts = []
            for steps in (1, 1 + args.ir_steps):
                one = dict(spec, steps=steps)
                if spec["kind"] == "mission":
                    one = dict(spec, kind="mission-steps", steps=steps)
                out.print(f"[dim]instructions: {label}, {steps} steps ({name})[/dim]")
                counts.append(run(one, tree, instructions=True)["ir"])
            per_step = (counts[1] - counts[0]) / args.ir_steps
            base[name] = per_step
            rows.append((label, name, f"{counts[0] / 1e9:.2f}", f"{counts[1] / 1e9:.2f}",
                         f"{per_step / 1e6:.1f}",
                         f"{base[trees[-1][0]] / per_step:.2f}" if name != trees[-1][0]
                         else "1.00"))
    cols = ("run", "code", "G instr., 1 step", f"G instr., {1 + args.ir_steps} steps",
            "M instr. / step", "ref / this")
    out.print(rich_table("Instructions executed (callgrind)", cols, rows, left=2))
    if args.markdown:
        print(markdown(cols, rows, left=2))


# ------------------------------------------------------------------ tables


def _fit(xs: list[float], ys: list[float]) -> float:
    """Least-squares slope of log y against log x: the exponent b of y ~ x^b."""
    import numpy as np

    return float(np.polyfit(np.log(xs), np.log(ys), 1)[0])


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.1f} / {five:.1f} / {fifteen:.1f}"


def headline(args: argparse.Namespace, trees: list[tuple[str, Path]], out: Any) -> None:
    from tables import markdown, rich_table

    big = {"kind": "scaled", "n": 64, "w": 256, "h": 256, "steps": 600}
    paper = {"kind": "mission", "mission": "paper-5.2-moving-targets"}
    if args.algorithm:
        big, paper = dict(big, algorithm=args.algorithm), dict(paper, algorithm=args.algorithm)
    first = dict(big, steps=args.ref_steps)
    # The whole 64-UAV run with this tree; the older code side by side on its first
    # --ref-steps steps (the whole run took it minutes on a loaded machine).
    runs = [("64 UAVs, 256 x 256, 600 steps", big, trees[:1]),
            (f"64 UAVs, 256 x 256, {args.ref_steps} steps", first, trees),
            ("§5.2, 4 UAVs, 600 steps", paper, trees)]
    if len(trees) == 1:
        runs.pop(1)
    if args.paper_only:
        runs = runs[-1:]
    if args.algorithm:
        runs = [(f"{label}, {args.algorithm}", spec, these) for label, spec, these in runs]
    rows = []
    for label, spec, these in runs:
        for rep in range(args.repeat):
            for name, tree in these:
                out.print(f"[dim]{label} ({name}, run {rep + 1}), load {_load()}[/dim]")
                r = run(spec, tree)
                rows.append((label, name, f"{r['wall_s']:.2f}", f"{r['cpu_s']:.2f}",
                             f"{r['mission_s'] / r['wall_s']:,.0f}",
                             f"{r['mission_s'] / r['cpu_s']:,.0f}",
                             f"{r['rss_mb']:.0f}", f"{r['rss_mb'] - r['rss0_mb']:.0f}",
                             f"{r['coverage']:.3f}", str(r["captures"]), str(r["exchanges"]),
                             f"{r.get('kernels_load_s', 0.0):.2f}"))
    cols = ("run", "code", "wall s", "CPU s", "x mission (wall)", "x mission (CPU)",
            "peak RSS MB", "run's own MB", "coverage", "captured", "exchanges",
            "kernel load CPU s")
    out.print(rich_table("Whole runs (seed 0)", cols, rows, left=2))
    if args.markdown:
        print(markdown(cols, rows, left=2))


def sweeps(args: argparse.Namespace, trees: list[tuple[str, Path]], out: Any) -> None:
    from tables import markdown, rich_table

    steps = args.steps
    axes = {
        "UAVs": [{"kind": "scaled", "n": n, "w": 256, "h": 256, "steps": steps}
                 for n in (4, 8, 16, 32, 64, 128, 256)],
        "cells": [{"kind": "scaled", "n": 16, "w": w, "h": h, "steps": steps}
                  for w, h in ((40, 30), (64, 64), (128, 128), (256, 256), (512, 512))],
        "q": [{"kind": "scaled", "n": 16, "w": 256, "h": 256, "steps": steps, "q": q}
              for q in (3, 4, 5, 6, 7)],
    }
    results: dict[str, list[tuple[float, dict[str, Any]]]] = {}
    cols = ("axis", "value", "code", "ms / step (CPU)", "ms / step (wall)", "µs / UAV-step",
            *TERMS, "dominant")
    rows = []
    for axis, specs in axes.items():
        for spec in specs:
            x = {"UAVs": spec["n"], "cells": spec["w"] * spec["h"], "q": spec.get("q", 3)}[axis]
            for name, tree in trees:
                out.print(f"[dim]{axis} = {x} ({name}), load {_load()}[/dim]")
                # The least CPU time of --repeat runs: load only ever adds to it.
                r = min((run(dict(spec, terms=True), tree) for _ in range(args.repeat)),
                        key=lambda r: r["cpu_s"])
                if name == trees[0][0]:
                    results.setdefault(axis, []).append((x, r))
                t = r["terms"]
                share = {k: v / max(sum(t.values()), 1e-12) for k, v in t.items()}
                rows.append((axis, _label(axis, spec), name,
                             f"{1000 * r['cpu_s'] / r['steps']:.2f}",
                             f"{1000 * r['wall_s'] / r['steps']:.2f}",
                             f"{1e6 * r['cpu_s'] / (r['steps'] * r['n']):.0f}",
                             *(f"{100 * share[k]:.0f}%" for k in TERMS),
                             max(share, key=share.__getitem__)))
    out.print(rich_table(f"Cost per step ({steps} steps per point, seed 0; terms: share of "
                         "the step's wall time)", cols, rows, left=3))
    fits = []
    for axis, pts in results.items():
        xs = [float(x) for x, _ in pts]
        ys = [r["cpu_s"] / r["steps"] for _, r in pts]
        if axis == "q":  # against the number of sequences, 3^q
            fits.append(("q (sequences 3^q)", f"{_fit([3.0 ** x for x in xs], ys):.2f}",
                         f"{math.exp(_fit_lin(xs, ys)):.2f}x per q"))
        else:
            fits.append((axis, f"{_fit(xs, ys):.2f}", ""))
    fit_cols = ("against", "exponent b (time ~ x^b)", "growth")
    out.print(rich_table(f"Fitted growth of CPU time per step ({trees[0][0]})", fit_cols, fits,
                         left=1))
    if args.markdown:
        print(markdown(cols, rows, left=3))
        print()
        print(markdown(fit_cols, fits, left=1))
    if args.plot:
        plot(results, Path(args.plot), steps)


def _fit_lin(xs: list[float], ys: list[float]) -> float:
    import numpy as np

    return float(np.polyfit(xs, np.log(ys), 1)[0])


def _label(axis: str, spec: dict[str, Any]) -> str:
    if axis == "cells":
        return f"{spec['w']} x {spec['h']}"
    return str(spec["n"] if axis == "UAVs" else spec.get("q", 3))


def plot(results: dict[str, list[tuple[float, dict[str, Any]]]], path: Path, steps: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    names = {"UAVs": "UAVs (256 x 256 cells, q = 3)", "cells": "cells (16 UAVs, q = 3)",
             "q": "horizon q (16 UAVs, 256 x 256 cells)"}
    for ax, (axis, pts) in zip(axes, results.items(), strict=True):
        xs = [x for x, _ in pts]
        total = [1000 * r["cpu_s"] / r["steps"] for _, r in pts]
        ax.plot(xs, total, "k-o", label="whole step (CPU)")
        for i, term in enumerate(TERMS):
            # Each term's share of the wall time, applied to the CPU time.
            ys = [1000 * r["cpu_s"] / r["steps"] * r["terms"][term]
                  / max(sum(r["terms"].values()), 1e-12) for _, r in pts]
            if max(ys) > 0.02 * max(total):
                ax.plot(xs, ys, "--", marker=".", color=f"C{i}", label=term)
        ax.set_xscale("linear" if axis == "q" else "log")
        ax.set_yscale("log")
        ax.set_xlabel(names[axis])
        ax.set_ylabel("ms per step")
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes:
        ax.legend(fontsize=7)
    fig.suptitle(f"Headless step cost, scaled §5.2 mission, {steps} steps per point")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--one", help=argparse.SUPPRESS)  # internal: one measurement, JSON
    ap.add_argument("--headline", action="store_true", help="the 64-UAV run and §5.2")
    ap.add_argument("--sweeps", action="store_true", help="UAVs, cells and q sweeps")
    ap.add_argument("--ref", type=Path, default=None,
                    help="another source tree to measure side by side (e.g. an older commit)")
    ap.add_argument("--steps", type=int, default=100, help="steps per sweep point")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs of each headline figure; sweeps keep the least CPU time")
    ap.add_argument("--ref-steps", type=int, default=100,
                    help="steps of the 64-UAV run measured side by side with --ref")
    ap.add_argument("--plot", default=None, help="PNG of the sweeps")
    ap.add_argument("--instructions", action="store_true",
                    help="instruction counts (valgrind) of short runs, per tree")
    ap.add_argument("--ir-steps", type=int, default=20, help="steps counted by --instructions")
    ap.add_argument("--ir-paper-only", action="store_true", help="--instructions on §5.2 only")
    ap.add_argument("--paper-only", action="store_true", help="--headline on §5.2 only")
    ap.add_argument("--algorithm", default=None,
                    help="the planner's [planner] algorithm for --headline (default: the "
                         "missions' own, the shipped 'improved')")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    if args.one:
        print(json.dumps(measure(json.loads(args.one))))
        return 0
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from rich.console import Console

    out = Console(width=None if sys.stdout.isatty() else 220)
    trees = [("this", ROOT)] + ([("ref", args.ref.resolve())] if args.ref else [])
    out.print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
              f"Python {platform.python_version()}; load average at start {_load()}")
    if args.instructions:
        instructions(args, trees, out)
    if args.headline or not (args.sweeps or args.instructions):
        headline(args, trees, out)
    if args.sweeps:
        sweeps(args, trees, out)
    out.print(f"load average at the end {_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
