"""`shev-dash cycles`, `shev-dash params` and `shev-dash a2l`: what is built in, every parameter
with its unit and range, and the A2L a measurement and calibration tool reads."""

from __future__ import annotations

import json

from ..xcp import DEFAULT_XCP_PORT
from .options import in_range, strategy_name


def add_parsers(sub) -> dict:
    sub.add_parser("cycles", help="list the built-in cycles")
    params = sub.add_parser("params", help="list every parameter with unit, range and default")
    params.add_argument("--strategy", type=strategy_name, action="append", metavar="FILE.py:CLASS",
                        help="also load a strategy from a file, to list its parameters")
    params.add_argument("--json", action="store_true")
    a2l = sub.add_parser("a2l", help="print the rig's A2L (every signal a MEASUREMENT, every live parameter a "
                                     "CHARACTERISTIC, XCP on TCP) for CANape, INCA or ControlDesk")
    a2l.add_argument("--vehicle", help="vehicle parameter file (TOML); default: the built-in series hybrid")
    a2l.add_argument("--xcp-port", type=in_range(int, 1, 65535), default=DEFAULT_XCP_PORT,
                     help=f"the XCP port the file names (default {DEFAULT_XCP_PORT})")
    return {"cycles": cmd_cycles, "params": cmd_params, "a2l": cmd_a2l}


def cmd_cycles(a) -> int:
    from sim_core.cycles import builtin_names, load_cycle
    print(f"{'name':12s} {'duration_s':>10s} {'distance_km':>11s} {'max_kmh':>8s} {'stops':>5s}")
    for name in builtin_names():
        s = load_cycle(name).summary()
        print(f"{name:12s} {s['duration_s']:10.0f} {s['distance_km']:11.3f} {s['max_speed_kmh']:8.2f} {s['stops']:5d}")
    return 0


def cmd_params(a) -> int:
    from sim_core.paramspec import describe
    from sim_core.params import SECTIONS
    table = {name: describe(cls) for name, cls in SECTIONS.items()}
    if a.json:
        print(json.dumps(table, indent=1))
        return 0
    for section, rows in table.items():
        print(f"[{section}]")
        for r in rows:
            signs = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
            bounds = " ".join(f"{signs[k]}{r[k]}" for k in signs if k in r)
            live = " (live)" if r["live"] else ""
            print(f"  {r['name']:34s} {str(r['default']):>22s} {r['unit']:10s} {bounds:22s} {r['doc']}{live}")
    return 0


def cmd_a2l(a) -> int:
    from ..xcp.a2l import a2l
    from .options import load_vehicle
    print(a2l(load_vehicle(a), port=a.xcp_port), end="")
    return 0
