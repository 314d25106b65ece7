import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import fifo_allowed, kernel_takes_slices, need

from shev_dash.cli import main

REQUIRED = ("cycle", "strategy", "dt_s", "steps", "sim_time_s", "wall_time_s", "realtime_factor", "distance_km",
            "fuel_g", "fuel_l_per_100km", "soc_initial", "soc_final", "soc_min", "soc_max", "speed_error_rms_kmh",
            "speed_error_max_kmh", "energy_kwh", "energy_balance_error_pct", "params")
ENERGY = ("fuel", "aero", "rolling", "grade", "friction_brake", "regen", "accessories", "battery_delta",
          "engine_loss", "generator_loss", "motor_loss", "battery_loss")


@pytest.mark.slow
def test_run_json_has_every_field(capsys, tmp_path):
    log = tmp_path / "run.csv"
    assert main(["run", "--cycle", "arterial", "--dt", "0.002", "--soc0", "0.35", "--json", "--log", str(log)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert set(REQUIRED) <= set(s) and set(ENERGY) <= set(s["energy_kwh"])
    assert s["steps"] == 145500 and s["dt_s"] == 0.002
    # the figures agree with one another
    assert s["sim_time_s"] == pytest.approx(s["steps"] * s["dt_s"])
    assert s["realtime_factor"] == pytest.approx(s["sim_time_s"] / s["wall_time_s"], rel=0.01)
    # the kernel's own time is part of the run's (which also counts the recorder and the log)
    assert 0.0 < s["kernel_time_s"] < s["wall_time_s"] and s["kernel_realtime_factor"] > s["realtime_factor"]
    assert s["kernel_realtime_factor"] == pytest.approx(s["sim_time_s"] / s["kernel_time_s"], rel=1e-9)
    assert s["soc_min"] <= min(s["soc_initial"], s["soc_final"]) <= max(s["soc_initial"], s["soc_final"]) <= s["soc_max"]
    assert s["soc_initial"] == 0.35 and s["fuel_g"] > 0.0 and s["energy_kwh"]["fuel"] > 0.0  # the thermostat ran the engine
    losses = ("engine_loss", "generator_loss", "motor_loss", "battery_loss", "aero", "rolling", "friction_brake")
    assert all(s["energy_kwh"][k] > 0.0 for k in losses), s["energy_kwh"]
    assert abs(s["energy_balance_error_pct"]) < 1e-6
    assert s["params"]["vehicle"]["mass_kg"] == 1373.0
    header = log.read_text().splitlines()[0]
    assert header.startswith("time_s,cycle_speed_kmh,")
    side = json.loads((tmp_path / "run.csv.json").read_text())
    assert side["summary"]["fuel_g"] == pytest.approx(s["fuel_g"])
    assert side["params"]["battery"]["module_count"] == 25


def test_run_table_and_overrides(capsys):
    assert main(["run", "--dt", "0.005", "--set", "vehicle.mass_kg=1600", "--repeat", "2"]) == 0
    out = capsys.readouterr().out
    assert "fuel_l_per_100km" in out and "582.0" in out


@pytest.mark.parametrize("args, message", [
    (["run", "--set", "vehicle.mass_kg=-5"], "vehicle.mass_kg: must be > 0"),
    (["run", "--cycle", "nowhere"], "cycle: no built-in cycle"),
    (["run", "--set", "motor.bogus=1"], "motor.bogus: unknown parameter"),
    (["run", "--log", "out.xyz"], "log: unknown log format"),
])
def test_bad_input_is_a_clear_error(capsys, args, message):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_bad_soc_and_pedal_like_values_rejected_by_parser():
    for bad in ("7", "nan", "x"):
        proc = subprocess.run([sys.executable, "-m", "shev_dash", "run", "--soc0", bad], capture_output=True, text=True)
        assert proc.returncode == 2 and "--soc0" in proc.stderr and "Traceback" not in proc.stderr


def test_cycles_listing(capsys):
    assert main(["cycles"]) == 0
    out = capsys.readouterr().out
    assert "arterial" in out and "291" in out


def test_params_listing(capsys):
    assert main(["params", "--json"]) == 0
    table = json.loads(capsys.readouterr().out)
    mass = next(r for r in table["vehicle"] if r["name"] == "mass_kg")
    assert mass["unit"] == "kg" and mass["default"] == 1373.0


ROOT = Path(__file__).resolve().parents[1]


def tutorial_table() -> list[dict]:
    """The compare figures of docs/tutorial.md: the rows of its one table, by column."""
    lines = [line for line in (ROOT / "docs" / "tutorial.md").read_text().splitlines() if line.startswith("|")]
    head = [cell.strip() for cell in lines[0].strip("|").split("|")]
    return [dict(zip(head, (cell.strip() for cell in line.strip("|").split("|")))) for line in lines[2:]]


@pytest.mark.slow
def test_compare_prints_every_strategy(capsys):
    assert main(["compare", "--json"]) == 0  # 1 ms, as test_optimum's runs: their optima are cached
    rows = json.loads(capsys.readouterr().out)
    assert [r["strategy"] for r in rows] == ["fuzzy", "thermostat", "power-follower", "ecms"]
    for r in rows:
        for key in ("fuel_g", "fuel_l_per_100km", "fuel_corrected_g", "soc_initial", "soc_final", "soc_min", "soc_max",
                    "engine_starts", "apu_energy_kwh", "regen_energy_kwh", "speed_error_rms_kmh"):
            assert r[key] is not None, (r["strategy"], key)
    assert rows[1]["fuel_g"] == 0.0 and rows[1]["fuel_corrected_g"] > 0.0  # thermostat off from 0.7, corrected for the SOC drop
    # each strategy against the DP optimum to its own final SOC: the ones that run the engine
    # burn more than it; the thermostat, whose engine stays off, burns what it does (nothing)
    thermostat = rows[1]
    assert thermostat["optimum_fuel_g"] == 0.0 and thermostat["gap_to_optimum_pct"] == 0.0
    others = [r for r in rows if r is not thermostat]
    assert all(0.0 < r["gap_to_optimum_pct"] < 5.0 and r["optimum_fuel_g"] < r["fuel_g"] for r in others), \
        [(r["strategy"], r["gap_to_optimum_pct"]) for r in others]
    assert len({round(r["optimum_fuel_g"], 3) for r in others}) == 3  # three final SOCs, three optima
    # the tutorial's table is what compare prints today, to the digit it shows
    shown = tutorial_table()
    assert [row["strategy"] for row in shown] == [r["strategy"] for r in rows]
    for row, r in zip(shown, rows):
        assert row["L/100 km"] == f"{r['fuel_l_per_100km']:.2f}", r["strategy"]
        assert row["corrected L/100 km"] == f"{r['fuel_corrected_l_per_100km']:.2f}", r["strategy"]
        assert row["final SOC"] == f"{r['soc_final']:.3f}", r["strategy"]
        assert row["gap to the optimum"] == f"{r['gap_to_optimum_pct']:+.2f} %", r["strategy"]
    fuzzy = rows[0]  # and its first step's run, the fuzzy strategy's
    text = " ".join((ROOT / "docs" / "tutorial.md").read_text().split())
    said = re.search(r"fuel ([0-9.]+) g \(([0-9.]+) L/100 km; ([0-9.]+) L/100 km corrected to zero change of stored "
                     r"energy\), SOC from ([0-9.]+) to ([0-9.]+) \(never below ([0-9.]+) or above ([0-9.]+)\), "
                     r"an RMS speed error of ([0-9.]+) km/h", text)
    assert said is not None, "the tutorial's first figures"
    assert said.groups() == (f"{fuzzy['fuel_g']:.1f}", f"{fuzzy['fuel_l_per_100km']:.2f}",
                             f"{fuzzy['fuel_corrected_l_per_100km']:.2f}", f"{fuzzy['soc_initial']:.3f}",
                             f"{fuzzy['soc_final']:.3f}", f"{fuzzy['soc_min']:.3f}", f"{fuzzy['soc_max']:.3f}",
                             f"{fuzzy['speed_error_rms_kmh']:.2f}")
    assert main(["compare", "--no-optimum"]) == 0
    out = capsys.readouterr().out
    assert "L/100km*" in out and "optimum g" not in out


@pytest.mark.slow
def test_bench_realtime_prints_its_figures(capsys):
    """A smoke run of the benchmark command (its figures are reported, never asserted as timings)."""
    assert main(["bench", "realtime", "--seconds", "1.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["steps"] > 500 and set(out["turnaround_us"]) == {"p50", "p99", "max"}
    t = out["turnaround_us"]
    assert 0.0 < t["p50"] <= t["p99"] <= t["max"]
    # the verdict follows from the figures it reports (none is asserted as a timing)
    assert out["meets_bar"] == (out["dropped_steps"] == 0 and out["drift_max_ms"] <= out["frame_ms"])
    assert out["drift_max_frames"] == pytest.approx(out["drift_max_ms"] / out["frame_ms"])
    assert out["overruns"] >= 0 and out["late_wakeups"] >= 0 and 0.0 < out["cpu_pct"] < 100.0 * os.cpu_count()
    # served with a run store, the log streams: one block per second of rows (plus the last one)
    assert out["log_writes"] == pytest.approx(out["sim_time_s"], abs=1.01) and out["log_bytes"] > 0
    assert out["scheduling"].startswith("SCHED_FIFO 10" if fifo_allowed(10) else ("normal", "SCHED_RR 10 through rtkit"))
    assert main(["bench", "realtime", "--seconds", "0.5", "--json", "--rt-priority", "0"]) == 0
    normal = "normal, 0.1 ms EEVDF slice" if kernel_takes_slices() else "normal"
    assert json.loads(capsys.readouterr().out)["scheduling"] == f"{normal} (real-time priority off)"
    with pytest.raises(SystemExit):
        main(["bench", "realtime", "--rt-priority", "100"])


def test_options_alone_mean_serve(monkeypatch):
    import shev_dash.server.serve as serve_module
    seen = {}
    monkeypatch.setattr(serve_module, "serve", lambda **kw: seen.update(kw) or 0)
    assert main(["--port", "9001", "--api-port", "9002", "--data-dir", "/tmp/x"]) == 0
    assert seen["port"] == 9001 and seen["api_port"] == 9002 and seen["data_dir"] == "/tmp/x" and seen["host"] == "127.0.0.1"
    assert seen["rt_priority"] == 10
    seen.clear()
    assert main([]) == 0 and seen["port"] == 8080


def test_progress_only_on_a_terminal():
    """A bar with simulated time, real-time factor and time left on a terminal; nothing at all
    when the output is not one (pipes, --json, the tests' captured streams)."""
    import io
    from shev_dash.cli.options import progress_bar
    quiet = io.StringIO()
    with progress_bar(291.0, "arterial", stream=quiet) as update:
        assert update is None
    assert quiet.getvalue() == ""
    shown = io.StringIO()
    with progress_bar(291.0, "arterial", stream=shown, force=True) as update:
        import time
        time.sleep(0.05)
        update(0.5)
    text = shown.getvalue()
    assert "arterial" in text and "146/291 s simulated" in text and "x real time" in text and "<" in text


@pytest.mark.slow
def test_sweep_and_calibrate_from_the_command_line_and_the_best_file_reproduces(capsys, tmp_path):
    need("distributed")
    out = tmp_path / "study.parquet"
    assert main(["sweep", "--cycle", "arterial", "--dt", "0.01", "--vary", "vehicle.mass_kg=1200,1500",
                 "--strategy", "fuzzy,thermostat", "--workers", "2", "--out", str(out), "--json"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line["done"] for line in lines[:-1]] == [1, 2, 3, 4] and lines[-1]["ran"] == 4
    import pyarrow.parquet as pq
    table = pq.read_table(out)
    assert {"vehicle.mass_kg", "controller.strategy", "fuel_corrected_l_per_100km", "soc_min", "soc_max", "soc_final",
            "energy_kwh.fuel", "energy_balance_error_pct", "speed_error_rms_kmh", "error"} <= set(table.column_names)
    best = tmp_path / "best.toml"
    args = ["calibrate", "--strategy", "ecms", "--cycle", "arterial", "--repeat", "2", "--dt", "0.01", "--trials", "6",
            "--constraint", "soc_min>=0.5", "--constraint", "abs(soc_final-soc_initial)<=0.05", "--workers", "2",
            "--data-dir", str(tmp_path / "data"), "--out", str(best), "--json", "--no-optimum"]
    assert main(args) == 0
    result = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert {"baseline_value", "best_value", "best_params", "trials"} <= result.keys() and result["trials"] == 6
    assert (tmp_path / "data" / "studies.db").exists()  # optuna's storage, so a second call continues the study
    assert main(["run", "--vehicle", str(best), "--cycle", "arterial", "--repeat", "2", "--dt", "0.01", "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["strategy"] == "ecms"
    assert again["fuel_corrected_l_per_100km"] == pytest.approx(result["best_value"], rel=1e-6)


@pytest.mark.parametrize("args, message", [
    (["sweep", "--vary", "vehicle.mass_kg=1200:1600", "--out", "x.parquet"], "vehicle.mass_kg"),
    (["sweep", "--vary", "vehicle.mass_kg=1,2", "--out", "x.csv"], "out"),
    (["calibrate", "--strategy", "ecms", "--constraint", "soc_min >= os.system(1)", "--out", "b.toml"], "constraint"),
    (["calibrate", "--strategy", "ecms", "--objective", "speed", "--out", "b.toml"], "objective"),
    (["calibrate", "--strategy", "ecms", "--out", "best.json"], "out"),
])
def test_bad_study_arguments_are_named(capsys, tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err, err


def test_the_air_and_the_start_are_options_checked_as_their_parameters(capsys):
    from shev_dash.cli.options import SPEC_OPTIONS
    assert SPEC_OPTIONS["start"]["type"]("cold") == "cold"
    with pytest.raises(Exception, match="environment.ambient_c: must be <= 50"):
        SPEC_OPTIONS["ambient_c"]["type"]("90")
    with pytest.raises(SystemExit) as stopped:
        main(["run", "--cycle", "arterial", "--start", "tepid"])
    assert stopped.value.code == 2
    assert "environment.start: must be one of warm, cold" in capsys.readouterr().err


@pytest.mark.slow
def test_the_first_run_on_a_machine_says_it_compiles_and_compiles_the_rest_beside_the_kernel(tmp_path):
    """An empty machine-code cache: `run` says it compiles, and when it is done the cache
    holds the kernel (compiled here) and what the second process compiled meanwhile (the fuzzy
    surface's builder, the DP's loops); the next run says nothing of it."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "code")}
    command = [sys.executable, "-m", "shev_dash", "run", "--cycle", "cbd", "--dt", "0.01", "--json"]
    first = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600, check=True)
    assert "compiling the model for this machine" in first.stderr
    assert re.search(r"compiling: done in \d+\.\d s", first.stderr)
    kept = {path.name.split("-")[0] for path in (tmp_path / "code").rglob("*.nbi")}
    assert {"compiled.drive", "fuzzy.rule_strengths", "fuzzy.clipped_centroids", "optimum._costs_to_go_into",
            "optimum._best_moves_into"} <= kept, kept
    assert json.loads(first.stdout)["fuel_g"] > 0.0
    again = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600, check=True)
    assert "compiling" not in again.stderr
    assert json.loads(again.stdout)["fuel_g"] == json.loads(first.stdout)["fuel_g"]  # the same machine code, loaded
