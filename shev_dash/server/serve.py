"""`shev-dash serve`: the viser dashboard and the REST API in this process, the real-time
engine in a process of its own (`board`). Ctrl-C (or SIGTERM) stops the run with its log
saved, cancels batch jobs (their logs saved too), then stops the servers and the board."""

from __future__ import annotations

import contextlib
import os
import socket
import sys
import time
from pathlib import Path

from sim_core.errors import InputError
from sim_core.strategies import names as strategy_names, registry

from ..live.scheduling import DEFAULT_RT_PRIORITY


def default_data_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(base) / "shev-dash"


@contextlib.contextmanager
def api_in_thread(app, port: int, host: str = "127.0.0.1"):
    """The ASGI `app` on `host`:`port` in a thread of this process until the block ends (as
    `serve` runs it, but not in the main thread: for benchmarks and tests)."""
    import threading

    import uvicorn
    server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name="shev-api", daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.05)
    try:
        yield
    finally:
        server.should_exit = True
        thread.join(30)


def _port_free(host: str, port: int) -> bool:
    """Whether the API could listen on `port`: bound as uvicorn binds it (SO_REUSEADDR), so the
    connections a server just stopped left in TIME_WAIT do not count, a listener does."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def serve(host: str = "127.0.0.1", port: int = 8080, api_port: int = 8000, data_dir: str | Path | None = None, *,
          vehicle: str | None = None, rt_priority: int = DEFAULT_RT_PRIORITY, token: str | None = None,
          cluster=None, controller: str = "builtin", pedals: str = "dashboard", can: dict | None = None,
          xcp_port: int | None = None) -> int:
    """`cluster`: where studies run (`cluster.ClusterSpec`; default a private local cluster);
    `xcp_port`: the XCP slave's port on `host`, TCP and UDP (None: no XCP)."""
    # everything the server and its workers write is this user's only (set before the modules
    # that write are imported: the log exporter reads the mask once)
    os.umask(0o077)
    import faulthandler
    with contextlib.suppress(AttributeError, OSError, ValueError):  # (a stderr with no file behind it: none to print to)
        faulthandler.enable()  # a crash (once seen at a SIGTERM) prints every thread's stack, not a bare "Segmentation fault"
    from dataclasses import replace

    import uvicorn

    from .api import create_app
    from .dashboard import Dashboard
    from ..studies.batch_jobs import BatchJobs
    from ..io.library import CycleLibrary
    from ..live.board import BoardRunner
    from ..live.pedals import CAN_PEDALS
    from ..live.scheduling import probe_fifo_scheduling
    from ..studies.cluster import ClusterSpec
    from ..extras import EXTRAS, missing_modules, require
    from ..access import AccessPolicy, new_token, resolve_token, write_token_file
    from ..io.store import RunStore
    from ..service.rig import Rig
    from ..studies.study_jobs import StudyJobs

    if controller != "builtin" or pedals == "can":
        require("hil")  # before anything starts: the board would find it missing only in its own process
    if not _port_free(host, api_port):
        raise InputError("api-port", f"port {api_port} on {host} is in use; choose another with --api-port")
    store = RunStore(data_dir or default_data_dir())
    policy = AccessPolicy(resolve_token(token), bind_host=host, view_token=new_token())
    token_file = write_token_file(store.root, policy.token)
    view_file = write_token_file(store.root, policy.view_token, "view-token")
    library = CycleLibrary(store.root / "cycles")
    own_strategies, broken = registry.load_directory(store.root / "strategies")
    from ..hil.can_link import CanSchema, PedalReceiver, open_bus
    can = can or {}
    from ..machine_code import compile_first
    compile_first(sys.stdout)  # here, on both cores, so the board loads it
    # the loop (and an external controller's link) in a process of its own: the board
    runner = BoardRunner(vehicle=vehicle, store=store, rt_priority=rt_priority, cycles=library,
                         controller=controller, can=can)
    pedal_box = None
    if pedals == "can":
        pedal_box = PedalReceiver(open_bus(can.get("interface", "virtual"), can.get("channel", "shev-dash")),
                                  lambda accel, brake: runner.set_pedals(accel, brake, source=CAN_PEDALS),
                                  CanSchema(can.get("dbc"), can.get("mapping")))
    shown_host = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
    api_url = f"http://{shown_host}:{api_port}"
    cluster = replace(cluster or ClusterSpec(), tokens=(policy.token, policy.view_token))
    rig = Rig(runner, store, library, BatchJobs(store), StudyJobs(store.root / "studies", cluster))
    dashboard = Dashboard(rig, policy, host=host, port=port, api_url=api_url, token_file=token_file)
    shown_dashboard = f"http://{shown_host}:{dashboard.port}"
    app = create_app(rig, policy, dashboard_url=shown_dashboard, token_file=token_file)
    if dashboard.port != port:
        print(f"port {port} was busy: the dashboard moved to {dashboard.port}")
    print(f"shev-dash dashboard  {shown_dashboard}/?token={policy.token}", flush=True)
    print(f"view                 {shown_dashboard}/?token={policy.view_token}   (watches, never drives: a second screen)",
          flush=True)
    print(f"shev-dash API        {api_url}   (run history {api_url}/?token={policy.token} , docs {api_url}/docs)", flush=True)
    print(f"token  {policy.token}", flush=True)
    print(f"  (also in {token_file}; scripts send 'Authorization: Bearer <token>')", flush=True)
    print(f"data directory       {store.root}", flush=True)
    print(f"strategies           {', '.join(strategy_names())}"
          + (f"  ({', '.join(i.name for i in own_strategies)} from {store.root / 'strategies'})" if own_strategies else ""),
          flush=True)
    for error in broken:
        print(f"  not loaded: {error}", flush=True)
    print(f"real-time board      process {runner.process.pid}; {probe_fifo_scheduling(rt_priority)} while a run is paced; "
          f"{runner.memory}", flush=True)
    if controller != "builtin" or pedal_box is not None:
        print(f"CAN                  {can.get('interface')} {can.get('channel')}: controller {controller}, pedals {pedals}",
              flush=True)
    if missing_modules("studies"):
        print("studies              not installed (sweeps and calibrations: pip install 'shev-dash[studies]')", flush=True)
    else:
        print(f"studies              {api_url}/web/studies.html  (on Dask: "
              f"{cluster.scheduler or f'{cluster.workers_or_default} private local worker processes, started at the first study'}"
              f"; Dask dashboard {'on, with the token' if cluster.dashboard else 'off'})", flush=True)
    xcp = None
    if xcp_port is not None:
        from ..xcp.slave import XcpSlave
        xcp = XcpSlave(rig, policy, host=host, port=xcp_port, udp_port=xcp_port)
        print(f"XCP on TCP and UDP   {shown_host}:{xcp.port}  (the A2L: shev-dash a2l --xcp-port {xcp.port}, or "
              f"{api_url}/api/a2l?port={xcp.port}; unlock with a key from the token: docs/instruments.md)", flush=True)
    installed = [name for name in EXTRAS if not missing_modules(name)]
    absent = [name for name in EXTRAS if name not in installed]
    print(f"extras               {', '.join(installed) or 'none'} installed"
          + (f"; not installed: {', '.join(absent)} (pip install 'shev-dash[<name>]')" if absent else ""), flush=True)
    try:
        uvicorn.run(app, host=host, port=api_port, log_level="warning")
    finally:
        if xcp is not None:
            xcp.close()
        rig.shutdown()
        dashboard.stop()  # the front end first: its threads read the board's page until they stop
        if pedal_box is not None:
            pedal_box.close()
        runner.close("server shut down")  # the run stopped with its log written, then the board's process
        for path in (token_file, view_file):
            with contextlib.suppress(OSError):
                path.unlink()
        print(f"stopped; the runs' logs are in {store.root / 'runs'}", flush=True)
    return 0
