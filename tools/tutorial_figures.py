"""Rebuild the tutorial's pictures in docs/tutorial/ from real runs (python tools/tutorial_figures.py).

Each picture is the report figure a reader gets from the tutorial's command (as PNG here,
vector in a report), so the README shows what the commands really produce.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from shev_dash.service.rig import Rig

from shev_dash.cli import main  # noqa: E402
from shev_dash.io.report import fig_engine_map, fig_power, fig_sankey, fig_soc, fig_speed, from_log  # noqa: E402

OUT = ROOT / "docs" / "tutorial"


def save(fig, name: str) -> None:
    fig.savefig(OUT / name, format="png", dpi=100)
    print(f"wrote {OUT / name}")


def run(folder: Path, strategy: str):
    log = folder / f"{strategy}.parquet"
    assert main(["run", "--cycle", "arterial", "--strategy", strategy, "--log", str(log)]) == 0
    data = from_log(log)
    data.label = strategy
    return data


def dashboard_screenshot(name: str) -> None:
    """The dashboard while a manual run drives (headless Chromium, as a user's browser)."""
    import time
    from playwright.sync_api import sync_playwright
    from shev_dash.server.dashboard import Dashboard
    from shev_dash.live.realtime import RealtimeRunner
    from shev_dash.access import AccessPolicy, new_token
    runner = RealtimeRunner()
    dash = Dashboard(Rig(runner), AccessPolicy(new_token()), host="127.0.0.1", port=8765, api_url="http://127.0.0.1:8000")
    try:
        runner.start(cycle="arterial", driver="assist", time_scale=1.0)
        runner.set_pedals(0.35, 0.0)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=["--no-sandbox"])
            page = browser.new_context(viewport={"width": 1600, "height": 1000}).new_page()
            page.goto(dash.token_url)
            page.get_by_role("button", name="Take control").wait_for(timeout=30000)
            for notice in page.locator(".mantine-Notification-root").all():  # "software WebGL", "you have control"
                notice.locator("button").first.click()
            time.sleep(20.0)
            page.screenshot(path=str(OUT / name))
            browser.close()
        print(f"wrote {OUT / name}")
    finally:
        runner.stop("screenshot taken")
        dash.stop()


def build() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        fuzzy = run(folder, "fuzzy")
        save(fig_speed([fuzzy]), "1-speed.png")
        save(fig_power([fuzzy]), "1-apu-follows-demand.png")
        save(fig_soc([fuzzy]), "1-soc.png")
        save(fig_engine_map(fuzzy), "1-engine-map.png")
        save(fig_sankey(fuzzy), "1-energy-flow.png")
        others = [run(folder, s) for s in ("thermostat", "power-follower", "ecms")]
        save(fig_soc([fuzzy] + others), "3-soc-compared.png")
    dashboard_screenshot("2-dashboard.png")


if __name__ == "__main__":
    build()
