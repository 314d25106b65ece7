"""A layout (`mc.layouts.Layout`) as web/dashboard.js draws it: each plot with its series
(label, unit, colour), one y axis per unit (at most two: left and right) with its fixed range
or none, its window, and for the XY plot the engine's map; and the groups the plot stream
carries, one per window length, each with the signals its plots draw."""

from __future__ import annotations

from ...mc.engine_map import engine_map
from ...mc.layouts import Layout

PALETTE = ("#1f77b4", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#17becf", "#ff7f0e", "#e377c2", "#7f7f7f", "#bcbd22")
PREVIEW_S = 20.0  # how far ahead a speed plot shows the coming cycle trace


def layout_spec(layout: Layout, variables: dict, params) -> tuple[dict, dict]:
    """(the keyframe's layout for the browser, {window_s: signals}) of `layout`; `variables`:
    name -> `mc.variables.Variable` (units and descriptions)."""
    plots, groups = [], {}
    for plot in layout.plots:
        series = []
        for k, name in enumerate(plot.signals):
            variable = variables.get(name)
            unit = variable.unit if variable is not None else ""
            series.append({"signal": name, "label": name, "unit": unit, "stroke": PALETTE[k % len(PALETTE)]})
        fixed = {unit: [low, high] for unit, low, high in plot.ranges}
        units = list(dict.fromkeys(s["unit"] for s in series)) or ["-"]
        spec = {"title": plot.title or ", ".join(plot.signals), "kind": plot.kind, "window_s": plot.window_s,
                "cycle": plot.cycle, "series": series,
                "axes": [{"unit": unit, "range": fixed.get(unit)} for unit in units[:2]]}
        if plot.kind == "xy":
            spec["map"] = engine_map(params)
        plots.append(spec)
        groups.setdefault(plot.window_s, [])
        for name in plot.signals:
            if name not in groups[plot.window_s]:
                groups[plot.window_s].append(name)
    return {"preview_s": PREVIEW_S, "plots": plots}, {w: tuple(names) for w, names in groups.items()}
