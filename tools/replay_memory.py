"""What opening a long recorded run for replay costs in memory: a manual cruise of `--hours`
simulated hours is recorded at full speed into a fresh run store, then a new process opens it
as the dashboard's replay does and moves the cursor (displays at the middle, plots there, the
drive quality to the end), printing its resident memory before and after. Run it with
PYTHONPATH pointing at another tree to compare.

    python tools/replay_memory.py --hours 1
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

OPEN_AND_MOVE = """
import json, sys, time
def rss_mb():  # this process's own (anonymous) pages: the journal's mapped pages are the page cache's
    status = dict(line.split(":", 1) for line in open("/proc/self/status"))
    return int(status["RssAnon"].split()[0]) / 1e3
from shev_dash.io.store import RunStore
from shev_dash.server.replay import Recording
store = RunStore(sys.argv[1])
before = rss_mb()
started = time.perf_counter()
recording = Recording.from_store(store, sys.argv[2])
opened_s = time.perf_counter() - started
middle = recording.duration_s / 2
started = time.perf_counter()
recording.snapshot_at(middle)
recording.plot_traces(middle, ("time_s", "soc", "vehicle_speed_kmh", "motor_power_w"), 60.0, 300)
moved_s = time.perf_counter() - started
print(json.dumps({"rows": len(recording.time_s), "rss_before_mb": round(before, 1), "rss_after_mb": round(rss_mb(), 1),
                  "open_s": round(opened_s, 3), "first_cursor_s": round(moved_s, 3)}))
"""


def record(data: Path, hours: float) -> str:
    from shev_dash.io.store import RunStore
    from shev_dash.live.realtime import RealtimeRunner
    store = RunStore(data)
    runner = RealtimeRunner(store=store)
    run_id = runner.start(driver="manual", cycle=None, time_scale="max")
    runner.set_pedals(0.25, 0.0)
    while runner.snapshot()["sim_time_s"] < hours * 3600.0:
        time.sleep(0.5)
    runner.stop("recorded")
    return run_id


def main() -> int:
    sys.path.insert(0, str(ROOT))
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as data:
        started = time.perf_counter()
        run_id = record(Path(data), args.hours)
        print(f"recorded {args.hours:g} h in {time.perf_counter() - started:.0f} s; opening it as a replay ...")
        env = dict(os.environ, PYTHONPATH=os.environ.get("PYTHONPATH") or str(ROOT))
        out = subprocess.run([sys.executable, "-c", OPEN_AND_MOVE, data, run_id], capture_output=True, text=True, env=env, cwd=data)
        if out.returncode:
            print(out.stderr)
            return 1
        figures = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"{figures['rows']} rows: resident memory {figures['rss_before_mb']} MB before opening, "
              f"{figures['rss_after_mb']} MB after it and a first cursor move "
              f"(opened in {figures['open_s']} s, cursor in {figures['first_cursor_s']} s)")
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
