"""A browser's own tabs beside its instruments (ControlDesk's variable browser, layout manager
and calibration list): Signals (find any signal, put it on a plot or a display, define a
calculated one), Layout (title, window, range, signals of a plot; the XY engine plot; the layout
saved, loaded, deleted, downloaded, imported) and Tune (find any live parameter, set it, pin it;
the change log; a bookmark). What a browser shows is its own, a watcher's too; what changes
the rig (a parameter, a saved layout, a calculated signal, a bookmark) is the driver's, through
the rig's service, as the API's routes do it."""

from __future__ import annotations

import html
import json
import math

from sim_core.errors import InputError

from ...mc import layouts as lay
from ...mc.tunables import change_of, find, tunables, value_of

NEW_PLOT = "(a new plot)"
NOTHING = "(nothing found)"
PINNED_MAX = 8
CHANGES_SHOWN = 8


def _options(names) -> tuple[str, ...]:
    return tuple(names) or (NOTHING,)


class BrowserTabs:
    """One browser's Signals, Plots and Tune tabs, in its floating instrument panel."""

    def __init__(self, dash, client, panel):
        self.dash, self.client = dash, client
        self.pinned: dict[str, tuple] = {}
        gui = client.gui
        with panel.add_tab("Signals"):
            self._signals_tab(gui)
        with panel.add_tab("Layout"):
            self._plots_tab(gui)
        with panel.add_tab("Tune"):
            self._tune_tab(gui)
        self.show_layout_choices()

    # ----- what this browser shows -------------------------------------------------------------

    @property
    def layout(self) -> lay.Layout:
        return self.dash.instruments.layout_of(self.client.client_id)

    def _show(self, layout: lay.Layout, missing=()) -> None:
        self.dash.instruments.show_layout(self.client, layout)
        self.show_layout_choices()
        if missing:
            self.client.add_notification("Not on this rig", ", ".join(missing), color="yellow")

    def _edit(self, change) -> None:
        try:
            layout, missing = lay.edited(self.layout, self.dash.rig.measure.units(), change)
        except InputError as exc:
            self.client.add_notification("Rejected", str(exc), color="red")
            return
        self._show(layout, missing)

    def show_layout_choices(self) -> None:
        titles = tuple(f"{k + 1}. {p.title or ', '.join(p.signals)}"[:60] for k, p in enumerate(self.layout.plots))
        self.target_in.options = (NEW_PLOT, *titles)
        self.plot_in.options = _options(titles)
        self._show_plot()

    def _plot_index(self, handle) -> int | None:
        number, dot, _ = str(handle.value).partition(".")
        return int(number) - 1 if dot and number.isdigit() and int(number) - 1 < len(self.layout.plots) else None

    # ----- Signals -----------------------------------------------------------------------------

    def _signals_tab(self, gui) -> None:
        self.search_in = gui.add_text("Find a signal", "", hint="words of its name, unit or description: soc, ocv, W")
        self.found_in = gui.add_dropdown("Signal", self._found(""))
        self.about = gui.add_markdown("")
        self.target_in = gui.add_dropdown("Plot", (NEW_PLOT,))
        put = gui.add_button("Put it on the plot")
        display = gui.add_button("Show it as a display")
        with gui.add_folder("Calculated signal", expand_by_default=False):
            self.calc_name = gui.add_text("Name", "", hint="letters, digits and _")
            self.calc_expression = gui.add_text("Expression", "", hint="e.g. battery_voltage_v * battery_current_a")
            self.calc_unit = gui.add_text("Unit", "")
            define = gui.add_button("Define it")
            remove = gui.add_button("Remove the chosen one", hint="the calculated signal chosen above")
        self.search_in.on_update(self._searched)
        self.found_in.on_update(self._chosen)
        put.on_click(self._put_on_plot)
        display.on_click(self._put_on_display)
        define.on_click(self._define)
        remove.on_click(self._remove)
        self._describe()

    def _found(self, text: str) -> tuple[str, ...]:
        return _options(v.name for v in self.dash.rig.measure.variables(text)[:80])

    async def _searched(self, event) -> None:
        self.found_in.options = self._found(self.search_in.value)
        self._describe()

    async def _chosen(self, event) -> None:
        self._describe()

    def _describe(self) -> None:
        name = self.found_in.value
        variable = next((v for v in self.dash.rig.measure.variables() if v.name == name), None)
        if variable is None:
            self.about.content = "Nothing matches: try fewer words."
            return
        extra = f" · `{variable.expression}`" if variable.expression else ""
        self.about.content = f"**{variable.name}** [{variable.unit}], {variable.kind}: {variable.description}{extra}"

    def _signal(self) -> str | None:
        name = self.found_in.value
        return None if name == NOTHING else name

    async def _put_on_plot(self, event) -> None:
        name, plot = self._signal(), self._plot_index(self.target_in)
        if name is not None:
            self._edit(lambda data: lay.with_signal(data, plot, name))

    async def _put_on_display(self, event) -> None:
        name = self._signal()
        if name is not None:
            self._edit(lambda data: lay.with_display(data, name))

    async def _define(self, event) -> None:
        if self.dash.allowed(self.client):
            name = self.calc_name.value.strip()
            self.dash.guarded(self.client, lambda: self._defined(name))

    def _defined(self, name: str) -> None:
        self.dash.rig.measure.put_calculated(name, self.calc_expression.value, self.calc_unit.value.strip())
        self.search_in.value = name
        self.found_in.options = self._found(name)
        self.found_in.value = name
        self._describe()

    async def _remove(self, event) -> None:
        name = self._signal()
        if self.dash.allowed(self.client) and name is not None:
            def removed() -> None:
                self.dash.rig.measure.remove_calculated(name)
                self.found_in.options = self._found(self.search_in.value)
                self._describe()
            self.dash.guarded(self.client, removed)

    # ----- Plots and layouts -------------------------------------------------------------------

    def _plots_tab(self, gui) -> None:
        self.plot_in = gui.add_dropdown("Plot", (NOTHING,))
        self.title_in = gui.add_text("Title", "")
        self.window_in = gui.add_slider("Window (s)", lay.WINDOW_MIN_S, lay.WINDOW_MAX_S, 10.0, 60.0)
        self.auto_in = gui.add_checkbox("Automatic y range", True)
        self.low_in = gui.add_number("y from", 0.0, step=0.01)
        self.high_in = gui.add_number("y to", 1.0, step=0.01)
        apply = gui.add_button("Apply to the plot", hint="title, window and y range (of its first axis)")
        self.off_in = gui.add_dropdown("Signal on it", (NOTHING,))
        take_off = gui.add_button_group("", ("Take it off", "Remove the plot"))
        engine = gui.add_button("Add the engine's operating points (XY, on its fuel map)")
        with gui.add_folder("Layout", expand_by_default=True):
            self.layout_text = gui.add_markdown("")
            self.layouts_in = gui.add_dropdown("Saved layouts", (lay.DEFAULT,))
            load = gui.add_button_group("", ("Load", "Delete"))
            self.layout_name = gui.add_text("Save as", "", hint="1-40 letters, digits, - or _")
            save = gui.add_button("Save this layout")
            download = gui.add_button("Download it (JSON)")
            upload = gui.add_upload_button("Import a layout (JSON)", mime_type=".json")
        self.plot_in.on_update(lambda _: self._show_plot())
        apply.on_click(self._apply_plot)
        take_off.on_click(self._take_off)
        engine.on_click(lambda _: self._edit(lay.with_engine_plot))
        load.on_click(self._load_or_delete)
        save.on_click(self._save)
        download.on_click(self._download)
        upload.on_upload(self._import)

    def _show_plot(self) -> None:
        k = self._plot_index(self.plot_in)
        layout = self.layout
        self.layout_text.content = f"This browser shows **{html.escape(layout.name)}**" + \
            (" (changed since)" if self._changed_since() else "")
        try:
            names = self.dash.rig.measure.layout_names()
        except InputError:
            names = []
        self.layouts_in.options = (lay.DEFAULT, *[n for n in names if n != lay.DEFAULT])
        if k is None:
            self.off_in.options = (NOTHING,)
            return
        plot = layout.plots[k]
        self.title_in.value, self.window_in.value = plot.title, plot.window_s
        self.off_in.options = _options(plot.signals)
        self.auto_in.value = not plot.ranges
        if plot.ranges:
            self.low_in.value, self.high_in.value = plot.ranges[0][1], plot.ranges[0][2]

    def _changed_since(self) -> bool:
        layout = self.layout
        if layout.name != lay.DEFAULT:
            return False
        return layout.as_json() != lay.DEFAULT_LAYOUT.as_json()

    async def _apply_plot(self, event) -> None:
        k = self._plot_index(self.plot_in)
        if k is None:
            return
        units = self.dash.rig.measure.units()
        low, high = float(self.low_in.value), float(self.high_in.value)
        if not self.auto_in.value and not (math.isfinite(low) and math.isfinite(high)):
            self.client.add_notification("Rejected", "y from and y to must be numbers", color="red")
            return

        def change(data: dict) -> None:
            plot = data["plots"][k]
            plot["title"], plot["window_s"] = self.title_in.value.strip(), float(self.window_in.value)
            first_unit = units.get(plot["signals"][0]) if plot["signals"] else None
            plot["ranges"] = {} if self.auto_in.value or first_unit is None else {
                **{u: r for u, r in plot["ranges"].items() if u != first_unit}, first_unit: [low, high]}
        self._edit(change)

    async def _take_off(self, event) -> None:
        k = self._plot_index(self.plot_in)
        if k is None:
            return
        if event.target.value == "Remove the plot":
            self._edit(lambda data: data["plots"].pop(k))
        elif self.off_in.value != NOTHING:
            name = self.off_in.value
            self._edit(lambda data: data["plots"][k]["signals"].remove(name))

    async def _load_or_delete(self, event) -> None:
        name = self.layouts_in.value
        if event.target.value == "Delete":
            if self.dash.allowed(self.client):
                self.dash.guarded(self.client, lambda: self._deleted(name))
            return
        if name == lay.DEFAULT:
            self._show(lay.DEFAULT_LAYOUT)
            return
        try:
            layout, missing = self.dash.rig.measure.layout(name)
        except KeyError:
            self.client.add_notification("No such layout", name, color="red")
            return
        except InputError as exc:
            self.client.add_notification("Rejected", str(exc), color="red")
            return
        self._show(layout, missing)

    def _deleted(self, name: str) -> None:
        try:
            self.dash.rig.measure.delete_layout(name)
        except KeyError:
            raise InputError("name", f"no layout {name!r}") from None
        self.show_layout_choices()

    async def _save(self, event) -> None:
        if self.dash.allowed(self.client):
            name = self.layout_name.value.strip()

            def saved() -> None:
                layout, _ = self.dash.rig.measure.save_layout(name, self.layout.as_json())
                self._show(layout)
                # said in place: a notification sits over the panel's tabs, and pointing at it holds it open
                self.layout_text.content += ", saved"
            self.dash.guarded(self.client, saved)

    async def _download(self, event) -> None:
        layout = self.layout
        self.client.send_file_download(f"{layout.name}.json", json.dumps(layout.as_json(), indent=1).encode())

    async def _import(self, event) -> None:
        upload = event.target.value
        if not self.dash.allowed(self.client):
            return
        try:
            data = json.loads(upload.content.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            self.client.add_notification("Rejected", f"{upload.name} is not a JSON layout: {exc}", color="red")
            return
        name = data.get("name") if isinstance(data, dict) else None

        def imported() -> None:
            layout, missing = self.dash.rig.measure.save_layout(name, data)
            self._show(layout, missing)
        self.dash.guarded(self.client, imported)

    # ----- Tune --------------------------------------------------------------------------------

    def _tune_tab(self, gui) -> None:
        self.param_search = gui.add_text("Find a parameter", "", hint="words of its key, unit or description")
        self.param_in = gui.add_dropdown("Parameter", self._params(""))
        self.param_about = gui.add_markdown("")
        self.value_in = gui.add_number("New value", 0.0, step=1e-6)
        set_or_pin = gui.add_button_group("", ("Set it", "Pin it"))
        self.pinned_folder = gui.add_folder("Pinned", expand_by_default=True)
        with gui.add_folder("Change log", expand_by_default=False):
            self.change_log = gui.add_markdown("")
        self.note_in = gui.add_text("Note", "", hint="what you saw; M from anywhere on the page")
        bookmark = gui.add_button("Bookmark (M)")
        self.param_search.on_update(self._param_searched)
        self.param_in.on_update(lambda _: self._describe_param())
        set_or_pin.on_click(self._set_or_pin)
        bookmark.on_click(self._bookmark)
        self._describe_param()

    def _params(self, text: str) -> tuple[str, ...]:
        return _options(t.key for t in find(self.dash.rig.runner.params, text))

    async def _param_searched(self, event) -> None:
        self.param_in.options = self._params(self.param_search.value)
        self._describe_param()

    def _describe_param(self) -> None:
        key = self.param_in.value
        found = [t for t in tunables(self.dash.rig.runner.params) if t.key == key]
        if not found:
            self.param_about.content = "Nothing matches: try fewer words."
            return
        t = found[0]
        span = f", from {t.low:g} to {t.high:g}" if t.low is not None and t.high is not None else ""
        value = value_of(self.dash.rig.runner.params, key)
        self.param_about.content = f"**{t.key}** = {value:g} {t.unit}{span}: {t.description}"
        self.value_in.value = value

    def _set(self, key: str, value: float) -> None:
        self.dash.rig.tune(change_of(self.dash.rig.runner.params, key, value), self.dash.who(self.client))

    async def _set_or_pin(self, event) -> None:
        key = self.param_in.value
        if key == NOTHING:
            return
        if event.target.value == "Pin it":
            self._pin(key)
            return
        if self.dash.allowed(self.client):
            value = float(self.value_in.value)
            self.dash.guarded(self.client, lambda: self._set(key, value))
            self._describe_param()

    def _pin(self, key: str) -> None:
        if key in self.pinned or len(self.pinned) >= PINNED_MAX:
            return
        gui = self.client.gui
        with self.pinned_folder:
            number = gui.add_number(key, value_of(self.dash.rig.runner.params, key), step=1e-6)
            buttons = gui.add_button_group("", ("Set", "Unpin"))
        self.pinned[key] = (number, buttons)

        async def clicked(event) -> None:
            if event.target.value == "Unpin":
                for handle in self.pinned.pop(key):
                    handle.remove()
            elif self.dash.allowed(self.client):
                self.dash.guarded(self.client, lambda: self._set(key, float(number.value)))
                number.value = value_of(self.dash.rig.runner.params, key)
        buttons.on_click(clicked)

    async def _bookmark(self, event) -> None:
        if self.dash.allowed(self.client):
            note = self.note_in.value.strip()
            self.dash.guarded(self.client, lambda: self.dash.rig.measure.bookmark(note, self.dash.who(self.client)))
            self.note_in.value = ""

    def refresh(self) -> None:
        """The change log (a markdown this browser only reads): the live run's, or during a
        replay the recorded run's up to the cursor."""
        replay = self.dash.replay.replay
        if replay is None:
            rows, heading = self.dash.rig.measure.change_log(), ""
        else:
            at_s = replay.position_s()
            rows, heading = replay.recording.changes_by(at_s), f"Run {replay.recording.run_id} up to {at_s:.1f} s:\n\n"
        text = "\n".join(f"- t = {c['sim_time_s']:.1f} s · `{c['key']}` {c['old']} → {c['new']} · {c['by']}"
                         for c in reversed(rows[-CHANGES_SHOWN:])) or "No change yet in this run."
        text = heading + text
        if self.change_log.content != text:
            self.change_log.content = text
