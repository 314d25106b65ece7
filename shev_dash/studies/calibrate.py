"""Strategy calibration: optuna searches a strategy's tunable parameters for the lowest
figure (corrected fuel, say) under constraints on the others (SOC window, charge balance).

The search space is each strategy's own: the fields its parameters declare a `search`
range for (fuzzy membership position and widths, ECMS s0, SOC gain and engine-on cost,
thermostat band and power, power-follower settings), or the ranges given. optuna's TPE
sampler proposes parameter sets (ask), the sweeps' workers run them (the same
`run_point`), and each result is told back with its constraint violations
(`Trial.set_constraint`), which the sampler takes into account. The study lives in optuna's
storage (SQLite in the data directory by default, or any RDB URL), so a calibration run
again continues its study. The default parameters are run first as the baseline.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import math
from pathlib import Path
from typing import Callable

from sim_core.cache import digest
from sim_core.errors import InputError, ParameterError
from sim_core.params import Params, SECTIONS, field_of
from sim_core.paramspec import coerce_field
from sim_core.runspec import RunSpec

from .batch import OPTIMUM_INPUTS
from .cluster import Workers
from .design import Constraint
from .sweep import make_tasks, optimum_figures_of, run_point, run_setting

STUDY_FILE = "studies.db"


@dataclasses.dataclass(frozen=True)
class Dimension:
    key: str  # section.key
    low: float
    high: float
    integer: bool = False


def search_space(strategy: str, ranges: list[str] = ()) -> list[Dimension]:
    """The strategy's declared search ranges, with `section.key=low:high` replacing or adding."""
    from sim_core.strategies import get
    section = get(strategy).section
    dims: dict[str, Dimension] = {}
    if section:
        for f in dataclasses.fields(SECTIONS[section]):
            if f.metadata.get("search"):
                low, high = f.metadata["search"]
                dims[f"{section}.{f.name}"] = Dimension(f"{section}.{f.name}", float(low), float(high), f.type in ("int", int))
    for text in ranges:
        dotted, _, raw = text.partition("=")
        f = field_of(dotted.strip())
        try:
            low, high = (float(x) for x in raw.split(":"))
        except ValueError:
            raise ParameterError(dotted, f"a search range is section.key=low:high, got {text!r}") from None
        if not low < high:
            raise ParameterError(dotted, f"a search range needs low < high, got {low:g}:{high:g}")
        kind = f.type if isinstance(f.type, str) else f.type.__name__
        if kind not in ("int", "float"):
            raise ParameterError(dotted, f"is not a number ({kind}): only numeric parameters can be searched")
        for end in (low, high):  # both ends within the parameter's own bounds
            coerce_field(dotted.partition(".")[0], f, int(round(end)) if kind == "int" else end)
        dims[dotted.strip()] = Dimension(dotted.strip(), low, high, f.type in ("int", int))
    if not dims:
        raise ParameterError("strategy", f"{strategy!r} declares nothing to calibrate; give ranges with --space section.key=low:high")
    return list(dims.values())


def default_storage(data_dir: str | Path) -> str:
    folder = Path(data_dir)
    folder.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{folder / STUDY_FILE}"


def study_name(strategy: str, cycle_name: str, objective: str, constraints: list[Constraint], dims: list[Dimension],
               setting: dict) -> str:
    """The same question (strategy, objective, constraints, space, and the vehicle, cycle and
    run settings) gets the same study, so a calibration run again continues it."""
    key = digest(json.dumps({"strategy": strategy, "objective": objective, "constraints": [c.text for c in constraints],
                             "space": [dataclasses.astuple(d) for d in dims], **setting}, sort_keys=True))
    return f"{strategy}-{cycle_name}-{objective}-{key[:10]}"


def _feasible(trial) -> bool:
    return all(v <= 0.0 for v in trial.constraints.values())


def calibrate(workers: Workers, params: Params, spec: RunSpec, objective: str, constraints: list[Constraint], trials: int,
              storage: str, dims: list[Dimension], *, name: str | None = None, seed: int = 0, optimum: bool = True,
              on_trial: Callable[[dict], None] | None = None, should_stop: Callable[[], bool] | None = None) -> dict:
    """Calibrate `spec`'s strategy on its drive, the car `params` with the spec's changes: run
    the study up to `trials` finished trials; returns the baseline, the best feasible trial and
    the whole best parameter set (`best_params_full`, a Params); with `optimum`, also their
    gaps to the DP optimum and the share of the gap closed."""
    import optuna
    if spec.strategy is None:
        raise InputError("strategy", "a calibration tunes one strategy: name it")
    constraints = list({c.text: c for c in constraints}.values())  # one constraint given twice counts once
    base, drive = spec.params(params), spec.without_changes()  # the car carries the spec's changes
    name = name or study_name(spec.strategy, drive.cycle_name, objective, constraints, dims, run_setting(base, drive))
    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=min(10, max(1, trials // 4)))
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(study_name=name, storage=storage, sampler=sampler, direction="minimize",
                                load_if_exists=True)
    distributions = {d.key: (optuna.distributions.IntDistribution(int(d.low), int(d.high)) if d.integer
                             else optuna.distributions.FloatDistribution(d.low, d.high)) for d in dims}

    base_task = make_tasks(base, drive, [{}])[0]
    baseline = study.user_attrs.get("baseline")
    if baseline is None:
        value, violations, error, figures = _judge(workers.executor.submit(run_point, base_task).result(), objective,
                                                   constraints)
        if error:
            raise InputError("strategy", f"the baseline run failed: {error}")
        baseline = {"value": value, "constraints": violations,
                    **{key: figures.get(key) for key in OPTIMUM_INPUTS}}
        study.set_user_attr("baseline", baseline)
        defaults = {d.key: getattr(getattr(base, d.key.split(".")[0]), d.key.split(".")[1]) for d in dims}
        if all(d.low <= defaults[d.key] <= d.high for d in dims):
            study.enqueue_trial(defaults)  # the search starts from where the defaults stand

    def finished():
        return [t for t in study.get_trials(deepcopy=False) if t.state.is_finished()]

    in_flight: dict = {}
    while True:
        while len(in_flight) < workers.count and len(finished()) + len(in_flight) < trials and not (should_stop and should_stop()):
            trial = study.ask(distributions)
            try:
                base.with_overrides(trial.params)  # a pair the parameters refuse (soc_on >= soc_off) is not run
            except ParameterError as exc:
                trial.set_user_attr("error", str(exc))
                study.tell(trial, state=optuna.trial.TrialState.FAIL)
                continue
            task = make_tasks(base, drive, [dict(trial.params)])[0]
            in_flight[workers.executor.submit(run_point, task)] = trial
        if not in_flight:
            break
        done, _ = concurrent.futures.wait(in_flight, return_when=concurrent.futures.FIRST_COMPLETED)
        for future in done:
            trial = in_flight.pop(future)
            try:
                row = future.result()
            except Exception as exc:  # Dask gave up on the task
                row = {"error": f"{type(exc).__name__}: {exc}"}
            value, violations, error, figures = _judge(row, objective, constraints)
            if error or value is None:
                trial.set_user_attr("error", error or f"no {objective}")
                study.tell(trial, state=optuna.trial.TrialState.FAIL)
            else:
                trial.set_user_attr("figures", figures)
                for constraint, violation in zip(constraints, violations):
                    trial.set_constraint(constraint.text, violation)
                study.tell(trial, value)
            if on_trial is not None:
                on_trial({"number": trial.number, "value": value, "feasible": all(v <= 0 for v in violations),
                          "params": trial.params, "error": error, "trials": len(finished())})
    result = _result(study, base, baseline)
    if not optimum:
        return result
    if should_stop is not None and should_stop():
        return {**result, "optimum_error": "the calibration was stopped"}
    return {**result, **_gap_closed(workers, base_task, baseline, _trials(study)[2])}


def _gap_closed(workers: Workers, base_task, baseline: dict, best) -> dict:
    """The baseline's and the best trial's gaps to the DP optimum of the car and cycle from the
    same start to the same final SOC as each (`batch.optimum_figures`, two solves on the
    cluster, cached), and the share of the baseline's gap the calibration closed."""
    runs = {"baseline": baseline, "best": best.user_attrs.get("figures", {}) if best is not None else {}}
    runs = {name: {**run, "soc_initial": base_task.spec.soc0} for name, run in runs.items()
            if all(run.get(key) is not None for key in OPTIMUM_INPUTS)}
    solves = {name: workers.executor.submit(optimum_figures_of, base_task, run) for name, run in runs.items()}
    out: dict = {"baseline_gap_pct": None, "best_gap_pct": None, "gap_closed_pct": None}
    for name, future in solves.items():
        try:
            figures = future.result()
        except Exception as exc:  # the solve broke: the calibration stands
            figures = {"optimum_error": f"{type(exc).__name__}: {exc}"}
        if figures.get("optimum_error"):
            out.setdefault("optimum_error", f"{name}: {figures['optimum_error']}")
            continue
        out[f"{name}_optimum_fuel_g"] = figures["optimum_fuel_g"]
        out[f"{name}_gap_pct"] = figures["gap_to_optimum_pct"]
    base_gap, best_gap = out["baseline_gap_pct"], out["best_gap_pct"]
    if base_gap is not None and best_gap is not None and base_gap > 0:
        out["gap_closed_pct"] = 100.0 * (base_gap - best_gap) / base_gap
    return out


def _judge(row: dict, objective: str, constraints: list[Constraint]) -> tuple[float | None, list[float], str | None, dict]:
    """(objective value, violations, error, figures) of a finished point."""
    if row.get("error"):
        return None, [math.inf] * len(constraints), row["error"], {}
    figures = {k: v for k, v in row.items() if k != "point_id" and isinstance(v, (int, float)) and not isinstance(v, bool)}
    value = figures.get(objective)
    if value is None or not math.isfinite(value):
        return None, [math.inf] * len(constraints), f"{objective} is not a number in this run", figures
    return float(value), [c.violation(figures) for c in constraints], None, figures


def _trials(study) -> tuple[list, list, object]:
    """(the complete trials, the feasible ones, the best feasible one or None)."""
    import optuna
    complete = [t for t in study.get_trials(deepcopy=False) if t.state == optuna.trial.TrialState.COMPLETE]
    feasible = [t for t in complete if _feasible(t)]
    return complete, feasible, min(feasible, key=lambda t: t.value) if feasible else None


def _result(study, base: Params, baseline: dict) -> dict:
    complete, feasible, best = _trials(study)
    baseline_ok = all(v <= 0 for v in baseline["constraints"])
    return {
        "study": study.study_name,
        "trials": len([t for t in study.get_trials(deepcopy=False) if t.state.is_finished()]),
        "complete": len(complete),
        "feasible": len(feasible),
        "baseline_value": baseline["value"],
        "baseline_feasible": baseline_ok,
        "best_value": best.value if best else None,
        "best_trial": best.number if best else None,
        "best_params": dict(best.params) if best else None,
        "best_params_full": base.with_overrides(best.params) if best else None,
    }


def vehicle_file_text(params: Params) -> str:
    """A whole parameter set as a vehicle file that reads the same from any folder: relative
    file paths (maps, rule files) made absolute against the set's own folder."""
    from sim_core.params import dump_toml, path_keys
    changes = {}
    for dotted in path_keys():
        section, key = dotted.split(".")
        value = getattr(getattr(params, section), key)
        if value and not Path(value).is_absolute():
            changes[dotted] = str((Path(params.base_dir) / value).resolve())
    return dump_toml(params.with_overrides(changes) if changes else params)
