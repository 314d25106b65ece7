"""The rig: what every front end does to the car and its records, written once.

The API's routes and the dashboard's callbacks are thin: they check who asks and turn a
request or a widget's value into one call here. The rig holds the runner (`live.runner.Runner`:
in this process or on its board), the run store, the cycle library, the batch jobs and the
studies, and decides what a use case means: a run's air temperature and start are the car's
state (they stay for the runs that follow), a file path never comes from the network, a
batch run or a study is checked whole before it is queued.
"""

from __future__ import annotations

from dataclasses import replace

from sim_core.errors import InputError
from sim_core.params import Params, load_params, refuse_paths
from sim_core.runspec import RunSpec
from sim_core.simulator import check_control_step

from ..io.library import CycleLibrary
from ..io.store import RunStore
from ..live.runner import ACTIVE, Runner

MAX_QUEUED_SIM_S = 6 * 3600  # a batch run's, or a study point's, simulated time at most
MAX_STUDY_POINTS = 5000
MAX_TRIALS = 2000
CAR_STATE = ("ambient_c", "start")  # run settings that are the car's state: they stay for the runs after


class Rig:
    def __init__(self, runner: Runner, store: RunStore | None = None, library: CycleLibrary | None = None, jobs=None,
                 studies=None, start_hub: bool = True):
        """`store`: the run history (default the runner's); `library`: the cycles a client may
        name (default the store's `cycles/`; without a store, the built-in ones); `jobs`: the
        batch jobs (`studies.batch_jobs.BatchJobs`, default one worker on the store); `studies`:
        the sweeps and calibrations (`studies.study_jobs.StudyJobs`, default in the store's
        `studies/`). Without a store there are neither. `measure`: the instrument panel's use
        cases (`service.measurement`), its hub following the recorder (`start_hub`: in a thread)."""
        store = store if store is not None else runner.store
        if store is not None:
            from ..studies.batch_jobs import BatchJobs
            from ..studies.study_jobs import StudyJobs
            library = library if library is not None else CycleLibrary(store.root / "cycles")
            jobs = jobs if jobs is not None else BatchJobs(store)
            studies = studies if studies is not None else StudyJobs(store.root / "studies")
        self.runner, self.store, self.library, self.jobs, self.studies = runner, store, library, jobs, studies
        if runner.cycles is None and library is not None:
            runner.cycles = library  # the names a client starts a run with are this library's
        from .measurement import Measurement
        self.measure = Measurement(self, store.root if store is not None else None, start_hub=start_hub)

    def shutdown(self) -> None:
        """End the measurement hub, the batch jobs and the studies (their workers and cluster)."""
        self.measure.shutdown()
        for manager in (self.jobs, self.studies):
            if manager is not None:
                manager.shutdown()

    # ----- runs ---------------------------------------------------------------------------------

    def start(self, spec: RunSpec) -> str | None:
        """Start a paced run of `spec`: its cycle by a name the library knows; its air and start,
        where it gives them, become the car's before the run (they stay for the runs after)."""
        runner = self.runner
        if spec.cycle is not None and self.library is not None:
            self.library.path(spec.cycle_name)
        state = {f"environment.{name}": getattr(spec, name) for name in CAR_STATE if getattr(spec, name) is not None}
        if state and runner.status not in ACTIVE:
            runner.load_params(runner.base_params.with_overrides(state))
        run_id = runner.start(replace(spec, ambient_c=None, start=None))
        if run_id is not None and self.store is not None:  # its exports compute the calculated signals it started with
            self.store.keep_calculated(run_id, self.measure.calculated_definitions())
        return run_id

    def control(self, action: str) -> None:
        """pause, resume, stop or reset the run."""
        actions = {"pause": self.runner.pause, "resume": self.runner.resume, "stop": self.runner.stop,
                   "reset": self.runner.reset}
        if action not in actions:
            raise InputError("action", f"must be one of {', '.join(actions)}, got {action!r}")
        actions[action]()

    def set_pedals(self, accelerator, brake, source: str) -> None:
        self.runner.set_pedals(accelerator, brake, source=source)

    def set_time_scale(self, value) -> float:
        return self.runner.set_time_scale(value)

    # ----- the car's parameters -----------------------------------------------------------------

    def tune(self, changes: dict, source: str = "api") -> list[str]:
        """Live parameters changed by `section.key`, each checked by its declaration, none a file
        path; returns the keys applied. The change log names `source` (who changed them)."""
        if not isinstance(changes, dict) or not changes:
            raise InputError("params", "give at least one section.key: value")
        refuse_paths(changes)
        return self.runner.set_params(changes, source)

    def load_params(self, new: Params, source: str = "api") -> None:
        """A whole parameter set from the network (an upload, a data set): no file path in it
        that the live car does not already have; during a run, its live parameters only."""
        refuse_paths(new, self.runner.params)
        self.runner.load_params(new, source)

    def best_file(self, study_id: str):
        """A finished calibration's best parameter set's file, or None."""
        if self.studies is None:
            return None
        return self.studies.best_file(study_id)

    def load_best(self, study_id: str, source: str = "api") -> Params:
        """A finished calibration's best parameter set into the live car; returns it."""
        if self.studies is None:
            raise InputError("study_id", "no studies on this server")
        path = self.studies.best_file(study_id)
        if not path.exists():
            raise InputError("study_id", f"study {study_id} has no best parameter set")
        best = load_params(path)
        self.runner.load_params(best, source)
        return best

    def calibrations(self) -> list[dict]:
        """Finished calibrations with a best parameter set, newest first."""
        if self.studies is None:
            return []
        return [s for s in self.studies.list() if s["kind"] == "calibration" and s["status"] == "done"
                and (s["result"] or {}).get("best_value") is not None]

    # ----- batch runs and studies ------------------------------------------------------------------

    def checked(self, spec: RunSpec) -> tuple[Params, RunSpec]:
        """A batch run's or a study's car (the live car's base with the spec's changes) and its
        spec with the cycle loaded, checked whole now, not in a worker: the cycle's name, the
        simulated time, the overrides (no file path), the control period against the plant step."""
        cycle = self.library.load(spec.cycle_name)
        if cycle.duration_s * spec.repeat > MAX_QUEUED_SIM_S:
            raise InputError("repeat", f"the run would simulate {cycle.duration_s * spec.repeat:.0f} s; "
                                       f"the limit is {MAX_QUEUED_SIM_S} s")
        refuse_paths(dict(spec.overrides))
        base = self.runner.base_params
        check_control_step(spec.params(base).controller.step_s, spec.dt_s)
        return base, replace(spec, cycle=cycle)

    def submit_batch(self, spec: RunSpec, optimum: bool) -> dict:
        """Queue a batch run of `spec` (PI driver, as fast as possible) on the live car's base."""
        from sim_core.strategies import registry
        if self.jobs is None:
            raise InputError("batch", "this server runs no batch jobs")
        base, loaded = self.checked(spec)
        request = {**spec.settings(), "strategy": spec.params(base).controller.strategy, "optimum": optimum}
        request.pop("kernel", None)
        work = {"spec": loaded, "vehicle": {"params": base.to_dict(), "base_dir": base.base_dir}, "optimum": optimum,
                "strategy_files": registry.file_refs()}
        return self.jobs.submit(request, work)

    def submit_sweep(self, spec: RunSpec, vary: dict[str, str], strategies: list[str], request: dict, *, design: str = "grid",
                     points: int = 20, seed: int = 0, optimum: bool = False) -> dict:
        """Queue a sweep of `spec` on the live car's base: `vary` by `section.key` (a list
        `a,b,c` or a range `start:stop:count`), crossed with `strategies` (default the car's);
        its points counted (at most MAX_STUDY_POINTS) and checked before it is queued."""
        from ..studies.design import design_points, parse_variation
        base, loaded = self.checked(spec)
        variations = []
        for key, text in vary.items():
            if not text:
                raise InputError(key, "give at least one value")
            variations.append(parse_variation(f"{key}={text}"))
            if key == "controller.step_s":  # each control period must hold whole plant steps, as the runs check
                if design == "random" and variations[-1].span is not None:
                    raise InputError(key, "a control period is varied by a list of whole multiples of the plant step")
                for step_s in variations[-1].grid_values():
                    check_control_step(step_s, spec.dt_s)
        if self.studies is None:
            raise InputError("sweep", "this server runs no studies")
        names = strategies or [spec.params(base).controller.strategy]
        total = len(design_points(variations, names, design, points, seed, limit=MAX_STUDY_POINTS))
        options = {"design": design, "count": points, "seed": seed, "optimum": optimum}
        return self.studies.submit("sweep", request, total, ("sweep", base, loaded, variations, names, options))

    def submit_calibration(self, spec: RunSpec, objective: str, constraints: list[str], trials: int, space: list[str],
                           request: dict, *, seed: int = 0, optimum: bool = True) -> dict:
        """Queue a calibration of `spec`'s strategy on the live car's base: `objective` and
        `constraints` over a run's figures, `space` (`section.key=low:high`) adding to or
        replacing the strategy's own ranges; checked before it is queued."""
        from ..studies.calibrate import search_space
        from ..studies.design import parse_constraint
        from ..studies.sweep import figure_keys
        if self.studies is None:
            raise InputError("calibration", "this server runs no studies")
        base, loaded = self.checked(spec)
        keys = figure_keys()
        if objective not in keys:
            raise InputError("objective", f"unknown figure {objective!r} (known: {', '.join(sorted(keys))})")
        parsed = [parse_constraint(text, keys) for text in constraints]
        dims = search_space(spec.strategy, space)
        options = {"seed": seed, "optimum": optimum}
        return self.studies.submit("calibration", request, trials, ("calibration", base, loaded, objective, parsed, dims,
                                                                    options))
