"""Pinned results: a change to the model that moves a figure shows here. Where a result
changes on purpose, update the pin and say why in the commit.

Pinned 2026-12-14 (`shev-dash run --cycle arterial --json`, default vehicle, fuzzy, 1 ms).
"""

import pytest

from shev_dash.batch import run_batch

ARTERIAL_FUZZY = {"fuel_g": 154.53080250096997, "soc_final": 0.7058172089421791, "distance_km": 3.2013486055560874}


def test_arterial_summary_is_unchanged():
    summary = run_batch("arterial")
    assert summary["strategy"] == "fuzzy" and summary["dt_s"] == 0.001
    for key, pinned in ARTERIAL_FUZZY.items():
        assert summary[key] == pytest.approx(pinned, rel=1e-9), key
    assert summary["energy_balance_error_pct"] < 1e-9
