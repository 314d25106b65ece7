"""End-to-end in headless Chromium: open the dashboard URL with its token (the browser then
drives at once), start a manual run, press the accelerator and see the speed rise, brake and
see it fall, download the log; a second browser without the token only watches.

Needs Debian's `chromium` (/usr/bin/chromium) and the `playwright` package (installed by
.ci/run); skips and says why where either is missing, and fails in CI."""

import re
import time
from pathlib import Path

import pytest
from conftest import MEASURED
from helpers import free_port, need, need_chromium, served, wait_until

CHROMIUM = need_chromium()
playwright_api = need("playwright.sync_api")

from shev_dash.service.rig import Rig

from shev_dash.bench.browsers import (LAUNCH_ARGS, STAMP_KEY_EVENTS, close_webgl_notice,  # noqa: E402
                                      key_press_to_plant_ms, slider_after)

from shev_dash.mc.layouts import DEFAULT_LAYOUT  # noqa: E402

PLOTS = len(DEFAULT_LAYOUT.plots)  # the default layout's time plots
pytestmark = pytest.mark.slow  # servers, browsers, clusters or long runs: not in the quick subset


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    from shev_dash.server.api import create_app
    from shev_dash.server.dashboard import Dashboard
    from shev_dash.io.library import CycleLibrary
    from shev_dash.live.realtime import RealtimeRunner
    from shev_dash.access import AccessPolicy, new_token
    from shev_dash.io.store import RunStore

    store = RunStore(tmp_path_factory.mktemp("data"))
    library = CycleLibrary(store.root / "cycles")
    runner = RealtimeRunner(store=store, cycles=library)
    api_port = free_port()
    policy = AccessPolicy(new_token(), view_token=new_token())
    dash = Dashboard(Rig(runner, store, library=library), policy, host="127.0.0.1", port=free_port(),
                     api_url=f"http://127.0.0.1:{api_port}")
    with served(create_app(Rig(runner, store, library=library), policy, dashboard_url=dash.url), api_port):
        yield runner, dash, f"http://127.0.0.1:{api_port}"
        runner.stop("test over")
    dash.stop()
    # a fault of the display (CI saw one end its thread once, cause unknown) is told in the run's summary
    MEASURED.extend(f"dashboard refresh fault ({dash.refresh_errors} in all): {told}" for told in dash.refresh_faults)


def displayed_speed(page) -> float:
    text = page.locator("body").inner_text()
    match = re.search(r"Speed\s*\|?\s*([0-9.]+)\s*\|?\s*km/h", text) or re.search(r"Speed\s+([0-9.]+)\s+km/h", text)
    return float(match.group(1)) if match else -1.0


def choose(page, label: str, option: str) -> None:
    page.get_by_role("textbox", name=label).or_(page.get_by_label(label)).first.click()
    page.get_by_role("option", name=option, exact=True).click()


def test_a_new_user_drives_from_the_first_key_press_and_no_notice_stays(service, report_figure):
    """As a new user arrives: nothing clicked, the arrow keys move the accelerator at once;
    viser's software-WebGL notice (the dashboard has no 3-D scene) and "You have control" go
    by themselves, and viser's idle 3-D canvas has released its WebGL context. Reports how long
    a key press takes from the browser's event to the frame that takes it (`bench latency`
    gives the figure with browsers watching)."""
    runner, dash, _ = service
    runner.stop("next test")
    runner.reset()
    runner.start(cycle=None, driver="manual", time_scale=1.0)
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)
        page = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()
        page.goto(dash.token_url)
        page.get_by_role("button", name="Take control").wait_for(timeout=30000)
        assert wait_until(lambda: dash.driver_id is not None and not any(h.disabled for h in dash.pedals.handles[dash.driver_id]))
        # the line under Take control says this browser holds the pedals, and how to move them
        assert wait_until(lambda: "You hold the pedals" in page.locator("body").inner_text(), timeout=5)
        page.wait_for_timeout(500)
        # viser's 3-D canvas (nothing to draw) has given up its WebGL context: its software frames
        # no longer hold the page's main thread while a key press waits
        scene = page.evaluate("[...document.querySelectorAll('canvas')].filter((c) => !c.closest('.shev-plot') && c.width > 0)"
                              ".map((c) => c.getContext('webgl2')).filter((gl) => gl).map((gl) => gl.isContextLost())")
        assert scene and all(scene), scene
        assert page.evaluate("document.activeElement === document.body")  # nothing focused
        for _ in range(10):
            page.keyboard.press("ArrowRight")
        assert wait_until(lambda: runner.snapshot().signals.accel_pedal == pytest.approx(0.1, abs=0.011), timeout=5)
        # the page sent them straight to the API's pedal socket, not only by viser's path
        assert runner.pedal_source[0] == "dashboard sliders, direct"
        page.evaluate(STAMP_KEY_EVENTS)

        def time_presses(watching: str) -> None:
            to_plant_ms = []
            for key, value in [("ArrowRight", 0.11), ("ArrowLeft", 0.1)] * 10:
                page.wait_for_timeout(80)  # past viser's input throttle: each press its own message
                to_plant_ms.append(key_press_to_plant_ms(page, runner, key, value))
            to_plant_ms.sort()
            assert 0.0 < to_plant_ms[0] and to_plant_ms[-1] < 5000.0  # each stamped at the frame that took it, after its event
            report_figure(f"a key press to the plant, {watching}: p50 {to_plant_ms[10]:.1f} ms, "
                          f"worst of 20 {to_plant_ms[-1]:.1f} ms")

        time_presses("one browser")
        watcher = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()
        watcher.goto(f"{dash.url}/?token={dash.policy.view_token}")  # a second browser watching
        watcher.get_by_role("button", name="Take control").wait_for(timeout=30000)
        assert wait_until(lambda: len(dash.server.get_clients()) == 2)
        watcher.wait_for_timeout(1000)
        time_presses("a second browser watching")
        watcher.context.close()
        page.get_by_role("button", name="Pause").click()
        assert wait_until(lambda: runner.status == "paused")
        page.get_by_role("button", name="Resume").click()  # the focus on a button: the keys still drive
        assert wait_until(lambda: runner.status == "running")
        page.keyboard.press("Home")
        assert wait_until(lambda: runner.snapshot().signals.accel_pedal == 0.0, timeout=5)
        for _ in range(5):  # Shift with the same keys: the brake, though the accelerator has the focus
            page.keyboard.press("Shift+ArrowRight")
        assert wait_until(lambda: runner.snapshot().signals.brake_pedal == pytest.approx(0.05, abs=0.011), timeout=5)
        assert runner.snapshot().signals.accel_pedal == 0.0
        page.keyboard.press("Shift+Home")
        assert wait_until(lambda: runner.snapshot().signals.brake_pedal == 0.0, timeout=5)
        notices = page.locator(".mantine-Notification-root")
        assert wait_until(lambda: notices.filter(has_text="WebGL").count() == 0
                          and notices.filter(has_text="You have control").count() == 0, timeout=10)
        browser.close()
    runner.stop("test over")
    runner.reset()


def test_drive_by_hand_and_download_log(service, tmp_path):
    runner, dash, _ = service
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)
        stranger = browser.new_context().new_page()
        stranger.goto(dash.url)  # no token at all: told how to get in, no websocket
        assert "a token is needed" in stranger.content()
        watcher = browser.new_context(viewport={"width": 1600, "height": 1000}).new_page()
        csp_refusals = []
        watcher.on("console", lambda m: csp_refusals.append(m.text) if "Content Security Policy" in m.text else None)
        watcher.goto(f"{dash.url}/?token={dash.policy.view_token}")  # the view link: this browser only watches
        watcher.get_by_role("button", name="Take control").wait_for(timeout=30000)
        assert wait_until(lambda: len(dash.server.get_clients()) == 1)
        assert dash.driver_id is None and not csp_refusals, csp_refusals  # viser runs under its page policy
        page = browser.new_context(accept_downloads=True, viewport={"width": 1600, "height": 1000}).new_page()
        page.goto(dash.token_url)
        page.get_by_role("button", name="Take control").wait_for(timeout=30000)
        close_webgl_notice(page)
        assert wait_until(lambda: dash.driver_id is not None)  # arrived with the token: drives at once
        assert dash.driver_id != min(dash.server.get_clients())
        choose(page, "Driver mode", "manual")
        choose(page, "Cycle", "(none)")
        page.get_by_role("button", name="Start").click()
        assert wait_until(lambda: runner.status == "running")
        assert runner.spec.driver == "manual" and runner.spec.cycle is None

        accelerator = slider_after(page, "Accelerator")
        brake = slider_after(page, "Brake")
        # the sliders were read-only while the PI driver held the pedals (before Start); the
        # dashboard hands them to the driving browser at its next refresh: wait for that, and
        # for the browser to have it, before pressing keys
        assert wait_until(lambda: not any(h.disabled for h in dash.pedals.handles[dash.driver_id]))
        page.wait_for_timeout(500)
        accelerator.focus()
        for _ in range(40):
            page.keyboard.press("ArrowRight")
        assert wait_until(lambda: displayed_speed(page) > 20.0), page.locator("body").inner_text()[:2000]
        assert runner.sim.pedals.accel_pedal == pytest.approx(0.4, abs=0.011)

        accelerator.focus()
        page.keyboard.press("Home")
        brake.focus()
        for _ in range(60):
            page.keyboard.press("ArrowRight")
        assert wait_until(lambda: displayed_speed(page) == 0.0), page.locator("body").inner_text()[:2000]
        assert runner.sim.pedals.brake_pedal == pytest.approx(0.6, abs=0.011)
        assert runner.sim.pedals.accel_pedal == 0.0

        with page.expect_download(timeout=30000) as download_info:
            page.get_by_role("link", name="CSV").click()
        saved = tmp_path / "log.csv"
        download_info.value.save_as(saved)
        header = saved.read_text().splitlines()[0]
        assert header.startswith("time_s,cycle_speed_kmh,vehicle_speed_kmh,")
        assert len(saved.read_text().splitlines()) > 100
        browser.close()


def test_api_docs_render_with_the_outside_network_blocked(service):
    """Lab machines are often offline: /docs must load nothing from outside (FastAPI's default
    page takes Swagger UI from a CDN and stays blank there)."""
    from urllib.parse import urlsplit
    _, dash, api_url = service
    outside = []

    def only_loopback(route):
        host = urlsplit(route.request.url).hostname
        if host in ("127.0.0.1", "localhost"):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)
        context = browser.new_context()
        context.route("**/*", only_loopback)
        page = context.new_page()
        refusals = []
        page.on("console", lambda m: refusals.append(m.text) if "Content Security Policy" in m.text else None)
        page.goto(f"{api_url}/docs?token={dash.policy.view_token}")
        title = page.locator(".swagger-ui .info .title")
        title.wait_for(timeout=30000)
        assert "shev-dash" in title.inner_text()
        page.get_by_text("/api/pedals").first.wait_for(timeout=10000)  # the operations are listed
        assert outside == [] and refusals == [], refusals  # Swagger's start-up script runs by its hash
        browser.close()


GAMEPAD = """
window.__pad = {id: "Test pedals (STANDARD GAMEPAD)", index: 0, mapping: "standard", connected: true,
                axes: [0, 0, 0, 0], buttons: Array.from({length: 17}, () => ({pressed: false, touched: false, value: 0}))};
navigator.getGamepads = () => [window.__pad, null, null, null];
"""


def test_real_pedals_page_drives_and_the_dashboard_shows_what_drives(service):
    """/drive reads a (scripted) standard gamepad: the right trigger is the accelerator, the
    left the brake, sent at 50 Hz over a websocket that needs the token; while it drives,
    the dashboard's pedal sliders show its positions, read-only."""
    runner, dash, api_url = service
    if runner.status in ("running", "paused"):
        runner.stop("next test")
    runner.start(cycle=None, driver="manual", time_scale=1.0)
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)
        watcher = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()
        watcher.goto(f"{dash.url}/?token={dash.policy.view_token}")
        watcher.get_by_role("button", name="Take control").wait_for(timeout=30000)
        pedals = browser.new_context().new_page()
        pedals.add_init_script(GAMEPAD)
        pedals.goto(f"{api_url}/drive?token={dash.policy.token}")
        pedals.locator("#link", has_text="driving").wait_for(timeout=15000)
        pedals.evaluate("window.__pad.buttons[7].value = 0.6")
        assert wait_until(lambda: abs(runner.sim.manual_pedals.accel_pedal - (0.6 - 0.02) / 0.98) < 1e-3)
        assert wait_until(lambda: runner.snapshot().signals.vehicle_speed_kmh > 5.0)
        shown = list(dash.pedals.handles.values())
        assert shown and wait_until(lambda: all(h[0].disabled and abs(h[0].value - 0.59) < 0.011 for h in shown))
        pedals.evaluate("window.__pad.buttons[7].value = 0.0; window.__pad.buttons[6].value = 1.0")
        assert wait_until(lambda: runner.sim.manual_pedals.brake_pedal == 1.0 and runner.sim.manual_pedals.accel_pedal == 0.0)
        assert wait_until(lambda: runner.snapshot().signals.vehicle_speed_kmh == 0.0)
        pedals.locator("#rate", has_text="samples/s").wait_for(timeout=10000)  # shown after its first second
        rate = pedals.locator("#rate").inner_text()
        # it streams (every 20 ms, not only on change); the exact rate is the browser's timer on a
        # loaded machine (39-50/s seen here), so only a rate far below the 50/s aim fails
        assert int(rate.split()[0]) >= 20, rate
        assert runner.snapshot().pedal_source == "drive page"
        stranger = browser.new_context().new_page()  # no token: not even the page
        stranger.goto(f"{api_url}/web/drive.html")
        assert "a token is needed" in stranger.content()
        viewer = browser.new_context().new_page()  # the view token: the page, but its websocket is refused
        viewer.add_init_script(GAMEPAD)
        viewer.goto(f"{api_url}/drive?token={dash.policy.view_token}")
        viewer.locator("#link", has_text="no control").wait_for(timeout=15000)
        browser.close()
    runner.stop("test over")


def close_notices(page) -> None:
    """Close every notification (the WebGL notice, "You have control") as a user would."""
    notices = page.locator(".mantine-Notification-root")
    deadline = time.monotonic() + 10.0
    while notices.count() and time.monotonic() < deadline:
        try:
            notices.first.locator("button").first.click(timeout=2000)
        except playwright_api.Error:  # it closed itself meanwhile
            pass
        page.wait_for_timeout(200)


def hits(page, x: float, y: float, element) -> bool:
    """Whether the point (x, y) of the page hit-tests to `element` or inside it."""
    return page.evaluate("([x, y, el]) => { const at = document.elementFromPoint(x, y); return !!at && el.contains(at); }",
                         [x, y, element.element_handle()])


def flow(page, link: str) -> str:
    return page.evaluate(f"() => {{ const g = document.querySelector('[data-link=\"{link}\"]'); return g && g.dataset.direction; }}")


@pytest.mark.parametrize("viewport, opened_at", [((1366, 768), None), ((1920, 1080), None), ((1366, 768), (1920, 1080))],
                         ids=["1366x768", "1920x1080", "resized-to-1366x768"])
def test_one_screen_fits_and_the_power_flow_turns_when_braking(service, viewport, opened_at, tmp_path):
    """At both sizes, and in a window opened at 1920x1080 then made 1366x768, every plot is
    whole (its centre and its axis area hit-test to it), the pedals, the run buttons and the
    instruments are uncovered; driving then braking turns the motor's and the battery's arrows
    round."""
    runner, dash, _ = service
    if runner.status in ("running", "paused"):
        runner.stop("next test")
    # the pedals as the driver has them in manual driving (live sliders), whatever ran before:
    # under the PI driver (a fresh runner's mode) they are read-only, and the page then offers
    # no slider by its role to hit-test (the test failed when run alone)
    runner.start(cycle=None, driver="manual", time_scale=1.0)
    runner.stop("the layout first")
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)
        first = opened_at or viewport
        page = browser.new_context(viewport={"width": first[0], "height": first[1]}).new_page()
        page.goto(dash.token_url)
        page.get_by_role("button", name="Start").wait_for(timeout=30000)
        page.locator("svg.power-flow").wait_for(timeout=30000)
        assert wait_until(lambda: dash.driver_id is not None)
        close_notices(page)
        plots = page.locator(".uplot")
        assert wait_until(lambda: plots.count() == PLOTS)
        if opened_at:
            page.set_viewport_size({"width": viewport[0], "height": viewport[1]})
            page.wait_for_timeout(1500)  # the panels take the new size (the instruments at the next camera message)
        def outside() -> list:
            """The plots not wholly in the window (none needs scrolling)."""
            boxes = [plots.nth(k).bounding_box() for k in range(PLOTS)]
            return [(k, b) for k, b in enumerate(boxes) if not (b["x"] >= 0 and b["y"] >= 0 and b["x"] + b["width"] <= viewport[0] + 1
                                                               and b["y"] + b["height"] <= viewport[1] + 1)]
        # whole within a few seconds of the page: CI once caught the plots 58 px over the edge at
        # 1920x1080 (both plot columns left at viser's default 160 px, cause unknown; waiting does
        # not mend that, and then this fails)
        assert wait_until(lambda: not outside(), timeout=5), outside()
        for k in range(PLOTS):
            plot = plots.nth(k)
            box, over = plot.bounding_box(), plot.locator(".u-over").bounding_box()
            middle_y = over["y"] + over["height"] / 2
            for x, y in ((over["x"] + over["width"] / 2, middle_y), ((box["x"] + over["x"]) / 2, middle_y),
                         (over["x"] + over["width"] / 2, over["y"] + over["height"] + 10)):
                assert hits(page, x, y, plot), (k, plot.locator(".u-title").inner_text(), x, y)
        for element in (page.locator("svg.power-flow"), page.locator("svg.gauge").first,
                        page.get_by_role("button", name="Start"), slider_after(page, "Accelerator"),
                        slider_after(page, "Brake")):
            b = element.bounding_box()
            assert b and b["y"] + b["height"] <= viewport[1] + 1, (element, b)
            assert hits(page, b["x"] + b["width"] / 2, b["y"] + b["height"] / 2, element)
        page.screenshot(path=str(Path(tmp_path) / f"dashboard-{viewport[0]}x{viewport[1]}.png"))

        choose(page, "Driver mode", "manual")
        choose(page, "Cycle", "(none)")
        page.get_by_role("button", name="Start").click()
        assert wait_until(lambda: runner.status == "running")
        assert wait_until(lambda: not any(h.disabled for h in dash.pedals.handles[dash.driver_id]))
        page.wait_for_timeout(500)
        page.get_by_role("button", name="Release all pedals").click()  # the last run's pedals stay where they were
        assert wait_until(lambda: runner.sim.pedals.brake_pedal == 0.0)
        slider_after(page, "Accelerator").focus()
        for _ in range(50):
            page.keyboard.press("ArrowRight")
        assert wait_until(lambda: runner.snapshot().signals.vehicle_speed_kmh > 30.0)
        assert wait_until(lambda: flow(page, "bus>motor") == "motoring" and flow(page, "motor>wheels") == "motoring")
        slider_after(page, "Accelerator").focus()
        page.keyboard.press("Home")
        slider_after(page, "Brake").focus()
        for _ in range(30):
            page.keyboard.press("ArrowRight")
        assert wait_until(lambda: flow(page, "bus>motor") == "regenerating" and flow(page, "battery>bus") == "charge"), \
            (flow(page, "bus>motor"), flow(page, "battery>bus"), runner.snapshot().label("mode"))
        assert page.locator("text.mode").get_attribute("data-mode") == "braking"
        # the panel arrives as keyframes and deltas: the page rebuilds what the server drew, once
        drawn = re.compile(r'data-gauge="speed" data-value="([^"]*)"')
        assert wait_until(lambda: page.locator("svg.gauge[data-gauge=speed]").get_attribute("data-value")
                          == drawn.search(dash.instruments.text).group(1))
        assert page.locator("svg.power-flow").count() == 1 and page.locator(".shev-panel-shown").count() == 1
        browser.close()
    runner.stop("test over")


def test_a_recorded_run_is_replayed_in_the_instruments_from_the_browser(service):
    """The driver opens the *Replay* tab and plays the newest run (one of this module's):
    the instruments say so; Freeze holds the cursor, Back to live returns to the car."""
    runner, dash, _ = service
    assert wait_until(lambda: dash.replay.recordings()[0] != "(no recorded run yet)")
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)
        page = browser.new_context(viewport={"width": 1600, "height": 1000}).new_page()
        page.goto(dash.token_url)
        page.get_by_role("button", name="Take control").wait_for(timeout=30000)
        assert wait_until(lambda: dash.driver_id is not None)
        close_notices(page)
        page.get_by_role("tab", name="Replay").click()
        page.get_by_role("button", name="Play recording").click()
        shown = dash.replay
        assert wait_until(lambda: shown.replay is not None and shown.replay.recording.run_id == shown.choice.value.split(" ")[0]), \
            (shown.choice.value, page.locator(".mantine-Notification-root").all_inner_texts())
        assert wait_until(lambda: "replay of run" in page.locator("body").inner_text(), timeout=10)
        page.get_by_role("button", name="Freeze").click()
        assert wait_until(lambda: not dash.replay.replay.playing)
        page.get_by_role("button", name="Back to live").click()
        assert wait_until(lambda: dash.replay.replay is None)
        assert wait_until(lambda: "replay of run" not in page.locator("body").inner_text(), timeout=10)
        browser.close()


def test_no_token_reaches_another_local_server(service):
    """After the dashboard (driving, plots drawn) and the run-history and docs pages, the same
    browser visits another local server on another port, by both loopback names: it receives
    neither token, in no header (cookies included) and in no address. Before, the dashboard's
    cookie went to every port of 127.0.0.1."""
    import http.server
    import threading
    runner, dash, api_url = service
    seen: list[str] = []

    class Recorder(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            seen.append(self.requestline + "\n" + str(self.headers))
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(b"<!doctype html><title>another server</title><img src='/pixel.png'>")

        def log_message(self, *args):
            pass

    other = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Recorder)
    threading.Thread(target=other.serve_forever, daemon=True).start()
    try:
        with playwright_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)
            context = browser.new_context(viewport={"width": 1366, "height": 768})
            page = context.new_page()
            page.goto(dash.token_url)
            page.get_by_role("button", name="Take control").wait_for(timeout=30000)
            assert wait_until(lambda: dash.driver_id is not None)  # viser's websocket carried the token
            assert wait_until(lambda: page.locator(".uplot").count() == PLOTS)  # so did the plots' socket
            for path in ("/", "/web/studies.html", "/docs"):
                page.goto(f"{api_url}{path}?token={dash.policy.token}")
                page.wait_for_load_state("networkidle")
            page.goto(f"{api_url}/?token={dash.policy.token}")
            page.locator("#runs tbody tr").first.wait_for(timeout=10000)  # its fetches carried the token
            for host in ("127.0.0.1", "localhost"):
                page.goto(f"http://{host}:{other.server_address[1]}/")
                page.wait_for_load_state("networkidle")
            context.close()
            browser.close()
    finally:
        other.shutdown()
        other.server_close()
    assert len(seen) >= 4, seen  # both pages and their images came
    for request in seen:
        for token in (dash.policy.token, dash.policy.view_token):
            assert token not in request, request


def test_a_typed_value_reaches_the_car_only_when_committed(service):
    """Typing 1600 into the mass box sent 1, 16, 160 and 1600 kg, each applied to the car, and
    5000 was applied before being clamped to the slider's 3000 on Tab. Now the box holds what
    is typed until Enter (or leaving it): one change, 1600 kg; 5000 then Tab and "12a" then
    Enter are refused on the spot, the box says why, and the car keeps 1600 kg."""
    runner, dash, _ = service
    if runner.status in ("running", "paused"):
        runner.stop("next test")
    sent: list[dict] = []
    original, mass_kg = runner.set_params, runner.params.vehicle.mass_kg

    def recording(changes, source="api"):
        sent.append(dict(changes))
        return original(changes, source)

    runner.set_params = recording
    try:
        with playwright_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)
            page = browser.new_context(viewport={"width": 1920, "height": 1080}).new_page()
            page.goto(dash.token_url)
            page.get_by_role("button", name="Take control").wait_for(timeout=30000)
            assert wait_until(lambda: dash.driver_id is not None)
            close_notices(page)
            page.get_by_role("tab", name="Tune").first.click()  # the controls column's (the instruments have one too)
            page.get_by_text("Vehicle", exact=True).click()
            box = page.locator("xpath=//*[normalize-space(text())='mass (kg)']/following::input"
                               "[contains(@class,'mantine-NumberInput-input')][1]")
            box.wait_for(timeout=10000)
            box.scroll_into_view_if_needed()

            def typed(text: str, then: str) -> None:
                box.click()
                box.press("Control+a")
                page.keyboard.type(text, delay=40)
                page.wait_for_timeout(400)  # viser's throttle would have sent each keystroke by now
                assert sent == before, (text, sent)  # nothing reached the car while typing
                box.press(then)

            before = []
            typed("1600", "Enter")
            assert wait_until(lambda: runner.params.vehicle.mass_kg == 1600.0, timeout=5)
            page.wait_for_timeout(300)
            assert sent == [{"vehicle.mass_kg": 1600.0}], sent  # one change, the committed value
            before = list(sent)
            for text, then, why in (("5000", "Tab", "outside 800"), ("12a", "Enter", "not a number")):
                typed(text, then)
                page.locator(".shev-refused", has_text=why).wait_for(timeout=5000)  # the box says why
                page.wait_for_timeout(300)
                assert sent == before and runner.params.vehicle.mass_kg == 1600.0, (text, sent)
                assert box.input_value() == "1600"  # and shows the car's value again
            browser.close()
    finally:
        runner.set_params = original
        runner.set_params({"vehicle.mass_kg": mass_kg})


def field(page, label: str):
    """The input of the visible widget labelled `label` (tabs keep their hidden ones in the page)."""
    return page.locator(f"xpath=//*[normalize-space(text())='{label}']/following::input[1]").locator("visible=true").first


def type_in(page, label: str, text: str) -> None:
    box = field(page, label)
    box.click()
    box.fill(text)
    box.press("Enter")
    page.wait_for_timeout(300)


def test_a_new_user_puts_any_signal_on_a_plot_and_keeps_it_in_a_layout(service, report_figure):
    """As a new user would: find the battery's open-circuit voltage by a word, put it on a new
    plot (drawn within a second, with the car's own values), save the panel as a layout; a
    reload shows the default panel, and loading the layout brings the plot back. A calculated
    signal defined in the browser is on the rig after a reload (PlotJuggler's users lost theirs)."""
    runner, dash, _ = service
    runner.stop("next test")
    runner.reset()
    runner.start(cycle="arterial", driver="pi", time_scale=1.0)
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)
        page = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()
        page.goto(dash.token_url)
        page.get_by_role("button", name="Take control").wait_for(timeout=30000)
        assert wait_until(lambda: dash.driver_id is not None)
        close_notices(page)
        page.get_by_role("tab", name="Signals").click()
        type_in(page, "Find a signal", "ocv")
        page.get_by_text("battery open-circuit voltage").wait_for(timeout=5000)
        titles = page.locator(".shev-plot .u-title")
        shown = titles.count()
        clicked = time.perf_counter()
        page.get_by_role("button", name="Put it on the plot").click()
        titles.filter(has_text=re.compile("^battery_ocv_v$")).wait_for(timeout=5000)
        drawn_s = time.perf_counter() - clicked
        assert titles.count() == shown + 1 and drawn_s < 1.0, drawn_s
        report_figure(f"a signal put on a new plot: its plot drawn {drawn_s * 1000:.0f} ms after the click")
        (client_id,) = [c for c in dash.server.get_clients() if c == dash.driver_id]

        def plotted_volts():
            groups = dash.instruments.view_for(client_id).feed.window.groups
            values = [v for g in groups for v in g.traces.get("battery_ocv_v", [])]
            return values
        assert wait_until(lambda: len(plotted_volts()) > 20, timeout=5)
        assert all(250.0 < v < 400.0 for v in plotted_volts())  # the pack's volts, not a stand-in

        page.get_by_role("tab", name="Layout").click()
        field(page, "Plot").click()
        page.get_by_role("option", name=f"{shown + 1}. battery_ocv_v", exact=True).click()
        page.locator("xpath=//*[normalize-space(text())='Automatic y range']/following::input[@type='checkbox'][1]").click()
        type_in(page, "y from", "300")
        type_in(page, "y to", "340")
        page.get_by_role("button", name="Apply to the plot").click()
        ocv_plot = ("battery_ocv_v", (("V", 300.0, 340.0),))
        assert wait_until(lambda: (dash.instruments.layout_of(client_id).plots[-1].title,
                                   dash.instruments.layout_of(client_id).plots[-1].ranges) == ocv_plot, timeout=5)
        type_in(page, "Save as", "mine")
        page.get_by_role("button", name="Save this layout").click()
        saved = dash.rig.store.root / "layouts" / "mine.json"
        assert wait_until(saved.exists, timeout=5)
        assert wait_until(lambda: "This browser shows mine, saved" in page.inner_text("body"), timeout=5)  # said in place

        page.get_by_role("tab", name="Signals").click()
        page.get_by_text("Calculated signal", exact=True).click()
        type_in(page, "Name", "battery_kw")
        type_in(page, "Expression", "battery_power_w / 1000")
        type_in(page, "Unit", "kW")
        page.get_by_role("button", name="Define it").click()
        assert wait_until(lambda: "battery_kw" in dash.rig.measure.calculated.names(), timeout=5)

        page.reload()
        page.get_by_role("button", name="Take control").wait_for(timeout=30000)
        close_notices(page)
        page.locator(".shev-plot .u-title").first.wait_for(timeout=10000)
        assert page.locator(".shev-plot .u-title").filter(has_text=re.compile("^battery_ocv_v$")).count() == 0  # the default
        page.get_by_role("tab", name="Layout").click()
        choose(page, "Saved layouts", "mine")
        page.get_by_role("button", name="Load", exact=True).click()
        page.locator(".shev-plot .u-title").filter(has_text=re.compile("^battery_ocv_v$")).wait_for(timeout=5000)
        (client_id,) = [c for c in dash.server.get_clients() if c == dash.driver_id]
        plot = dash.instruments.layout_of(client_id).plots[-1]
        assert (plot.title, plot.ranges) == ocv_plot  # back with its range

        watcher = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()  # watches, and loads its own
        watcher.goto(f"{dash.url}/?token={dash.policy.view_token}")
        watcher.get_by_role("button", name="Take control").wait_for(timeout=30000)
        close_notices(watcher)
        (watcher_id,) = [c for c in dash.server.get_clients() if c != dash.driver_id]
        watcher.get_by_role("tab", name="Layout").click()
        field(watcher, "Saved layouts").click()
        watcher.get_by_role("option", name="default", exact=True).click()
        watcher.get_by_role("button", name="Load", exact=True).click()
        watcher.get_by_role("button", name="Add the engine's operating points (XY, on its fuel map)").click()
        assert wait_until(lambda: dash.instruments.layout_of(watcher_id).plots[-1].kind == "xy", timeout=5)
        assert dash.instruments.layout_of(client_id).plots[-1].title == "battery_ocv_v"  # the driver's is unchanged
        watcher.context.close()
        page.get_by_role("tab", name="Signals").click()
        type_in(page, "Find a signal", "battery_kw")
        page.get_by_text("calculated: ").first.wait_for(timeout=5000)  # still defined, with its expression
        browser.close()
    runner.stop("test over")
    runner.reset()
