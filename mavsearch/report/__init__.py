"""Run reports: summary.json, timeline.csv, map.png, coverage.png, tracks.csv, scenario.toml.

The writers take plain data (arrays, curves, dicts), not driver objects, so
that ``simulate`` and ``fly`` produce the same files from their own results.
"""

from mavsearch.report.summary import CLASSES, build_summary
from mavsearch.report.writers import MapData, TimelineData, TrackData, write_report

__all__ = ["CLASSES", "MapData", "TimelineData", "TrackData", "build_summary", "write_report"]
