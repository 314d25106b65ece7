"""`shev-dash serve` (and plain `shev-dash`): the board, the live dashboard and the API."""

from __future__ import annotations

from .options import can_link, can_options, cluster_options, cluster_spec, in_range, rt_priority_option


def add_parsers(sub) -> dict:
    serve = sub.add_parser("serve", help="start the real-time engine, the live dashboard and the API (the default)")
    serve.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8080, help="dashboard port (default 8080)")
    serve.add_argument("--api-port", type=int, default=8000, help="API port (default 8000)")
    serve.add_argument("--data-dir", help="where run logs and the run index live (default ~/.local/share/shev-dash)")
    serve.add_argument("--vehicle", help="vehicle parameter file (TOML)")
    token = serve.add_mutually_exclusive_group()
    token.add_argument("--token-file", help="file holding the session token every control needs (this user's only); "
                                            "default: $SHEV_DASH_TOKEN, else a new one, printed")
    token.add_argument("--token", help="the session token itself: every local user sees it in `ps`; prefer "
                                       "$SHEV_DASH_TOKEN or --token-file")
    serve.add_argument("--xcp", type=in_range(int, 1, 65535), default=None, metavar="PORT",
                       help="also serve XCP on TCP and UDP at this port on --host (CANape, INCA, pyXCP; the A2L: shev-dash a2l)")
    rt_priority_option(serve)
    cluster_options(serve, local="processes")
    can_options(serve, controller=True, pedals=True)
    return {"serve": cmd_serve}


def cmd_serve(a) -> int:
    import sys

    from ..access import read_token_file
    from ..server.serve import serve
    if a.token is not None:
        print("shev-dash: warning: --token shows the session token to every local user (`ps`); "
              "give it in $SHEV_DASH_TOKEN or a file (--token-file) instead", file=sys.stderr, flush=True)
    token = read_token_file(a.token_file) if a.token_file else a.token
    return serve(host=a.host, port=a.port, api_port=a.api_port, data_dir=a.data_dir, vehicle=a.vehicle,
                 rt_priority=a.rt_priority, token=token, cluster=cluster_spec(a),
                 controller=a.controller, pedals=a.pedals, can=can_link(a), xcp_port=a.xcp)
