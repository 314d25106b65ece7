"""A long run under `shev-dash serve`, as a user has it: the server in a process of its own
(its board beside it), a manual cruise at accelerator 0.25 started through the API, the state
polled every 10 s; per window of 10 simulated minutes, the worst drift and the steps dropped
(from the run's own log, which records rt_drift_ms and rt_dropped_steps every 10 ms) beside
the host's steal over that window (/proc/stat, sampled by the poller).

    python tools/serve_soak.py --hours 1 --time-scale 10 [--rt-priority 0]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOKEN = "serve-soak-token-0123456789"
WINDOW_SIM_S = 600.0


def call(base: str, method: str, path: str, body=None):
    request = urllib.request.Request(base + path, method=method, data=None if body is None else json.dumps(body).encode(),
                                     headers={"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=60) as answer:
        return json.loads(answer.read())


def main() -> int:
    sys.path.insert(0, str(ROOT))
    from shev_dash.io.export import read_journal
    from shev_dash.live.realtime import cpu_ticks
    from shev_dash.io.store import RunStore
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--time-scale", type=float, default=10.0)
    ap.add_argument("--rt-priority", type=int, default=10)
    ap.add_argument("--port", type=int, default=18280)
    a = ap.parse_args()
    data = Path(tempfile.mkdtemp(prefix="shev-serve-soak-"))
    server = subprocess.Popen([sys.executable, "-m", "shev_dash", "serve", "--data-dir", str(data), "--port", str(a.port),
                               "--api-port", str(a.port + 1), "--token", TOKEN, "--rt-priority", str(a.rt_priority)],
                              cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{a.port + 1}"
    try:
        for _ in range(900):
            try:
                call(base, "GET", "/api/health")
                break
            except OSError:
                time.sleep(0.1)
        run_id = call(base, "POST", "/api/run", {"cycle": None, "driver": "manual", "time_scale": a.time_scale})["run_id"]
        call(base, "PUT", "/api/pedals", {"accelerator": 0.25, "brake": 0.0})
        steal = [(0.0, cpu_ticks())]  # (simulated time, ticks) at each poll
        while True:
            time.sleep(10.0)
            state = call(base, "GET", "/api/state")
            steal.append((state["sim_time_s"], cpu_ticks()))
            if state["sim_time_s"] >= a.hours * 3600.0:
                break
        call(base, "POST", "/api/run/stop")
        scheduling = state["realtime"]["scheduling"]
    finally:
        server.terminate()
        server.wait(60)
    table = read_journal(RunStore(data, read_only=True).journal(run_id))
    t = table.column("time_s").to_numpy()
    drift = table.column("rt_drift_ms").to_numpy()
    dropped = table.column("rt_dropped_steps").to_numpy()
    frame_ms = 10.0 * a.time_scale  # one frame of wall time, in simulated time
    print(f"serve soak: {a.hours:g} simulated hours at time scale {a.time_scale:g}, manual cruise at accelerator 0.25, "
          f"state polled every 10 s; {scheduling}; {len(t)} samples in the log")
    for start in range(0, int(a.hours * 3600.0), int(WINDOW_SIM_S)):
        inside = (t >= start) & (t < start + WINDOW_SIM_S)
        if not inside.any():
            continue
        ticks = [ticks for sim_s, ticks in steal if start <= sim_s <= start + WINDOW_SIM_S + 100.0]
        share = (100.0 * (ticks[-1][0] - ticks[0][0]) / max(1, ticks[-1][1] - ticks[0][1])) if len(ticks) > 1 else float("nan")
        worst = float(abs(drift[inside]).max())
        print(f"  sim {start / 60:4.0f}-{(start + WINDOW_SIM_S) / 60:3.0f} min: drift max {worst:7.2f} ms "
              f"({worst / frame_ms:.2f} frames), dropped steps so far {int(dropped[inside].max())}, "
              f"host steal {share:.2f} %" + ("   <- over one frame" if worst > frame_ms else ""))
    print(f"dropped steps in all: {int(dropped.max())}; samples {len(t)} (every 10 ms of {t[-1]:.0f} s: "
          f"{'whole' if abs(len(t) - t[-1] / 0.01) < 3 else 'NOT whole'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
