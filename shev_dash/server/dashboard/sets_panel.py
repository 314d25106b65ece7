"""The Sets tab: data sets (`service.measurement`: the live set, saved sets, a calibration's best)
listed, compared (exactly or within a relative tolerance, the differences marked), applied whole
between two steps, saved, exported as TOML or DCM and imported; the whole live set downloaded or
loaded as TOML; and the sweeps and calibrations page. What changes the car is the driver's."""

from __future__ import annotations

import html
import time

from sim_core.errors import InputError
from sim_core.params import dump_toml

from ...mc.datasets import LIVE
from .setting import Setting

LIST_EVERY_S = 5.0
DIFFERENCES_SHOWN = 40


class SetsPanel:
    def __init__(self, dash):
        self.dash = dash
        self._listed_at = time.monotonic()

    def names(self) -> tuple[str, ...]:
        try:
            return tuple(d["name"] for d in self.dash.rig.measure.dataset_list())
        except InputError:  # no data directory: the live set only
            return (LIVE,)

    def build(self, gui) -> None:
        dash = self.dash
        names = self.names()
        self.set_in = gui.add_dropdown("Data set", names, initial_value=names[0])
        self.chosen = Setting(dash, self.set_in, names[0], lambda v: v in self.names())
        apply = gui.add_button("Apply it to the car", hint="the whole set, between two steps (during a run: its live parameters)")
        apply.on_click(self._apply)
        self.other_in = gui.add_dropdown("Compare with", names, initial_value=names[0])
        self.other = Setting(dash, self.other_in, names[0], lambda v: v in self.names())
        self.rtol_in = gui.add_number("Tolerance (relative)", 0.0, min=0.0, max=0.99, step=0.001)
        self.rtol = Setting(dash, self.rtol_in, 0.0, lambda v: 0.0 <= float(v) < 1.0)
        compare = gui.add_button("Compare")
        compare.on_click(self._compare)
        self.comparison = gui.add_html("")
        self.name_in = gui.add_text("Save the live set as", "")
        save = gui.add_button("Save")
        save.on_click(self._save)
        upload = gui.add_upload_button("Import a set (TOML or DCM)", mime_type=".toml,.dcm,.DCM")
        upload.on_upload(self._import)
        self.links = gui.add_markdown(self._links(names[0]))
        download = gui.add_button("Download the live set (TOML)")
        download.on_click(self._download)
        api_url = dash.api_url
        gui.add_markdown(f"[Sweeps and calibrations]({api_url}/web/studies.html): a finished calibration's best set "
                         "is listed here as `best-<study>`" if api_url else "")

    def _links(self, name: str) -> str:
        api = self.dash.api_url
        if not api:
            return ""
        return f"Export **{name}**: [TOML]({api}/api/datasets/{name}?format=toml) · [DCM]({api}/api/datasets/{name}?format=dcm)"

    def refresh(self) -> None:
        now = time.monotonic()
        if now - self._listed_at >= LIST_EVERY_S:
            self._listed_at = now
            names = self.names()
            self.chosen.offer(names)
            self.other.offer(names)
            links = self._links(self.chosen.value)
            if self.links.content != links:
                self.links.content = links

    async def _apply(self, event) -> None:
        client = event.client
        if self.dash.allowed(client):
            def applied() -> None:
                self.dash.rig.measure.apply_dataset(self.chosen.value, self.dash.who(client))
                self.dash.tune.show_params()
                client.add_notification("Data set applied", self.chosen.value, color="green", auto_close_seconds=3.0)
            self.dash.guarded(client, applied)

    async def _compare(self, event) -> None:
        a, b = self.chosen.value, self.other.value
        try:
            differ = self.dash.rig.measure.compare_datasets(a, b, float(self.rtol.value))
        except (InputError, KeyError) as exc:
            if event.client is not None:
                event.client.add_notification("Cannot compare", str(exc), color="red")
            return
        self.comparison.content = comparison_html(a, b, float(self.rtol.value), differ)

    async def _save(self, event) -> None:
        client = event.client
        if self.dash.allowed(client):
            name = self.name_in.value.strip()
            self.dash.guarded(client, lambda: self.dash.rig.measure.save_live_as(name))
            self._listed_at = 0.0

    async def _import(self, event) -> None:
        client = event.client
        if not self.dash.allowed(client):
            return
        upload = event.target.value
        name = upload.name.rsplit(".", 1)[0][:40]
        fmt = "dcm" if upload.name.lower().endswith(".dcm") else "toml"
        try:
            text = upload.content.decode("utf-8")
        except UnicodeDecodeError:
            client.add_notification("Rejected", f"{upload.name} is not UTF-8 text", color="red")
            return
        self.dash.guarded(client, lambda: self.dash.rig.measure.import_dataset(name, text, fmt))
        self._listed_at = 0.0

    async def _download(self, event) -> None:
        if event.client is not None:
            event.client.send_file_download("shev_params.toml", dump_toml(self.dash.rig.runner.params).encode())


def comparison_html(a: str, b: str, rtol: float, differ: list[dict]) -> str:
    """The differences of two sets as a table, the changed values marked."""
    if not differ:
        return f'<p style="font-size:12px">{html.escape(a)} and {html.escape(b)}: no difference' + \
               (f" beyond {rtol:g} (relative)" if rtol else "") + "</p>"
    rows = "".join(f'<tr><td>{html.escape(d["key"])}</td><td>{html.escape(str(d["a"]))}</td>'
                   f'<td style="background:#fff3bf">{html.escape(str(d["b"]))}</td><td>{html.escape(str(d["unit"]))}</td></tr>'
                   for d in differ[:DIFFERENCES_SHOWN])
    more = f"<p>and {len(differ) - DIFFERENCES_SHOWN} more</p>" if len(differ) > DIFFERENCES_SHOWN else ""
    return (f'<div style="font-size:11px;max-height:240px;overflow:auto"><p>{len(differ)} parameters differ</p>'
            f'<table class="differences"><tr><th>parameter</th><th>{html.escape(a)}</th><th>{html.escape(b)}</th><th></th></tr>'
            f'{rows}</table>{more}</div>')
