"""Calculated signals and trigger conditions: the whitelist refuses what is not arithmetic over
signals (naming the column), the values are numpy's, and the window functions give the same
result block by block as on the whole trace."""

import numpy as np
import pytest

from sim_core.errors import InputError
from shev_dash.mc.expressions import Expression, ExpressionError, Stream, check_name

KNOWN = {"battery_power_w", "fuel_rate_g_per_s", "vehicle_speed_kmh", "soc", "engine_state"}
RASTER_S = 0.01


def columns(n=500):
    t = np.arange(n) * RASTER_S
    return {"battery_power_w": 1000.0 * np.sin(t), "fuel_rate_g_per_s": 0.5 + 0.1 * t, "vehicle_speed_kmh": 10.0 * t,
            "soc": 0.7 - 0.001 * t, "engine_state": np.where(t > 2.0, 3.0, 0.0)}


def test_arithmetic_and_comparisons_are_numpys():
    c = columns()
    assert np.allclose(Expression.parse("battery_power_w / 1000", KNOWN).evaluate(c, RASTER_S), c["battery_power_w"] / 1000)
    litres = Expression.parse("fuel_rate_g_per_s * 3.6 / 0.745", KNOWN).evaluate(c, RASTER_S)
    assert np.allclose(litres, c["fuel_rate_g_per_s"] * 3.6 / 0.745)
    on = Expression.parse("engine_state == 3 and soc < 0.699", KNOWN).evaluate(c, RASTER_S)
    assert np.array_equal(on, ((c["engine_state"] == 3) & (c["soc"] < 0.699)).astype(float))
    band = Expression.parse("20 < vehicle_speed_kmh <= 30", KNOWN).evaluate(c, RASTER_S)
    assert band.sum() == ((c["vehicle_speed_kmh"] > 20) & (c["vehicle_speed_kmh"] <= 30)).sum() > 0
    picked = Expression.parse("where(battery_power_w > 0, battery_power_w, 0)", KNOWN).evaluate(c, RASTER_S)
    assert np.array_equal(picked, np.where(c["battery_power_w"] > 0, c["battery_power_w"], 0.0))
    assert Expression.parse("2 ** 3 - -1", KNOWN).evaluate(c, RASTER_S)[0] == 9.0  # a constant spans the block


@pytest.mark.parametrize("text, column, says", [
    ("__import__('os').system('id')", 1, "unknown function"),
    ("soc.real", 1, "not allowed"),
    ("soc[0]", 1, "not allowed"),
    ("(lambda: 1)()", 1, "unknown function"),
    ("soc + 'x'", 7, "only numbers"),
    ("soc + velocity", 7, "unknown signal 'velocity'"),
    ("mean(soc, window)", 11, "window is a number of seconds"),
    ("mean(soc, 1e9)", 11, "window is a number of seconds"),
    ("clip(soc, 0)", 1, "clip takes 3 arguments"),
    ("soc *", 6, "invalid syntax"),
    ("soc soc", 5, "invalid syntax"),
    ("soc + (1", 7, "never closed"),
    ("[x for x in soc]", 1, "not allowed"),
])
def test_a_refused_expression_names_the_column_of_its_fault(text, column, says):
    with pytest.raises(ExpressionError) as refused:
        Expression.parse(text, KNOWN)
    assert refused.value.column == column and says in refused.value.reason, (refused.value.column, refused.value.reason)
    assert refused.value.field == "expression" and f"column {column}" in str(refused.value)


def test_the_window_functions_fed_block_by_block_give_the_whole_traces_result():
    c = columns(1000)
    for text in ("mean(battery_power_w, 0.5)", "derivative(vehicle_speed_kmh)", "delay(soc, 0.3)",
                 "held(engine_state == 3, 1.0)", "mean(derivative(battery_power_w), 0.2) + delay(soc, 0.05)"):
        expression = Expression.parse(text, KNOWN)
        whole = expression.evaluate(c, RASTER_S, {})
        stream = Stream(expression, RASTER_S)
        parts = np.concatenate([stream.feed({k: v[i:i + 137] for k, v in c.items()}) for i in range(0, 1000, 137)])
        np.testing.assert_allclose(parts, whole, rtol=1e-12, atol=1e-9, err_msg=text)  # (a sum's rounding)
    speed = Expression.parse("derivative(vehicle_speed_kmh)", KNOWN).evaluate(c, RASTER_S, {})
    assert np.isnan(speed[0]) and np.allclose(speed[1:], 10.0)  # km/h per second, from the sample before
    mean = Expression.parse("mean(soc, 0.1)", KNOWN).evaluate(c, RASTER_S, {})
    assert mean[500] == pytest.approx(c["soc"][491:501].mean())
    held = Expression.parse("held(engine_state == 3, 1.0)", KNOWN).evaluate(c, RASTER_S, {})
    first_on = int(np.argmax(c["engine_state"] == 3))
    assert held[first_on + 98] == 0.0 and held[first_on + 99] == 1.0  # true once 100 samples (1 s) have held


def test_a_calculated_signal_is_named_as_signals_are_and_never_as_one_of_them():
    assert check_name("battery_kw", KNOWN) == "battery_kw"
    for bad in ("Battery", "1kw", "kw-h", "x" * 49, "soc", ""):
        with pytest.raises(InputError):
            check_name(bad, KNOWN)
