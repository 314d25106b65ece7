"""Pinned results: a change to the model that moves a figure shows here. Where a result
changes on purpose, update the pin and say why in the commit.

Pinned 2026-12-18 (`shev-dash run --cycle arterial --json`, default vehicle, fuzzy, 1 ms, a warm
start at 25 C), after the engine and the pack became thermal masses: the warm engine cools a
little below its thermostat while it is off (its fuel up to 0.08 % more when it restarts) and
the pack warms 0.39 K from its losses (its resistance a little lower, read off maps every 5 K):
0.0033 % more fuel (it
was 155.13048494598112 g, SOC 0.7060779361312225; before 2026-12-15, when the operating line
came to pay for the shaft's damping, 154.53080250096997 g).
"""

import pytest

from sim_core.runspec import RunSpec
from shev_dash.studies.batch import run_batch

ARTERIAL_FUZZY = {"fuel_g": 155.13554810686816, "soc_final": 0.7060802275075254, "distance_km": 3.2013486055560874}


def test_arterial_summary_is_unchanged():
    summary = run_batch(RunSpec())
    assert summary["strategy"] == "fuzzy" and summary["dt_s"] == 0.001
    for key, pinned in ARTERIAL_FUZZY.items():
        assert summary[key] == pytest.approx(pinned, rel=1e-9), key
    assert summary["energy_balance_error_pct"] < 1e-9
