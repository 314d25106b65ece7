"""Design sweeps: one cycle run per point, one Parquet row per point.

The points run on `cluster.Workers`: threads of this process (the compiled kernel releases
the interpreter lock), a private Dask cluster of this machine's cores (TLS on the loopback) or
an existing cluster (`dask scheduler` / `dask worker`), where a worker that dies has its points
run again elsewhere. A point whose run fails
(a bad parameter pair, a battery that cannot deliver) gets its reason in the `error` column
and the sweep goes on.

The table is rewritten whole, to a temporary name and renamed, every few seconds and at the
end: whatever stops the sweep, the file holds every point finished before the last save, and
a sweep run again skips the points it holds (by a hash of each point's values, vehicle,
cycle and run settings).
"""

from __future__ import annotations

import concurrent.futures
import io
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterable

from sim_core.cache import write_atomically
from sim_core.errors import InputError, ParameterError
from sim_core.runspec import RunSpec
from sim_core.simulator import LEDGER_ITEMS

from .cluster import Workers
from .design import Variation, design_points, point_id

SAVE_EVERY_S = 5.0
FIGURES = ("fuel_g", "fuel_l_per_100km", "fuel_corrected_g", "fuel_corrected_l_per_100km", "distance_km",
           "soc_initial", "soc_final", "soc_min", "soc_max", "speed_error_rms_kmh", "speed_error_max_kmh",
           "engine_starts", "apu_energy_kwh", "regen_energy_kwh", "energy_balance_error_pct", "battery_temperature_mean_c",
           "battery_temperature_final_c", "engine_coolant_final_c", "sim_time_s", "wall_time_s")
OPTIMUM_FIGURES = ("optimum_fuel_g", "gap_to_optimum_pct", "optimum_error")


def figure_keys() -> set[str]:
    """The names a row's figures go by (what constraints and objectives may use)."""
    return set(FIGURES) | {f"energy_kwh.{k}" for k in LEDGER_ITEMS} | {"soc_swing"}


def figures_of(summary: dict) -> dict:
    """A run summary's numbers, flat: the ledger as `energy_kwh.<item>`, and the SOC swing."""
    out = {key: summary.get(key) for key in FIGURES}
    out.update((f"energy_kwh.{k}", summary["energy_kwh"].get(k)) for k in LEDGER_ITEMS)
    out["soc_swing"] = summary["soc_max"] - summary["soc_min"]
    return out


@dataclass(frozen=True)
class PointTask:
    """One point of a study, as a Dask worker runs it: its id, its values (`section.key`), the
    whole car it changes (as a dict, and the folder its map files are named from), the run's
    spec (its cycle as a `Cycle`), and whether it also gets its gap to the DP optimum."""
    point_id: str
    values: dict
    vehicle: dict
    base_dir: str
    spec: RunSpec
    optimum: bool = False

    def params(self):
        """The car of the point: the vehicle with the point's values (the spec's changes are
        the run's)."""
        from sim_core.params import params_from_dict
        return params_from_dict(self.vehicle, base_dir=self.base_dir).with_overrides(self.values)


def run_point(task: PointTask) -> dict:
    """One point, on a worker: the run's figures, or the reason it failed."""
    from .batch import optimum_figures, run_batch
    row = {"point_id": task.point_id, **task.values, "error": None}
    started = time.perf_counter()
    try:
        params = task.params()
        # in one call of the kernel: a thread that returns from it takes the interpreter lock
        # again, waiting up to 5 ms on a thread busy in Python (another point's set-up)
        summary = run_batch(task.spec, params, chunk_s=math.inf)
        row.update(figures_of(summary))
    except InputError as exc:
        row["error"] = str(exc)
    except Exception as exc:  # the model stopped (ModelError) or broke: the point fails, the sweep goes on
        row["error"] = f"{type(exc).__name__}: {exc}"
    if task.optimum and row["error"] is None:
        row.update(optimum_figures(task.spec.params(params), task.spec.drive(), row))
    row["worker_s"] = time.perf_counter() - started
    return row


def optimum_figures_of(task: PointTask, run: dict) -> dict:
    """`batch.optimum_figures` for a run of a task's car on its cycle (a run's `fuel_g`,
    `soc_initial` and `soc_final`), on a worker; any cycle length."""
    from .batch import optimum_figures
    return optimum_figures(task.spec.params(task.params()), task.spec.drive(), run, max_duration_s=math.inf)


def check_study_path(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix.lower() != ".parquet":
        raise ParameterError("out", f"a study is written as .parquet, got {path.name!r}")
    return path


class StudyTable:
    """The rows of a study and their Parquet file (rewritten atomically)."""

    def __init__(self, path: str | Path, columns: Iterable[str] = ()):
        self.path = check_study_path(path)
        self.rows: list[dict] = []
        self.columns = list(columns)
        if self.path.exists():
            import pyarrow.parquet as pq
            try:
                self.rows = pq.read_table(self.path).to_pylist()
            except Exception as exc:  # pyarrow's errors: a file that is not a study is not overwritten
                raise ParameterError("out", f"cannot read the existing study {self.path}: {exc}") from None
        self._saved_at = time.monotonic()

    def done_ids(self) -> set[str]:
        """Points finished without error (a failed point is run again on resume)."""
        return {r["point_id"] for r in self.rows if r.get("error") is None}

    def add(self, row: dict) -> None:
        self.rows = [r for r in self.rows if r["point_id"] != row["point_id"]] + [row]
        if time.monotonic() - self._saved_at >= SAVE_EVERY_S:
            self.save()

    def save(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq
        names = list(dict.fromkeys([*self.columns, *(k for r in self.rows for k in r)]))
        columns = {name: [r.get(name) for r in self.rows] for name in names}
        table = pa.table({name: _column(values) for name, values in columns.items()})
        buffer = io.BytesIO()
        pq.write_table(table, buffer)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_atomically(self.path, buffer.getvalue())
        self._saved_at = time.monotonic()


def _column(values: list):
    """A column of one type: numbers as float64 (ints stay ints), text as strings, all-null as string."""
    import pyarrow as pa
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, pa.int64())
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    return pa.array([None if v is None else (v if isinstance(v, str) else json.dumps(v)) for v in values], pa.string())


def run_setting(params, spec: RunSpec) -> dict:
    """Everything a point's result depends on besides its own values: the car with the
    spec's changes, the cycle driven and the run's settings."""
    cycle = replace(spec, repeat=1).drive()
    return {"vehicle": spec.params(params).to_dict(),
            "cycle": [cycle.name, list(cycle.time_s), list(cycle.speed_kmh), list(cycle.grade_pct)],
            "repeat": spec.repeat, "soc0": spec.soc0, "dt_s": spec.dt_s, "kernel": spec.kernel}


def make_tasks(params, spec: RunSpec, points: list[dict], *, optimum: bool = False) -> list[PointTask]:
    """One task per point of `spec` on the car `params`, each naming its point's identity; with
    `optimum`, each point also gets its gap to the DP optimum (and a point found without one
    runs again). The tasks carry the cycle itself, driven with its repeats."""
    setting = run_setting(params, spec)
    if optimum:
        setting["optimum"] = True
    whole = replace(spec, cycle=spec.drive(), repeat=1)
    vehicle = params.to_dict()
    return [PointTask(point_id(values, setting), values, vehicle, params.base_dir, whole, optimum) for values in points]


def run_sweep(workers: Workers, params, spec: RunSpec, variations: list[Variation], strategies: list[str],
              out: str | Path, *, design: str = "grid", count: int = 0, seed: int = 0, optimum: bool = False,
              on_row: Callable[[dict, int, int], None] | None = None, should_stop: Callable[[], bool] | None = None) -> dict:
    """Run the points of `spec` on the car `params` not yet in `out` on `workers`;
    `on_row(row, done, total)` after each. With `optimum`, every row also has the DP optimum
    and the point's gap to it. Returns {points, skipped, ran, failed, out}."""
    points = design_points(variations, strategies, design, count, seed)
    tasks = make_tasks(params, spec, points, optimum=optimum)
    table = StudyTable(out, columns=["point_id", *(v.key for v in variations), "controller.strategy", *FIGURES,
                                     *(OPTIMUM_FIGURES if optimum else ()), "error"])
    done = table.done_ids()
    todo = [t for t in tasks if t.point_id not in done]
    skipped = len(tasks) - len(todo)
    failed = 0
    task_of = {workers.executor.submit(run_point, task): task for task in todo}
    finished = skipped
    try:
        for future in concurrent.futures.as_completed(task_of):
            try:
                row = future.result()
            except Exception as exc:  # Dask gave up on the task (a worker died on it too often)
                task = task_of[future]
                row = {"point_id": task.point_id, **task.values, "error": f"{type(exc).__name__}: {exc}"}
            failed += row["error"] is not None
            finished += 1
            table.add(row)
            if on_row is not None:
                on_row(row, finished, len(tasks))
            if should_stop is not None and should_stop():
                for future in task_of:
                    future.cancel()
                break
    finally:
        table.save()
    return {"points": len(tasks), "skipped": skipped, "ran": finished - skipped, "failed": failed, "out": str(out)}
