"""Layouts as the dashboard edits them, and the list of live parameters its Tune tab offers."""

import dataclasses

import pytest

from shev_dash.mc import layouts as lay
from shev_dash.mc.tunables import change_of, find, tunables, value_of
from shev_dash.mc.variables import FIGURE_VARIABLES, RECORDED_VARIABLES
from sim_core.errors import InputError
from sim_core.params import SECTIONS, load_params

UNITS = {v.name: v.unit for v in RECORDED_VARIABLES + FIGURE_VARIABLES}


def test_the_default_layout_is_a_layout_a_user_could_have_written():
    parsed, missing = lay.Layout.parse(lay.DEFAULT_LAYOUT.as_json(), UNITS)
    assert parsed == lay.DEFAULT_LAYOUT and missing == []


def test_a_signal_goes_on_a_new_plot_an_existing_one_or_a_display():
    layout, _ = lay.edited(lay.DEFAULT_LAYOUT, UNITS, lambda d: lay.with_signal(d, None, "battery_ocv_v"))
    assert layout.plots[-1].signals == ("battery_ocv_v",) and len(layout.plots) == len(lay.DEFAULT_LAYOUT.plots) + 1
    layout, _ = lay.edited(layout, UNITS, lambda d: lay.with_signal(d, 2, "battery_ocv_v"))  # SOC's plot: a second unit
    assert layout.plots[2].signals == ("soc", "battery_ocv_v")
    with pytest.raises(InputError, match=r"plots\[2\].signals.*two units"):
        lay.edited(layout, UNITS, lambda d: lay.with_signal(d, 2, "battery_current_a"))  # a third unit: refused, named
    layout, _ = lay.edited(layout, UNITS, lambda d: lay.with_display(d, "driver_i_term"))
    assert layout.displays[-1].name == "driver_i_term"
    layout, _ = lay.edited(layout, UNITS, lay.with_engine_plot)
    assert layout.plots[-1].kind == "xy" and layout.plots[-1].signals == ("engine_speed_rpm", "engine_torque_nm")
    with pytest.raises(InputError, match=r"window_s"):
        lay.edited(layout, UNITS, lambda d: d["plots"][0].update(window_s=5.0))  # below 10 s


def test_every_live_number_is_offered_and_a_table_entry_changes_only_itself():
    params = load_params()
    keys = {t.key for t in tunables(params)}
    for section, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            value = getattr(getattr(params, section), f.name)
            if f.metadata.get("live") and isinstance(value, float):
                assert f"{section}.{f.name}" in keys
            if not f.metadata.get("live"):
                assert f"{section}.{f.name}" not in keys
    table = params.controller.regen_fraction
    assert {f"controller.regen_fraction[{i}]" for i in range(len(table))} <= keys
    change = change_of(params, "controller.regen_fraction[2]", 0.33)
    assert change == {"controller.regen_fraction": [*table[:2], 0.33, *table[3:]]}
    assert value_of(params.with_overrides(change), "controller.regen_fraction[2]") == 0.33
    assert [t.key for t in find(params, "mass kg")] == ["vehicle.mass_kg"]
