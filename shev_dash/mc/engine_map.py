"""The engine's map as an energy-management engineer reads it: iso-efficiency contours of the
vehicle's own fuel map over shaft speed and torque, its full-load curve and the controller's
best-efficiency operating line, drawn under the XY plot of the live operating points.

The contours are contourpy's (the marching-squares library matplotlib uses), on the fuel map
the model itself interpolates; efficiency is brake power over fuel power.
"""

from __future__ import annotations

import numpy as np

from sim_core.blocks.engine import Engine
from sim_core.operating_line import OperatingLine
from sim_core.units import RPM_PER_RADPS

LEVELS = (0.20, 0.24, 0.28, 0.30, 0.32, 0.34, 0.36, 0.38)
GRID = 60


def engine_map(params) -> dict:
    """The picture's lines (speed in rpm, torque in Nm), as JSON for web/dashboard.js; made
    once per engine, generator and APU limit."""
    key = (params.engine, params.generator, params.base_dir, params.controller.apu_power_max_w)
    if key not in _MAPS:
        _MAPS[key] = _map(params)
        while len(_MAPS) > 4:
            _MAPS.pop(next(iter(_MAPS)))
    return _MAPS[key]


_MAPS: dict = {}


def _map(params) -> dict:
    import contourpy
    apu_power_max_w = params.controller.apu_power_max_w
    engine = Engine(params.engine, params.map_data("engine"))
    speeds = np.linspace(min(engine.maps["speed_radps"]), max(engine.maps["speed_radps"]), GRID)
    full = np.array([engine.max_torque_nm(w) for w in speeds])
    torques = np.linspace(0.0, float(full.max()), GRID)
    efficiency = np.array([[engine.efficiency(t, w) if 0 < t <= f else np.nan for w, f in zip(speeds, full)]
                           for t in torques])
    rpm = speeds * RPM_PER_RADPS
    generator = contourpy.contour_generator(rpm, torques, efficiency, name="serial")
    contours = []
    for level in LEVELS:
        if not np.nanmax(efficiency) > level:
            continue
        lines = [[np.round(line[:, 0], 1).tolist(), np.round(line[:, 1], 2).tolist()] for line in generator.lines(level)
                 if len(line) > 1]
        if lines:
            contours.append({"level": level, "label": f"{level * 100:.0f} %", "lines": lines})
    line = OperatingLine.from_params(params)
    powers = [p for p in line.powers_w if p <= apu_power_max_w]
    return {"x_unit": "rpm", "y_unit": "Nm", "x_range": [float(rpm.min()), float(rpm.max())],
            "y_range": [0.0, float(full.max()) * 1.05], "full_load": [np.round(rpm, 1).tolist(), np.round(full, 2).tolist()],
            "line": [[round(line.speed(p) * RPM_PER_RADPS, 1) for p in powers], [round(line.torque(p), 2) for p in powers]],
            "contours": contours}
