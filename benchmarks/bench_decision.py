"""Planner decision time per UAV for q = 3..6, exhaustive vs differential evolution.

Not a test: prints a rich table (``--markdown`` also prints the rows for
docs/performance.md, section "Planner decisions").

The decision problems are real ones: the paper §5.2 scenario (40 x 30 cells,
4 UAVs) is flown with the horizon planner for ``--warmup`` steps, then at
each of ``--samples`` later steps every UAV's problem is solved by both
solvers.  "DE optimal" counts how often DE's sequence scores the exhaustive
optimum under the exhaustive (full candidate set) normalisation.

    python benchmarks/bench_decision.py [--samples 40] [--qs 3,4,5,6] [--markdown]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from rich.console import Console

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tables import markdown, rich_table  # noqa: E402  (benchmarks/tables.py)

from mavsearch.core.agent import Agent  # noqa: E402
from mavsearch.core.comm import comm_matrix  # noqa: E402
from mavsearch.core.objective import HorizonProblem  # noqa: E402
from mavsearch.core.solvers import differential_evolution, exhaustive, sequence_table  # noqa: E402
from mavsearch.scenario import Scenario, load_scenario  # noqa: E402


def problems(sc: Scenario, warmup: int, samples: int) -> list[tuple[Agent, HorizonProblem]]:
    """Fly the horizon planner; collect (agent, problem) at ``samples`` steps after warm-up."""
    agents = [Agent(i, sc, "horizon", 0) for i in range(len(sc.vehicles))]
    out: list[tuple[Agent, HorizonProblem]] = []
    rng = np.random.default_rng(0)
    for k in range(warmup + samples):
        cells = np.array([[a.state.x, a.state.y] for a in agents])
        for a in agents:
            # A scripted sensor: mostly misses, a few detections, so the maps vary.
            a.observe(k, cells[a.index:a.index + 1], rng.random(1) < 0.05)
        link = comm_matrix(cells, sc.range_at(k * sc.step_s), sc.area.cell_m)
        snaps = [a.share() for a in agents]
        for i, a in enumerate(agents):
            for j in np.flatnonzero(link[i]):
                a.fuse(snaps[j])
        ds = []
        for i, a in enumerate(agents):
            if k >= warmup:
                nb = cells[link[i]]
                pl = sc.planner
                out.append((a, HorizonProblem(
                    state=a.state, p=a.p_map(k), psi=a.psi_map(), eta=pl.eta, offsets=a.offsets,
                    cell_m=sc.area.cell_m,
                    weights=pl.interactive_weights if len(nb) else pl.autonomous_weights,
                    neighbours=nb, reach=a._reach(k, nb), min_safe_m=pl.min_safe_distance_m,
                    viable=a.viable)))
            ds.append(a.decide(k, cells[link[i]]))
        for a, d in zip(agents, ds, strict=True):
            a.advance(d)
    return out


def timed(fn, reps: int) -> tuple[float, object]:
    t0 = time.perf_counter()
    for _ in range(reps):
        res = fn()
    return (time.perf_counter() - t0) / reps, res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "missions" / "paper-5.2-moving-targets.toml"))
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--samples", type=int, default=40, help="steps sampled (x 4 UAVs)")
    ap.add_argument("--qs", default="3,4,5,6")
    ap.add_argument("--reps", type=int, default=5, help="repetitions per timing")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    probs = problems(sc, args.warmup, args.samples)
    qs = [int(q) for q in args.qs.split(",")]

    # The whole Agent.decide (prediction from the priors, maps, solver) at the scenario's q.
    agents_dt = []
    for a, pr in probs[: min(len(probs), 40)]:
        nb = pr.neighbours
        a.priors._cache.clear()  # include the prior prediction in the timing
        dt, _ = timed(lambda a=a, nb=nb: a.decide(a.step, nb), 1)
        agents_dt.append(dt)

    rows = []
    for q in qs:
        n_seq = len(sequence_table(1, q))
        t_ex, t_de, hits, de_evals = [], [], 0, []
        for i, (_, pr) in enumerate(probs):
            dt, _ = timed(lambda pr=pr, q=q: exhaustive(pr, 1, q), args.reps)
            t_ex.append(dt)
            table = sequence_table(1, q)
            scores = pr.scores(pr.evaluate(table))
            best = scores.max()
            dt, de = timed(lambda pr=pr, q=q, i=i: differential_evolution(
                pr, 1, q, np.random.default_rng(i)), 1)
            t_de.append(dt)
            de_evals.append(de.evaluated)
            row = np.flatnonzero((table == np.array(de.sequence)).all(axis=1))[0]
            hits += bool(scores[row] >= best - 1e-9) or (not np.isfinite(best) and de.fallback)
        rows.append((q, n_seq, statistics.mean(t_ex) * 1e3, statistics.mean(t_de) * 1e3,
                     statistics.mean(de_evals), hits, len(probs)))

    machine = f"{platform.processor() or platform.machine()}, {platform.python_version()}"
    columns = ("q", "sequences", "exhaustive ms", "DE ms", "DE evaluations", "DE optimal")
    cells = [(str(q), str(n), f"{ex:.3f}", f"{de:.2f}", f"{ev:.0f}",
              f"{h}/{tot} ({100 * h / tot:.0f}%)") for q, n, ex, de, ev, h, tot in rows]
    console = Console()
    console.print(rich_table(f"Decision time per UAV, {sc.name} ({sc.area.width}x"
                             f"{sc.area.height}, {len(sc.vehicles)} UAVs, {len(probs)} problems)"
                             f" — {machine}", columns, cells))
    console.print(f"Agent.decide at q = {sc.planner.horizon} (prior prediction + maps + "
                  f"exhaustive): {statistics.mean(agents_dt) * 1e3:.3f} ms per UAV")
    if args.markdown:
        print(markdown(columns, cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
