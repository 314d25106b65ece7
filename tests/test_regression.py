"""Pinned results: a change to the model that moves a figure shows here. Where a result
changes on purpose, update the pin and say why in the commit.

Pinned 2026-12-15 (`shev-dash run --cycle arterial --json`, default vehicle, fuzzy, 1 ms), after
the operating line came to pay for the shaft's damping (c w): the APU delivers the power the
line promises, the fuzzy run burns 0.4 % more fuel and ends at a higher SOC (it was
154.53080250096997 g, SOC 0.7058172089421791).
"""

import pytest

from shev_dash.studies.batch import run_batch

ARTERIAL_FUZZY = {"fuel_g": 155.13048494598112, "soc_final": 0.7060779361312225, "distance_km": 3.2013486055560874}


def test_arterial_summary_is_unchanged():
    summary = run_batch("arterial")
    assert summary["strategy"] == "fuzzy" and summary["dt_s"] == 0.001
    for key, pinned in ARTERIAL_FUZZY.items():
        assert summary[key] == pytest.approx(pinned, rel=1e-9), key
    assert summary["energy_balance_error_pct"] < 1e-9
