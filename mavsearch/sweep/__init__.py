"""``mavsearch sweep``: the cross product of varied scenario keys and seeds, run headless.

plan (what to run) -> run (workers: a process pool or Dask) -> store (runs.csv,
streamed and resumable) -> collect (summary.csv and the table) -> plots.
docs/sweeps.md says how to use it.
"""
