"""Headless Chromium on the dashboard, as the benchmarks and the browser tests open it:
Debian's `chromium` driven by Playwright (never a downloaded browser), and the ways a user
finds a slider and closes a notice."""

from __future__ import annotations

import contextlib
import dataclasses
import time
from dataclasses import dataclass, field

CHROMIUM = "/usr/bin/chromium"
LAUNCH_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync"]


@dataclass
class OpenBrowsers:
    dashboard: object = None  # None: no browsers
    pages: list = field(default_factory=list)
    sent: "SentToBrowsers | None" = None


class SentToBrowsers:
    """What the dashboard's server sends its browsers, counted where every viser message leaves
    (the websocket connection's `send`): bytes and messages since `reset`."""

    def __init__(self):
        self.bytes = 0
        self.messages = 0
        self.since = time.monotonic()

    def reset(self) -> None:
        self.bytes, self.messages, self.since = 0, 0, time.monotonic()

    def rates(self, browsers: int) -> dict:
        """kB/s and messages/s per browser since the last reset."""
        per_s = max(time.monotonic() - self.since, 1e-9) * max(browsers, 1)
        return {"kb_per_s": self.bytes / 1e3 / per_s, "messages_per_s": self.messages / per_s}

    @contextlib.contextmanager
    def counting(self):
        from websockets.asyncio.connection import Connection
        original = Connection.send

        async def send(connection, message, *args, **kwargs):
            self.bytes += len(message)
            self.messages += 1
            return await original(connection, message, *args, **kwargs)

        Connection.send = send
        try:
            yield self
        finally:
            Connection.send = original


@contextlib.contextmanager
def open_browsers(runner, count: int, refresh_hz: float = 20.0, policy=None, api_url: str | None = None,
                  extra_signals: int = 0):
    """`count` headless Chromium pages on a dashboard of `runner` (plots at `refresh_hz`), each
    arriving with the token as a user would; yields them with the dashboard. With the API's
    `policy` and `api_url`, the dashboard is wired to that API as `serve` wires it (its
    sliders' direct path included). `extra_signals`: each page shows the default layout with
    that many more recorded signals plotted (`layout_with_more_signals`)."""
    if not count:
        yield OpenBrowsers()
        return
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise SystemExit(f"browsers need the playwright package (pip install -e '.[test]') and {CHROMIUM}") from None
    from ..service.rig import Rig
    from ..server.dashboard import Dashboard
    from ..access import AccessPolicy, new_token
    with sync_playwright() as p, SentToBrowsers().counting() as sent:
        dash = Dashboard(Rig(runner), policy or AccessPolicy(new_token()), port=0, refresh_hz=refresh_hz, api_url=api_url)
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)
        try:
            pages = []
            for _ in range(count):
                page = browser.new_page(viewport={"width": 1600, "height": 1000})
                page.goto(dash.token_url)
                page.get_by_role("button", name="Take control").wait_for(timeout=60000)
                pages.append(page)
            if extra_signals:
                layout = layout_with_more_signals(extra_signals)
                for client in dash.server.get_clients().values():
                    dash.instruments.show_layout(client, layout)
            time.sleep(2.0)
            sent.reset()
            yield OpenBrowsers(dash, pages, sent)
        finally:
            browser.close()
            dash.stop()


def layout_with_more_signals(count: int):
    """The default layout and `count` more recorded signals (the first the default does not
    plot), packed on plots of at most two units and eight series each."""
    from ..mc.layouts import DEFAULT_LAYOUT, MAX_SERIES, Plot
    from ..mc.variables import RECORDED_VARIABLES
    shown = set(DEFAULT_LAYOUT.signals()) | {"time_s"}
    plots: list[list] = []  # [units, names]
    for v in [v for v in RECORDED_VARIABLES if v.name not in shown][:count]:
        plot = next((p for p in plots if len(p[1]) < MAX_SERIES and (v.unit in p[0] or len(p[0]) < 2)), None)
        if plot is None:
            plot = [set(), []]
            plots.append(plot)
        plot[0].add(v.unit)
        plot[1].append(v.name)
    more = tuple(Plot(", ".join(names)[:60], tuple(names)) for _, names in plots)
    return dataclasses.replace(DEFAULT_LAYOUT, name=f"plus-{count}", plots=DEFAULT_LAYOUT.plots + more)


# Run in a page: each keydown's own timestamp, on the wall clock (ms), in window.shevKeyAt
STAMP_KEY_EVENTS = "document.addEventListener('keydown', (e) => { window.shevKeyAt = performance.timeOrigin + e.timeStamp; }, true)"


def key_press_to_plant_ms(page, runner, key: str, accelerator: float) -> float:
    """Press `key` in `page` (whose keydown events are stamped: STAMP_KEY_EVENTS) and wait for
    the frame that takes the accelerator `accelerator`; milliseconds from the browser's event."""
    page.keyboard.press(key)
    return until_taken(runner, accelerator, page.evaluate("window.shevKeyAt") / 1000.0)


# Run in a page: each pointer move with a button down, its timestamp in window.shevMoveAt
STAMP_DRAGS = ("document.addEventListener('pointermove', (e) => { if (e.buttons) window.shevMoveAt = "
               "performance.timeOrigin + e.timeStamp; }, true)")


def until_taken(runner, accelerator, since: float, timeout_s: float = 5.0) -> float:
    """Milliseconds from `since` (time.time()) until the frame that took the accelerator
    `accelerator` (a value, or a test of the value): the loop stamps when it takes new pedals
    (`pedals_wall_time`), so a poller that waits for the interpreter lock (the parent also
    serves viser) adds nothing."""
    wanted = accelerator if callable(accelerator) else (lambda value: value == accelerator)
    while not wanted((snap := runner.snapshot()).signals.accel_pedal) or (snap.pedals_wall_time or 0.0) < since - 1.0:
        if time.time() - since > timeout_s:
            raise RuntimeError(f"the accelerator never reached {accelerator} within {timeout_s} s")
        time.sleep(0.0002)
    return (snap.pedals_wall_time - since) * 1000.0


def drag_to_plant_ms(page, runner, x: float, y: float) -> float:
    """Move the mouse (its button held on a slider: STAMP_DRAGS in the page) to (x, y) in one
    step and wait for the frame that takes a new accelerator; milliseconds from the browser's
    pointermove event."""
    before = runner.snapshot().signals.accel_pedal
    page.mouse.move(x, y)
    return until_taken(runner, lambda value: value != before, page.evaluate("window.shevMoveAt") / 1000.0)


def slider_after(page, label: str):
    """The slider on its label's row (viser's slider thumbs carry no accessible name, and the
    panels' order in the page is not their order on the screen)."""
    labels = page.locator(f"xpath=//*[normalize-space(text())='{label}']")
    for k in range(labels.count() - 1, -1, -1):
        spot = labels.nth(k).bounding_box()
        if spot is None:
            continue
        sliders = page.get_by_role("slider")
        for i in range(sliders.count()):
            box = sliders.nth(i).bounding_box()
            if box and abs(box["y"] + box["height"] / 2 - (spot["y"] + spot["height"] / 2)) < 14 and box["x"] > spot["x"]:
                return sliders.nth(i)
    raise AssertionError(f"no slider beside a visible label {label!r}")


def close_webgl_notice(page) -> None:
    """Headless Chromium renders WebGL in software, and viser says so in a notification over
    the left of the page; close it as a user would."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    notice = page.locator(".mantine-Notification-root", has_text="WebGL")
    try:
        notice.first.wait_for(timeout=5000)
    except PlaywrightTimeout:
        return
    notice.first.locator("button").first.click()
    notice.first.wait_for(state="detached", timeout=5000)
