"""The Tune tab of the controls: a slider per live parameter the tab offers, by group, each with its
label and range from its parameter's declaration (`paramspec.slider`); each strategy brings
its own (the registry); the regen table's sliders follow the vehicle's speed axis. A value
typed into a slider's box reaches the car only when committed (web/dashboard.js); one the
car refuses is put back with the reason. The whole parameter set is saved or loaded as TOML."""

from __future__ import annotations

from sim_core.errors import InputError, toml_of
from sim_core.params import dump_toml, field_of, params_from_dict
from sim_core.paramspec import Slider, slider
from sim_core.strategies import strategies

from ...mc.tunables import change_of, value_of

TUNING = (
    ("Driver", ("driver.kp_per_mps", "driver.ki_per_m")),
    ("Vehicle", ("vehicle.mass_kg", "vehicle.drag_coefficient", "vehicle.grade_offset_pct", "vehicle.accessory_power_w")),
    ("Battery and APU", ("battery.temperature_c", "controller.apu_power_max_w", "controller.regen_soc_max")),
    ("Air", ("environment.ambient_c",)),
)
REGEN_GROUP = "Regen share alpha(v)"


def regen_sliders(params) -> tuple[Slider, ...]:
    """One slider per point of the vehicle's regen table above standstill, labelled with its speed."""
    table = field_of("controller.regen_fraction")
    return tuple(slider(f"controller.regen_fraction[{i}]", table, label=f"at {speed_kmh:g} km/h")
                 for i, speed_kmh in enumerate(params.controller.regen_speed_kmh) if i > 0)


def tuning_groups(params) -> tuple[tuple[str, tuple[Slider, ...]], ...]:
    """The sliders of the Tune folder for the car `params`: driver, strategies, vehicle, regen table, battery and APU."""
    fixed = [(group, tuple(slider(key, field_of(key)) for key in keys)) for group, keys in TUNING]
    strategy_rows = tuple(t for info in strategies() for t in info.tuning)
    return (fixed[0], ("Strategy", strategy_rows), fixed[1], (REGEN_GROUP, regen_sliders(params)), *fixed[2:])


class TunePanel:
    def __init__(self, dash):
        self.dash = dash
        self.tuners: dict[str, object] = {}

    def build(self, gui) -> None:
        params = self.dash.rig.runner.params
        for group, rows in tuning_groups(params):
            with gui.add_folder(group, expand_by_default=group == "Driver") as folder:
                self._add_sliders(gui, rows)
            if group == REGEN_GROUP:
                self.regen_folder, self.regen_axis = folder, params.controller.regen_speed_kmh
        gui.add_markdown("Every other live parameter: the instrument panel's **Tune** tab.")
        save = gui.add_button("Download parameter set (TOML)")
        save.on_click(self._save_params)
        load = gui.add_upload_button("Load parameter set (TOML)", mime_type=".toml")
        load.on_upload(self.load_params)

    def param_value(self, key: str) -> float:
        return value_of(self.dash.rig.runner.params, key)

    def change(self, key: str, value: float) -> dict:
        return change_of(self.dash.rig.runner.params, key, value)

    def _add_sliders(self, gui, rows: tuple[Slider, ...]) -> None:
        for s in rows:
            self._tuner(gui.add_slider(s.label, s.low, s.high, s.step, self.param_value(s.key)), s.key)

    def show_params(self) -> None:
        """The sliders after a whole parameter set was loaded: the regen table's rebuilt when its
        speed axis changed (another vehicle file), every slider showing its loaded value."""
        params = self.dash.rig.runner.params
        if params.controller.regen_speed_kmh != self.regen_axis:
            for key in [k for k in self.tuners if k.startswith("controller.regen_fraction[")]:
                self.tuners.pop(key).remove()
            with self.regen_folder:
                self._add_sliders(self.dash.server.gui, regen_sliders(params))
            self.regen_axis = params.controller.regen_speed_kmh
        for key, handle in self.tuners.items():  # (the callbacks see no change)
            handle.value = self.param_value(key)

    def _tuner(self, handle, key: str) -> None:
        self.tuners[key] = handle

        async def changed(event) -> None:
            value = float(handle.value)
            current = self.param_value(key)
            if value == current or event.client is None:  # (as for run settings: the server's own assignment)
                return
            if not self.dash.allowed(event.client):
                handle.value = current  # a watcher changes nothing shared
                return
            try:
                self.dash.rig.tune(self.change(key, value), self.dash.who(event.client))
            except InputError as exc:  # refused: the box shows the car's value again, and says why
                handle.value = current
                event.client.add_notification("Rejected", str(exc), color="red")

        handle.on_update(changed)

    async def _save_params(self, event) -> None:
        if event.client is not None:
            event.client.send_file_download("shev_params.toml", dump_toml(self.dash.rig.runner.params).encode())

    async def load_params(self, event) -> None:
        client = event.client
        if not self.dash.allowed(client):
            return
        upload = event.target.value
        try:
            self.dash.rig.load_params(params_from_dict(toml_of(upload.content.decode(), upload.name)), self.dash.who(client))
        except UnicodeDecodeError as exc:
            client.add_notification("Rejected", f"not a TOML parameter file: {exc}", color="red")
            return
        except InputError as exc:  # a bad file, or a file path in it (never from the network)
            client.add_notification("Rejected", str(exc), color="red")
            return
        self.show_params()
        client.add_notification("Parameters loaded", upload.name, color="green")
