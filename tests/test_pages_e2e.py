"""The API server's pages in headless Chromium, as a user meets them: the studies list, a
sweep's and a calibration's plots (uPlot: axes, values on hover), loading a calibration's
best set into the live car, and the comparison of two runs.

Needs Debian's `chromium` and the `playwright` package; skips and says why where either is missing, and fails in CI."""

import json
import re
import urllib.request

import pytest
from helpers import free_port, need, need_chromium, served, wait_until

CHROMIUM = need_chromium()
playwright_api = need("playwright.sync_api")

from shev_dash.service.rig import Rig

from shev_dash.bench.browsers import LAUNCH_ARGS  # noqa: E402

pytestmark = pytest.mark.slow  # servers, browsers, clusters or long runs: not in the quick subset

DEFAULT_SIGNALS = ("vehicle_speed_kmh", "soc", "battery_power_w", "apu_power_w")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from shev_dash.server.api import create_app
    from shev_dash.io.library import CycleLibrary
    from shev_dash.live.realtime import RealtimeRunner
    from shev_dash.access import AccessPolicy, new_token
    from shev_dash.io.store import RunStore
    from shev_dash.studies.cluster import ClusterSpec
    from shev_dash.studies.study_jobs import StudyJobs

    store = RunStore(tmp_path_factory.mktemp("data"))
    library = CycleLibrary(store.root / "cycles")
    runner = RealtimeRunner(store=store, cycles=library)
    port = free_port()
    policy = AccessPolicy(new_token(), view_token=new_token())
    app = create_app(Rig(runner, store, library=library, studies=StudyJobs(store.root / "studies", ClusterSpec(workers=1))), policy)
    with served(app, port):
        yield runner, f"http://127.0.0.1:{port}", policy.token, policy.view_token
        runner.stop("test over")


def call(base, token, method, path, body=None):
    request = urllib.request.Request(base + path, method=method, data=None if body is None else json.dumps(body).encode(),
                                     headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=60) as answer:
        return json.loads(answer.read())


def finished(base, token, path):
    assert wait_until(lambda: call(base, token, "GET", path)["status"] not in ("queued", "running", None), timeout=240)
    return call(base, token, "GET", path)


def watch_errors(page) -> list[str]:
    """Script errors and content-policy refusals (an inline script or style the policy blocks)."""
    errors = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.on("console", lambda msg: errors.append(msg.text) if "Content Security Policy" in msg.text else None)
    return errors


def plots_are_whole_and_answer_the_pointer(page, count):
    """Each plot's centre and the middle of its axis area hit-test to that plot, and hovering
    its centre shows values in its legend."""
    # (a locator, not wait_for_function: the pages' policy forbids the eval Playwright polls with)
    page.locator("figure.plot .uplot").nth(count - 1).wait_for(timeout=30000)
    for plot in page.locator("figure.plot").all():
        plot.scroll_into_view_if_needed()  # a page of plots scrolls; each must be whole once in view
        box = plot.locator(".u-over").bounding_box()
        axis = plot.locator(".uplot").bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        for x, y in ((cx, cy), ((axis["x"] + box["x"]) / 2, cy), (cx, box["y"] + box["height"] + 12)):
            inside = page.evaluate("([x, y, id]) => document.getElementById(id).contains(document.elementFromPoint(x, y))",
                                   [x, y, plot.get_attribute("id")])
            assert inside, (plot.get_attribute("id"), x, y)
        page.mouse.move(cx, cy)
        values = plot.locator(".u-legend .u-value").all_inner_texts()
        assert values and values[0] not in ("", "--"), (plot.get_attribute("id"), values)


@pytest.fixture(scope="module")
def two_studies(server):
    """A sweep and a calibration, run once for the module through the API."""
    _, base, token, _ = server
    sweep = call(base, token, "POST", "/api/sweeps", {"dt_s": 0.01, "strategies": ["fuzzy", "thermostat"],
                                                      "vary": {"vehicle.mass_kg": [1200, 1400, 1600]}})
    cal = call(base, token, "POST", "/api/calibrations", {"dt_s": 0.01, "repeat": 2, "strategy": "ecms", "trials": 8,
                                                          "constraints": ["soc_min >= 0.5"], "optimum": False})
    assert finished(base, token, f"/api/studies/{sweep['id']}")["status"] == "done"
    cal = finished(base, token, f"/api/studies/{cal['id']}")
    assert cal["status"] == "done" and cal["result"]["best_value"] is not None, cal
    return sweep["id"], cal


@pytest.mark.parametrize("viewport", [(1366, 768), (1920, 1080)])
def test_studies_pages_show_plots_and_load_the_best_set_into_the_car(server, two_studies, viewport):
    runner, base, token, _ = server
    sweep_id, cal = two_studies
    cal_id = cal["id"]
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)
        page = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]}).new_page()
        errors = watch_errors(page)
        page.goto(f"{base}/web/studies.html?token={token}")
        page.get_by_role("link", name=sweep_id).click()
        page.wait_for_url(f"**/studies.html?id={sweep_id}&token={token}")  # the link carried the page's token
        plots_are_whole_and_answer_the_pointer(page, 2)  # the figure against mass, and fuel against SOC deviation
        assert page.locator("#rows tbody tr").count() == 6
        page.goto(f"{base}/web/studies.html?id={cal_id}&token={token}")
        plots_are_whole_and_answer_the_pointer(page, 5)  # history, three parameters, fuel against SOC deviation
        page.get_by_role("button", name="Load the best set into the live car").click()
        page.get_by_text("loaded (ecms)").wait_for(timeout=10000)
        assert runner.base_params.controller.strategy == "ecms"
        assert runner.base_params.ecms.equivalence_factor == pytest.approx(cal["result"]["best_params"]["ecms.equivalence_factor"])
        assert not errors, errors
        browser.close()


def test_the_comparison_of_two_runs_is_drawn_with_axes(server):
    runner, base, token, _ = server
    # the fuzzy run gets its gap to the DP optimum (one solve), the thermostat's is skipped
    jobs = [call(base, token, "POST", "/api/batch", {"strategy": s, "dt_s": 0.01, "optimum": s == "fuzzy"})
            for s in ("fuzzy", "thermostat")]
    runs = [finished(base, token, f"/api/batch/{j['id']}")["run_id"] for j in jobs]
    fuzzy_gap = call(base, token, "GET", f"/api/runs/{runs[0]}")["summary"]["gap_to_optimum_pct"]
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)
        page = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()
        errors = watch_errors(page)
        page.goto(f"{base}/web/compare.html?runs={','.join(runs)}&token={token}")
        plots_are_whole_and_answer_the_pointer(page, 5)  # four signals and the energy ledger's bars
        speed = page.locator("#plot-vehicle_speed_kmh")
        speed.scroll_into_view_if_needed()
        over = speed.locator(".u-over").bounding_box()
        page.mouse.move(over["x"] + over["width"] * 0.3, over["y"] + over["height"] / 2)
        legend = speed.locator(".u-legend").inner_text()
        assert "fuzzy" in legend and "thermostat" in legend and "km/h" in legend, legend  # values under the cursor, with units
        summary = page.locator("#summary").inner_text()
        assert "fuel corrected" in summary and "SOC max" in summary
        table = page.locator("#summary").bounding_box()
        box = page.locator("#summary").locator("xpath=..").bounding_box()
        assert box["height"] >= table["height"] - 1, (table, box)  # the table whole, no inner scroll box cutting it
        first_plot = page.locator("figure.plot").first.bounding_box()
        assert first_plot["y"] >= table["y"] + table["height"] - 1  # and the plots below it, not over it
        gap_row = next(line for line in summary.splitlines() if line.startswith("gap to the optimum"))
        assert f"{fuzzy_gap:.2f}" in gap_row and "–" in gap_row, gap_row  # fuzzy's gap; the thermostat's not asked for
        energy = page.locator("#plot-energy")
        energy.scroll_into_view_if_needed()
        over = energy.locator(".u-over").bounding_box()
        shown = []
        for k in range(40):  # along the bars: each run's value of an item, in kWh
            page.mouse.move(over["x"] + over["width"] * (k + 0.5) / 40, over["y"] + over["height"] / 2)
            shown.append(energy.locator(".u-legend").inner_text())
        for strategy in ("fuzzy", "thermostat"):  # each run's bars answer the cursor, in kWh
            assert any(re.search(rf"{strategy} .{{8}}[-+0-9.e]+ kWh", text) for text in shown), (strategy, shown[:6])
        # any signals of the runs: choose two others and draw them
        page.locator("#chooser summary").click()
        for name in DEFAULT_SIGNALS:
            page.locator(f"#signal-list input[value={name}]").uncheck()
        for name in ("engine_speed_rpm", "motor_torque_nm"):
            page.locator(f"#signal-list input[value={name}]").check()
        page.get_by_role("button", name="Draw these").click()
        page.wait_for_url("**signals=*")
        plots_are_whole_and_answer_the_pointer(page, 3)
        assert page.locator("figure.plot").count() == 3 and "rpm" in page.locator("#plot-engine_speed_rpm").inner_text()
        assert not errors, errors
        browser.close()


def test_a_browser_without_the_token_is_told_how_to_get_in_and_the_view_link_only_watches(server, two_studies):
    runner, base, token, view = server
    _, cal = two_studies
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=LAUNCH_ARGS)
        page = browser.new_context().new_page()
        errors = watch_errors(page)
        for path in ("/", "/web/studies.html", "/drive"):
            page.goto(base + path)
            assert "a token is needed" in page.content() and "?token=" in page.inner_text("body"), path
        page.goto(f"{base}/web/index.html?token={view}")
        page.locator("#runs tbody tr:not(:has-text('loading'))").first.wait_for(timeout=10000)
        before = runner.base_params.to_dict()
        page.goto(f"{base}/web/studies.html?id={cal['id']}&token={view}")
        page.get_by_role("button", name="Load the best set into the live car").click()
        page.get_by_text("refused: this is the view token").wait_for(timeout=10000)
        assert runner.base_params.to_dict() == before
        assert not errors, errors
        browser.close()
