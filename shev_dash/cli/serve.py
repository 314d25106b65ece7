"""`shev-dash serve` (and plain `shev-dash`): the board, the live dashboard and the API."""

from __future__ import annotations

from .options import can_link, can_options, cluster_options, cluster_spec, rt_priority_option


def add_parsers(sub) -> dict:
    serve = sub.add_parser("serve", help="start the real-time engine, the live dashboard and the API (the default)")
    serve.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8080, help="dashboard port (default 8080)")
    serve.add_argument("--api-port", type=int, default=8000, help="API port (default 8000)")
    serve.add_argument("--data-dir", help="where run logs and the run index live (default ~/.local/share/shev-dash)")
    serve.add_argument("--vehicle", help="vehicle parameter file (TOML)")
    serve.add_argument("--token", help="session token every control needs (default: $SHEV_DASH_TOKEN, else a new one, printed)")
    rt_priority_option(serve)
    cluster_options(serve, "local Dask worker processes for studies (default: one fewer than the cores)")
    can_options(serve, controller=True, pedals=True)
    return {"serve": cmd_serve}


def cmd_serve(a) -> int:
    from ..server.serve import serve
    return serve(host=a.host, port=a.port, api_port=a.api_port, data_dir=a.data_dir, vehicle=a.vehicle,
                 rt_priority=a.rt_priority, token=a.token, cluster=cluster_spec(a),
                 controller=a.controller, pedals=a.pedals, can=can_link(a))
