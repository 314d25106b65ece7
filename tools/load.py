"""Load on a served engine: does a paced run keep its clock, and do pedals keep their rate,
while many clients read?

    python tools/load.py [--seconds 60] [--pollers 20] [--streams 5] [--traces 4] [--json]

Starts `shev-dash serve` in a process of its own (a temporary data directory, its own token),
makes two past runs with batch jobs, starts a manual run at time scale 1, then for
`--seconds` runs, all on loopback and all bounded in time:
- `--pollers` clients polling GET /api/state at 10 Hz each,
- `--streams` clients reading GET /api/stream at 10 Hz,
- `--traces` clients reading past runs' traces (GET /api/runs/{id}/trace, 2000-20000 points),
- one pedal client sending PUT /api/pedals at 100 Hz, timing each answer.
It prints the run's real-time figures and the pedal client's rate and latency. Needs the test
extra (httpx2).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx2 as httpx

ROOT = Path(__file__).resolve().parents[1]
TOKEN = "load-test-" + os.urandom(8).hex()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def poller(client, deadline, counts):
    while time.monotonic() < deadline:
        r = await client.get("/api/state")
        counts["state"] += r.status_code == 200
        await asyncio.sleep(0.1)


async def streamer(client, deadline, counts):
    async with client.stream("GET", "/api/stream", params={"rate_hz": 10, "seconds": max(1.0, deadline - time.monotonic())}) as r:
        async for line in r.aiter_lines():
            counts["stream"] += line.startswith("data: ")
            if time.monotonic() >= deadline:
                break


async def trace_reader(client, deadline, counts, run_ids):
    while time.monotonic() < deadline:
        run_id = random.choice(run_ids)
        points = random.choice((2000, 5000, 10000, 20000))
        r = await client.get(f"/api/runs/{run_id}/trace", params={"points": points,
                             "signals": "vehicle_speed_kmh,soc,battery_power_w,apu_power_w,motor_power_w"})
        counts["trace"] += r.status_code == 200


async def pedal_client(client, deadline, latencies):
    period = 0.01
    next_send = time.monotonic()
    k = 0
    while time.monotonic() < deadline:
        accel = 0.25 + 0.05 * ((k // 100) % 2)  # cruise, alternating a little every second
        t0 = time.perf_counter()
        r = await client.put("/api/pedals", json={"accelerator": accel, "brake": 0.0})
        if r.status_code == 200:
            latencies.append(time.perf_counter() - t0)
        k += 1
        next_send += period
        await asyncio.sleep(max(0.0, next_send - time.monotonic()))


async def load(base: str, args) -> dict:
    headers = {"Authorization": f"Bearer {TOKEN}"}
    limits = httpx.Limits(max_connections=args.pollers + args.streams + args.traces + 4)
    async with httpx.AsyncClient(base_url=base, headers=headers, timeout=60.0, limits=limits) as client:
        jobs = []
        for _ in range(2):
            r = await client.post("/api/batch", json={"cycle": "arterial", "strategy": "thermostat", "soc0": 0.5})
            r.raise_for_status()
            jobs.append(r.json()["id"])
        run_ids = []
        for job in jobs:
            while True:
                state = (await client.get(f"/api/batch/{job}")).json()
                if state["status"] not in ("queued", "running"):
                    break
                await asyncio.sleep(0.5)
            run_ids.append(state["run_id"])
        r = await client.post("/api/run", json={"cycle": None, "driver": "manual", "time_scale": 1})
        r.raise_for_status()
        await asyncio.sleep(2.0)
        counts = {"state": 0, "stream": 0, "trace": 0}
        latencies: list[float] = []
        deadline = time.monotonic() + args.seconds
        tasks = ([poller(client, deadline, counts) for _ in range(args.pollers)]
                 + [streamer(client, deadline, counts) for _ in range(args.streams)]
                 + [trace_reader(client, deadline, counts, run_ids) for _ in range(args.traces)]
                 + [pedal_client(client, deadline, latencies)])
        started = time.monotonic()
        await asyncio.gather(*tasks)
        elapsed = time.monotonic() - started
        figures = (await client.get("/api/state")).json()["realtime"]
        await client.post("/api/run/stop")
    ordered = sorted(latencies) or [float("nan")]
    pick = lambda q: ordered[min(len(ordered) - 1, int(q * len(ordered)))] * 1000.0  # noqa: E731
    return {
        "seconds": round(elapsed, 1), "pollers": args.pollers, "streams": args.streams, "trace_readers": args.traces,
        "reads": counts,
        "pedals": {"sent_hz": round(len(latencies) / elapsed, 1), "p50_ms": round(pick(0.5), 2),
                   "p99_ms": round(pick(0.99), 2), "max_ms": round(ordered[-1] * 1000.0, 2),
                   "mean_ms": round(statistics.fmean(ordered) * 1000.0, 2)},
        "realtime": {k: figures[k] for k in ("dropped_steps", "overruns", "drift_max_ms", "wake_late_max_ms",
                                             "late_wakeups", "scheduling", "rss_mb")},
        "bar_met": figures["dropped_steps"] == 0 and abs(figures["drift_max_ms"]) <= 10.0,
        "pedal_bar_met": len(latencies) / elapsed >= 95.0 and pick(0.99) < 20.0,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--pollers", type=int, default=20)
    ap.add_argument("--streams", type=int, default=5)
    ap.add_argument("--traces", type=int, default=4)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    api_port, port = free_port(), free_port()
    with tempfile.TemporaryDirectory(prefix="shev-load-") as data:
        server = subprocess.Popen([sys.executable, "-m", "shev_dash", "serve", "--data-dir", data, "--port", str(port),
                                   "--api-port", str(api_port), "--token", TOKEN], cwd=ROOT,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            base = f"http://127.0.0.1:{api_port}"
            for _ in range(300):
                try:
                    if httpx.get(base + "/api/health", timeout=1.0).status_code == 200:
                        break
                except httpx.TransportError:
                    time.sleep(0.1)
            out = asyncio.run(load(base, args))
        finally:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                server.kill()
            server.stdout.close()
    if args.json:
        print(json.dumps(out))
        return 0
    rt, pedals = out["realtime"], out["pedals"]
    print(f"load for {out['seconds']} s: {out['pollers']} pollers, {out['streams']} streams, {out['trace_readers']} trace readers, "
          f"1 pedal client; reads answered {out['reads']}")
    print(f"paced run: dropped steps {rt['dropped_steps']}, overruns {rt['overruns']}, max drift {abs(rt['drift_max_ms']):.2f} ms, "
          f"latest frame start {rt['wake_late_max_ms']:.2f} ms late, scheduling {rt['scheduling']}, server RSS {rt['rss_mb']:.0f} MB")
    print(f"pedals: {pedals['sent_hz']} Hz answered, latency p50 {pedals['p50_ms']} ms, p99 {pedals['p99_ms']} ms, "
          f"max {pedals['max_ms']} ms")
    print("bar (0 dropped steps, drift within one frame): " + ("met" if out["bar_met"] else "NOT met"))
    print("pedal bar (>= 95 Hz answered, p99 < 20 ms): " + ("met" if out["pedal_bar_met"] else "NOT met"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
