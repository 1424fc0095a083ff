"""Search quality over many seeds: the paper's §5.2-5.5 experiments and our harder missions.

Not a test: runs ``simulate`` for every (experiment, planner setting, policy,
seed) asked for, over at most ``--jobs`` processes, prints rich tables
(``--markdown``: the same rows for docs/results.md), and with ``--json`` /
``--plots`` keeps the per-run numbers and draws the figures of docs/results.md.

    nice python benchmarks/bench_search.py --experiments 5.2,5.5 --seeds 20 --jobs 1 \\
        --settings paper,improved [--set horizon=5 --set tie_break=random] \\
        [--json out.json] [--plots docs/img] [--markdown]
    python benchmarks/bench_search.py --load a.json b.json --plots docs/img --markdown

A setting is a ``[planner] algorithm`` (``paper`` or ``improved``, see
docs/algorithm.md); ``--set KEY=VALUE`` (TOML values) overrides one planner
key on top of every setting, which is how the ablations of docs/results.md
were run.  Metrics: coverage at steps 300 and 600 (or the last), k95 (the
first step with coverage >= 0.95; None when never), captures and their mean
step, the first-capture step per class, exchanges, fallbacks, the minimum
separation between UAVs in radio range and the close pair-steps out of range.
A table cell is the mean over the seeds ± the half-width of its 95 % Student's t
interval (0 for a setting that is deterministic in the seed).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tomllib
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import Progress

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tables import markdown, rich_table  # noqa: E402  (benchmarks/tables.py)

from mavsearch.scenario import Scenario, parse_scenario  # noqa: E402
from mavsearch.simulate import simulate  # noqa: E402
from mavsearch.sweep.collect import Stat  # noqa: E402

MISSIONS = ROOT / "missions"
BASELINES = ("lawnmower", "random", "greedy")
HARD = ("bench-hard-6uav-30targets.toml", "bench-hard-8uav-40targets.toml")


def scenario_for(mission: str, setting: str, overrides: dict[str, Any],
                 range_m: float | None = None, no_faults: bool = False,
                 weights: str | None = None) -> Scenario:
    """The mission file with ``[planner] algorithm = setting`` and ``overrides``."""
    path = MISSIONS / mission
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    planner = dict(data.get("planner", {}))
    planner.pop("horizon", None)  # the setting decides unless overridden
    planner["algorithm"] = setting
    planner.update(overrides)
    if weights == "search":      # Tables 3-4
        planner["autonomous_weights"] = [0.3, 0.3, 0.4]
        planner["interactive_weights"] = [0.2, 0.2, 0.2, 0.4]
    elif weights == "coverage":  # Tables 5-6
        planner["autonomous_weights"] = [0.0, 1.0, 0.0]
        planner["interactive_weights"] = [0.0, 0.5, 0.0, 0.5]
    data["planner"] = planner
    if no_faults:
        data.pop("faults", None)
    sc = parse_scenario(data, source=str(path))
    return sc if range_m is None else sc.with_range(range_m)


def run_one(job: dict[str, Any]) -> dict[str, Any]:
    sc = scenario_for(job["mission"], job["setting"], job["overrides"], job.get("range_m"),
                      job.get("no_faults", False), job.get("weights"))
    r = simulate(sc, job["seed"], job["policy"], steps=job.get("steps"))
    cov = r.coverage_curve
    above = np.flatnonzero(cov >= 0.95)
    caps = sorted(r.captures, key=lambda c: c.step)
    first: dict[int, int | None] = {}
    for cls in (1, 2, 3, 4):
        steps = [c.step for c in caps if c.target_class == cls]
        first[cls] = min(steps) if steps else None
    return {
        **{k: v for k, v in job.items() if k != "overrides"},
        "overrides": job["overrides"],
        "coverage_300": float(cov[min(299, len(cov) - 1)]),
        "coverage_end": float(cov[-1]),
        "k95": int(above[0]) if len(above) else None,
        "captures": len(caps),
        "targets": len(sc.targets),
        "mean_capture_step": statistics.mean(c.step for c in caps) if caps else None,
        "first_capture": first,
        "captures_by_class": {c: sum(1 for t in caps if t.target_class == c) for c in (1, 2, 3, 4)},
        "targets_by_class": {c: sum(1 for t in sc.targets if t.target_class == c)
                             for c in (1, 2, 3, 4)},
        "exchanges": r.total_exchanges,
        "fallbacks": r.modes.get("fallback", 0),
        "evasive": r.modes.get("evasive", 0),
        "decisions": r.modes.get("autonomous", 0) + r.modes.get("interactive", 0),
        "min_sep_in_range_m": r.min_separation_in_range_m,
        "close_out_of_range": r.close_out_of_range,
        "safe_m": sc.planner.min_safe_distance_m,
        "wall_s": r.wall_s,
        "coverage_curve": [round(float(c), 5) for c in cov],
        "exchange_curve": [int(e) for e in r.exchanges],
        "alive_curve": [int(a) for a in r.alive.sum(axis=1)],
    }


SWEEP_M = (0.0, 10000.0, 20000.0, 30000.0, 40000.0)  # paper-5.5-comm-sweep.toml's sweep


def jobs_for(experiment: str, settings: list[str], overrides: dict[str, Any], seeds: int,
             steps: int | None, baselines: bool = True,
             ranges: tuple[float, ...] = SWEEP_M) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []

    def add(mission: str, label: str, **kw: Any) -> None:
        for seed in range(seeds):
            out.append({"experiment": experiment, "mission": mission, "label": label,
                        "seed": seed, "overrides": overrides, "steps": steps, **kw})

    if experiment == "5.2":
        m = "paper-5.2-moving-targets.toml"
        for s in settings:
            add(m, s, setting=s, policy="horizon")
        for b in BASELINES if baselines else ():
            add(m, b, setting=settings[0], policy=b)
    elif experiment == "5.3":
        m = "paper-5.3-comm-dynamics.toml"
        for s in settings:
            add(m, s, setting=s, policy="horizon")
            add(m, f"{s} R=20km const", setting=s, policy="horizon", range_m=20000.0)
    elif experiment == "5.4":
        m = "paper-5.4-member-failure.toml"
        for s in settings:
            for w in ("search", "coverage"):
                add(m, f"{s} {w} failures", setting=s, policy="horizon", weights=w)
                add(m, f"{s} {w} no failures", setting=s, policy="horizon", weights=w,
                    no_faults=True)
    elif experiment == "5.5":
        m = "paper-5.5-comm-sweep.toml"
        for s in settings:
            for r_m in ranges:
                add(m, f"{s} R={r_m / 1000:g}km", setting=s, policy="horizon", range_m=r_m)
    elif experiment == "hard":
        for m in HARD:
            for s in settings:
                add(m, f"{m.removesuffix('.toml')} {s}", setting=s, policy="horizon")
            for b in ("lawnmower",) if baselines else ():
                add(m, f"{m.removesuffix('.toml')} {b}", setting=settings[0], policy=b)
    elif experiment == "demo":
        for s in settings:
            add("demo.toml", s, setting=s, policy="horizon")
        for b in ("lawnmower", "random") if baselines else ():
            add("demo.toml", b, setting=settings[0], policy=b)
    else:
        raise SystemExit(f"unknown experiment {experiment!r}")
    return out


def _ms(values: Iterable[float | None], fmt: str = ".3f") -> str:
    """mean ± half-width of its 95 % t interval over the seeds (n/N when some runs
    have no value).  The interval is the sweep's (mavsearch.sweep.collect.Stat):
    it says how well the seeds pin the mean down, which is what a comparison of
    two settings needs; the seeds' own spread is sqrt(n) / t(0.975, n-1) times wider."""
    vals = list(values)
    got = [float(v) for v in vals if v is not None]
    if not got:
        return "never"
    st = Stat.of(got)
    half = 0.0 if math.isnan(st.half) else st.half
    tail = "" if len(got) == len(vals) else f" ({len(got)}/{len(vals)})"
    return f"{st.mean:{fmt}} ± {half:{fmt}}{tail}"


COLUMNS = ("experiment", "run", "cov@300", "cov@end", "k95", "captures", "mean capture step",
           "first capture c1/c2/c3/c4", "exchanges", "fallback %", "min sep in range m",
           "close out of range")


def rows_of(results: list[dict[str, Any]]) -> list[tuple[str, ...]]:
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault((r["experiment"], r["label"]), []).append(r)
    rows = []
    for (exp, label), rs in groups.items():
        fb = sum(r["fallbacks"] for r in rs) / max(1, sum(r["decisions"] for r in rs))
        firsts = "/".join(
            _ms((r["first_capture"][c] for r in rs), ".0f").split(" ")[0] for c in (1, 2, 3, 4))
        seps = [r["min_sep_in_range_m"] for r in rs if r["min_sep_in_range_m"] is not None]
        rows.append((
            exp, label, _ms(r["coverage_300"] for r in rs), _ms(r["coverage_end"] for r in rs),
            _ms((r["k95"] for r in rs), ".0f"),
            f"{_ms((r['captures'] for r in rs), '.2f')} / {rs[0]['targets']}",
            _ms((r["mean_capture_step"] for r in rs), ".0f"), firsts,
            f"{statistics.mean(r['exchanges'] for r in rs):.0f}",
            f"{100 * fb:.2f}",
            f"{min(seps):.0f}" if seps else "-",
            f"{sum(r['close_out_of_range'] for r in rs)}",
        ))
    return rows


def parse_sets(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, _, value = item.partition("=")
        try:
            out[key] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            raise SystemExit(f"--set {item}: the value is not a TOML value") from None
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiments", default="5.2,5.5")
    ap.add_argument("--settings", default="paper,improved")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--jobs", type=int, default=1,
                    help="worker processes (at most 2; 1 keeps a shared machine usable)")
    ap.add_argument("--no-baselines", action="store_true")
    ap.add_argument("--ranges", default=",".join(f"{r:g}" for r in SWEEP_M),
                    help="the §5.5 sweep's R values in metres")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--plots", type=Path, default=None)
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--load", type=Path, nargs="*", default=[],
                    help="tabulate and plot these --json files instead of running")
    args = ap.parse_args()
    overrides = parse_sets(args.set)
    settings = args.settings.split(",")
    jobs = [j for e in args.experiments.split(",")
            for j in jobs_for(e, settings, overrides, args.seeds, args.steps,
                             not args.no_baselines,
                             tuple(float(r) for r in args.ranges.split(",")))]
    console = Console(stderr=True)
    results: list[dict[str, Any]] = []
    for path in args.load:  # earlier runs' --json files: tables and plots without rerunning
        for r in json.loads(path.read_text(encoding="utf-8")):
            for key in ("first_capture", "captures_by_class", "targets_by_class"):
                if key in r:  # JSON made the class numbers strings
                    r[key] = {int(c): v for c, v in r[key].items()}
            results.append(r)
    if args.load:
        jobs = []
    with ExitStack() as stack:
        progress = stack.enter_context(Progress(console=console, transient=True))
        task = progress.add_task("runs", total=len(jobs))
        if args.jobs > 1:  # at most 2 workers; with 1 the runs stay in this process
            pool = stack.enter_context(ProcessPoolExecutor(max_workers=min(2, args.jobs)))
            done: Iterable[dict[str, Any]] = pool.map(run_one, jobs, chunksize=1)
        else:
            done = map(run_one, jobs)
        for i, res in enumerate(done):
            results.append(res)
            progress.advance(task)
            if args.json is not None and i % 20 == 19:  # a long run killed keeps most of it
                args.json.write_text(json.dumps(results), encoding="utf-8")
    rows = rows_of(results)
    title = (f"search quality, {args.seeds} seeds, mean ± 95 % interval"
             + (f", {overrides}" if overrides else ""))
    Console().print(rich_table(title, COLUMNS, rows, left=2))
    if args.markdown:
        print(markdown(COLUMNS, rows, left=2))
    if args.json is not None:
        args.json.write_text(json.dumps(results), encoding="utf-8")
    if args.plots is not None:
        from plots_search import plot_all  # benchmarks/plots_search.py
        plot_all(results, args.plots)
    return 0


if __name__ == "__main__":
    sys.exit(main())
