"""`shev-dash serve`: the real-time engine, the viser dashboard and the REST API in one
process. Ctrl-C (or SIGTERM) stops the run with its log saved, then the servers."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from sim_core.errors import InputError

from .realtime import DEFAULT_RT_PRIORITY
from .security import control_token


def default_data_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(base) / "shev-dash"


def _port_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def serve(host: str = "127.0.0.1", port: int = 8080, api_port: int = 8000, data_dir: str | Path | None = None,
          vehicle: str | None = None, rt_priority: int = DEFAULT_RT_PRIORITY) -> int:
    import uvicorn

    from .api import create_app
    from .dashboard import Dashboard
    from .realtime import RealtimeRunner, probe_fifo_scheduling
    from .store import RunStore

    if not _port_free(host, api_port):
        raise InputError("api-port", f"port {api_port} on {host} is in use; choose another with --api-port")
    store = RunStore(data_dir or default_data_dir())
    runner = RealtimeRunner(vehicle=vehicle, store=store, rt_priority=rt_priority)
    token = control_token(host)
    shown_host = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    api_url = f"http://{shown_host}:{api_port}"
    dashboard = Dashboard(runner, host=host, port=port, api_url=api_url, token=token)
    app = create_app(runner, store, token=token, dashboard_url=f"http://{shown_host}:{dashboard.port}")
    if dashboard.port != port:
        print(f"port {port} was busy: the dashboard moved to {dashboard.port}")
    print(f"shev-dash dashboard  http://{shown_host}:{dashboard.port}", flush=True)
    print(f"shev-dash API        {api_url}   (run history {api_url}/ , docs {api_url}/docs)", flush=True)
    print(f"data directory       {store.root}", flush=True)
    print(f"simulation thread    {probe_fifo_scheduling(rt_priority)} while a run is paced", flush=True)
    if token:
        print(f"bound to {host}: control needs the token  {token}", flush=True)
        print("  (API: header 'Authorization: Bearer <token>'; dashboard: type it before 'Take control')", flush=True)
    try:
        uvicorn.run(app, host=host, port=api_port, log_level="warning")
    finally:
        runner.stop("server shut down")
        dashboard.stop()
        print(f"stopped; last run's log is in {store.root / 'runs'}", flush=True)
    return 0
