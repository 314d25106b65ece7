"""What the live plots draw: a signal's recent samples thinned as an oscilloscope draws them, and
the cycle's coming trace with its tolerance band. Pure functions of a recorder's window and a
speed table; the runners, the board and a replay all give them their data."""

from __future__ import annotations

import numpy as np

from sim_core.drive_quality import SAMPLE_S, tolerance_band_kmh
from sim_core.units import KMH_PER_MPS


def thinned_tails(tail, names, count: int, points: int, recorded: int) -> tuple[int, dict]:
    """The last `count` of `recorded` samples of each signal, thinned to at most `points` each
    and right-aligned in a NaN-padded array of `points`.

    As an oscilloscope draws: the points are every `stride`-th row of the run (rows 0, stride,
    2 stride, ...), so a point once drawn stays the same sample as the window moves on.
    `tail(name, count, end)` gives the last `count` rows before row `end`. Returns the
    newest point's number (-1 before the first; the picture changes only when it does) and
    the traces."""
    stride = max(1, count // points)
    newest = (recorded - 1) // stride if recorded else -1
    end = newest * stride + 1
    out = {}
    for name in names:
        values = tail(name, count, end)[::-1][::stride][:points][::-1] if newest >= 0 else ()
        padded = np.full(points, np.nan)
        if len(values):
            padded[points - len(values):] = values
        out[name] = padded
    return newest, out


def preview_speeds(speed_table, duration_s: float, now_s: float, offsets_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cycle's speed in km/h (`speed_table`, a Table1D in m/s) at `now_s` plus each offset,
    with EPA's tolerance band around it (`drive_quality.tolerance_band_kmh`): (speed, lower,
    upper), NaN outside the cycle or without one."""
    at_s = now_s + np.asarray(offsets_s, dtype=float)
    if speed_table is None or not len(at_s):
        nan = np.full(len(at_s), np.nan)
        return nan, nan.copy(), nan.copy()
    xs, ys = np.asarray(speed_table.xs), np.asarray(speed_table.ys) * KMH_PER_MPS
    grid_s = np.arange(at_s.min() - 1.0, at_s.max() + 1.0 + 1e-9, SAMPLE_S)  # the band's 10 Hz schedule, 1 s beyond
    lower, upper = tolerance_band_kmh(np.interp(grid_s, xs, ys))
    outside = (at_s < 0.0) | (at_s > duration_s)
    out = [np.interp(at_s, xs, ys), np.interp(at_s, grid_s, lower), np.interp(at_s, grid_s, upper)]
    for trace in out:
        trace[outside] = np.nan
    return tuple(out)
