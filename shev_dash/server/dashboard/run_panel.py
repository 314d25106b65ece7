"""The Run tab (the next run's settings and the run's actions, and under them the Logs folder:
the current run's log in three formats, the run history), and the line saying who drives."""

from __future__ import annotations

from sim_core.blocks.battery import check_soc
from sim_core.blocks.thermal import STARTS
from sim_core.errors import InputError
from sim_core.runspec import RunSpec
from sim_core.simulator import DRIVER_MODES
from sim_core.strategies import names as strategy_names

from .setting import Setting

TIME_SCALES = ("0.1", "0.25", "0.5", "1", "2", "5", "10", "max")
NO_CYCLE = "(none)"
RUN_ACTIONS = ("Start", "Pause", "Resume", "Stop", "Reset")


def _is_soc(value) -> bool:
    try:
        check_soc(value)
    except InputError:
        return False
    return True


class RunPanel:
    def __init__(self, dash):
        self.dash = dash

    def build_driver_line(self, gui) -> None:
        """Who drives, over the controls' tabs."""
        self.driver_text = gui.add_markdown("**Driver:** nobody holds the pedals")

    def build(self, gui) -> None:
        dash, spec, car = self.dash, self.dash.rig.runner.spec, self.dash.rig.runner.params
        self.mode_in = gui.add_dropdown("Driver mode", ("manual", "pi", "assist"), initial_value=spec.driver)
        self.cycle_in = gui.add_dropdown("Cycle", (NO_CYCLE,) + dash.cycle_names(), initial_value=spec.cycle_name or NO_CYCLE)
        self.strategy_in = gui.add_dropdown("Strategy", strategy_names(), initial_value=car.controller.strategy)
        self.soc_in = gui.add_number("Initial SOC", spec.soc0, min=0.0, max=1.0, step=0.01)
        self.start_in = gui.add_dropdown("Start", STARTS, initial_value=car.environment.start,
                                         hint="warm: the engine at its thermostat; cold: engine and pack at the air's temperature")
        self.scale_in = gui.add_dropdown("Time scale", TIME_SCALES, initial_value="1")
        # what the next Start uses: only the driver changes it, each value checked against its list
        self.settings = {setting.handle.label: setting for setting in (
            Setting(dash, self.mode_in, spec.driver, lambda v: v in DRIVER_MODES),
            Setting(dash, self.cycle_in, spec.cycle_name or NO_CYCLE, lambda v: v == NO_CYCLE or v in dash.cycle_names()),
            Setting(dash, self.strategy_in, car.controller.strategy, lambda v: v in strategy_names()),
            Setting(dash, self.soc_in, spec.soc0, _is_soc),
            Setting(dash, self.start_in, car.environment.start, lambda v: v in STARTS),
            Setting(dash, self.scale_in, "1", lambda v: v in TIME_SCALES))}
        self._actions(gui.add_button_group("Run", RUN_ACTIONS))
        with gui.add_folder("Logs"):
            self.log_links = gui.add_markdown(self.log_markdown())

    def connect(self, client) -> None:
        self.cycle_in.options = (NO_CYCLE,) + self.dash.cycle_names()  # uploads made since

    def setting(self, handle):
        """What the next Start uses for this run setting (the last accepted value)."""
        return self.settings[handle.label].value

    def spec(self) -> RunSpec:
        """The run the settings ask for."""
        cycle, scale = self.setting(self.cycle_in), self.setting(self.scale_in)
        return RunSpec(cycle=None if cycle == NO_CYCLE else cycle, strategy=self.setting(self.strategy_in),
                       driver=self.setting(self.mode_in), soc0=float(self.setting(self.soc_in)),
                       start=self.setting(self.start_in), time_scale="max" if scale == "max" else float(scale))

    def start(self) -> None:
        self.dash.rig.start(self.spec())
        self.log_links.content = self.log_markdown()

    def _actions(self, group) -> None:
        rig = self.dash.rig
        actions = {"Start": self.start, **{name: (lambda name=name: rig.control(name.lower())) for name in RUN_ACTIONS[1:]}}

        async def clicked(event) -> None:
            action = actions.get(group.value)
            if action is not None and self.dash.allowed(event.client):
                self.dash.guarded(event.client, action)

        group.on_click(clicked)

    def log_markdown(self) -> str:
        api_url = self.dash.api_url
        if not api_url:
            return "Logs: start shev-dash with its API (`shev-dash serve`) to download them."
        run_id = self.dash.rig.runner.run_id
        links = " · ".join(f"[{fmt.upper()}]({api_url}/api/runs/{run_id}/log?format={fmt})" for fmt in ("csv", "parquet", "mf4"))
        current = f"Current run `{run_id}`: {links}" if run_id else "No run started yet."
        return f"{current}\n\nPast runs: [run history]({api_url}/)"
