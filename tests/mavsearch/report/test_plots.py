"""map.png tells vehicles from target classes: own colours, own markers, a legend that says so."""

from __future__ import annotations

import matplotlib.colors as mcolors
import numpy as np
from matplotlib.legend import Legend
from matplotlib.lines import Line2D

from mavsearch.report import MapData
from mavsearch.report.plots import CLASS_STYLE, draw_map, uav_style


def _map(n_uavs: int) -> MapData:
    k, classes = 6, np.array([1, 2, 3, 4, 4])
    tracks = np.stack([np.column_stack([np.arange(k) + j, np.full(k, 2.0 + j)])
                       for j in range(len(classes))], axis=1).astype(float)
    return MapData(
        width=20, height=12,
        uav_tracks=[np.column_stack([np.arange(k), np.full(k, i % 12)]) for i in range(n_uavs)],
        target_tracks=tracks, target_alive=np.ones((k, len(classes)), dtype=bool),
        target_classes=classes,
        captures=[(3.0, 2.0, 1), (5.0, 5.0, 4)],
        uncertainty=np.full((20, 12), 0.5),
    )


def _rgb(c: object) -> tuple[float, ...]:
    return tuple(round(v, 3) for v in mcolors.to_rgb(c))  # type: ignore[arg-type]


def test_vehicle_styles_never_look_like_a_target_class() -> None:
    styles = [uav_style(i) for i in range(20)]
    assert len(set(styles)) == 20  # colour, marker and line style: no two UAVs alike
    class_colours = {_rgb(c) for c, _m, _t in CLASS_STYLE.values()}
    class_markers = {m for _c, m, _t in CLASS_STYLE.values()}
    assert len(class_colours) == len(class_markers) == 4
    assert not {_rgb(c) for c, _m, _l in styles} & class_colours
    assert not {m for _c, m, _l in styles} & class_markers


def test_map_legend_names_vehicles_classes_and_captures() -> None:
    fig = draw_map(_map(10))
    legends = [a for ax in fig.axes for a in ax.get_children() if isinstance(a, Legend)]
    texts = {t.get_text() for leg in legends for t in leg.get_texts()}
    titles = {leg.get_title().get_text() for leg in legends}
    assert {f"UAV {i}" for i in range(1, 11)} <= texts
    assert "class 1: nothing known (1/1 captured)" in texts
    assert "class 4: start, speed + heading known (1/2 captured)" in texts
    assert "class 2: start known (0/1 captured)" in texts
    assert {"UAV start", "UAV end", "target start"} <= texts
    assert any("vehicles" in t for t in titles) and any("prior class" in t for t in titles)
    # The captures are drawn with their class's colour and marker.
    ax = fig.axes[0]
    drawn = {(_rgb(ln.get_color()), ln.get_marker()) for ln in ax.get_lines()
             if isinstance(ln, Line2D) and ln.get_linestyle() == "None"}
    for cls in (1, 4):
        colour, marker, _ = CLASS_STYLE[cls]
        assert (_rgb(colour), marker) in drawn
