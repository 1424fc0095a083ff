"""What the replay costs: flight.jsonl's ``maps`` record and ``mavsearch view``'s frames.

Per bundled mission (its grid, vehicles and steps): the bytes of one ``maps``
record (the swarm's target-probability map, 8 bits a cell, zlib, base64), how
many a flight writes and their total, the time fly spends on one (the
cell-wise maximum of the searching vehicles' p maps, Eq. 12-13, and its
encoding) and the time to decode it; then the replay of a ``simulate`` run of
the mission: the time to build its frames and the JSON the page downloads.
The p maps are those of agents that observed their own simulated tracks (no
detections), so their compressibility is a search's, not a constant's.

Not a test: prints a rich table (``--markdown``: the rows for
docs/performance.md, section "Replay").

    python benchmarks/bench_replay.py [--steps N] [--markdown]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tables import markdown, rich_table  # noqa: E402  (benchmarks/tables.py)

from mavsearch.export.run import load_run  # noqa: E402
from mavsearch.fly.flightlog import decode_map, encode_map, map_every  # noqa: E402
from mavsearch.geo import footprint_cells  # noqa: E402
from mavsearch.scenario import load_scenario  # noqa: E402
from mavsearch.simulate import simulate, summary_of, write_outputs  # noqa: E402
from mavsearch.swarm.engine import make_agents  # noqa: E402
from mavsearch.web.replay import run_frames  # noqa: E402

MISSIONS = ("demo", "paper-5.2-moving-targets", "bench-hard-8uav-40targets")


def best_ms(fn: object, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()  # type: ignore[operator]
        times.append(time.perf_counter() - t)
    return min(times) * 1e3


def one(name: str, steps: int | None) -> list[str]:
    sc = load_scenario(name)
    k_total = min(steps or sc.steps, sc.steps)
    sim = simulate(sc, seed=0, steps=k_total)
    a = sc.area
    agents = make_agents(sc, "horizon", 0)
    for k in range(k_total):  # each agent sees its own footprints: a search's p maps
        for i, agent in enumerate(agents):
            if sim.alive[k, i]:
                x, y = int(sim.tracks[k, i, 0]), int(sim.tracks[k, i, 1])
                fp = footprint_cells(x, y, sc.sensor.footprint_radius, a.width, a.height)
                agent.observe(k, fp, np.zeros(len(fp), dtype=bool))
    p = np.max([ag.p_map() for ag in agents], axis=0)
    rec = encode_map(p)
    size = len(json.dumps({"kind": "maps", "wall_s": 1.0, "step": k_total - 1, "p": rec},
                          separators=(",", ":")))
    every = map_every(k_total)
    count = -(-k_total // every)
    log_ms = best_ms(lambda: encode_map(np.max([ag.p_map() for ag in agents], axis=0)))
    decode_ms = best_ms(lambda: decode_map(rec))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        write_outputs(sim, out, summary_of(sim))
        run = load_run(out)
        t = time.perf_counter()
        frames = run_frames(run)
        build_s = time.perf_counter() - t
        page = len(json.dumps(frames, separators=(",", ":")))
    return [name, f"{a.width}x{a.height}", str(len(sc.vehicles)), str(k_total), f"{size:,}",
            f"{every}", f"{count * size / 1024:,.0f}", f"{log_ms:.2f}", f"{decode_ms:.3f}",
            f"{build_s:.2f}", f"{page / 1e6:.1f}"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help="at most this many steps a run")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    cols = ["mission", "grid", "UAVs", "steps", "maps record (B)", "every", "maps a flight (KiB)",
            "fly per record (ms)", "decode (ms)", "simulate replay build (s)",
            "replay JSON (MB)"]
    rows = [one(name, args.steps) for name in MISSIONS]
    Console().print(rich_table("flight.jsonl maps and the replay", cols, rows, left=2))
    if args.markdown:
        print(markdown(cols, rows, left=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
