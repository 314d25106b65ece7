"""What several commands share: the argument types (each refusing what the model would) and
the option groups written once: the car and the run spec's settings, the CAN link, the
cluster, and the progress bar of long runs."""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import time

from sim_core.errors import InputError
from sim_core.simulator import KERNELS

KERNEL_HELP = ("compiled (numba, the default) or python (the same model functions interpreted, for a debugger; "
               "NUMBA_DISABLE_JIT=1 interprets the compiled loop itself)")


def in_range(convert: type, low: float, high: float = math.inf, above_low: bool = False):
    """An argparse type: the text as `convert` (int or float), checked to lie in the range."""
    kind = "a whole number" if convert is int else "a number"
    wanted = f"> {low:g}" if above_low else f">= {low:g}" if high == math.inf else f"in [{low:g}, {high:g}]"

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {kind}, got {text!r}") from None
        if not ((value > low if above_low else value >= low) and value <= high):  # NaN fails too
            raise argparse.ArgumentTypeError(f"must be {wanted}, got {text}")
        return value

    return parse


def checked(rule):
    """An argparse type from one of the model's own rules (so the CLI refuses what the model would)."""
    def parse(text: str):
        try:
            return rule(float(text))
        except ValueError as exc:  # a number that is not one, or the rule's ParameterError
            raise argparse.ArgumentTypeError(str(exc) if isinstance(exc, InputError) else f"must be a number, got {text!r}") from None
    return parse


def soc_value(text: str) -> float:
    from sim_core.blocks.battery import check_soc
    return checked(check_soc)(text)


def plant_step(text: str) -> float:
    from sim_core.simulator import check_plant_step
    return checked(check_plant_step)(text)


positive_float = in_range(float, 0.0, above_low=True)
positive_int = in_range(int, 1)
rt_priority = in_range(int, 0, 99)


def strategy_name(text: str) -> str:
    """An argparse type: a registered strategy's name, or `file.py:ClassName` (loaded and
    registered now; its name is returned)."""
    from sim_core.errors import ParameterError
    from sim_core.strategies import get, registry
    try:
        return registry.load_file(text).name if ".py:" in text else get(text).name
    except ParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def parameter_value(key: str, convert=str):
    """An argparse type: the text (as `convert`) checked as parameter `key`'s own declaration
    checks it."""
    def parse(text: str):
        from sim_core.params import field_of
        from sim_core.paramspec import coerce_field
        try:
            return coerce_field(key.partition(".")[0], field_of(key), convert(text))
        except ValueError as exc:  # a number that is not one, or the parameter's ParameterError
            raise argparse.ArgumentTypeError(str(exc) if isinstance(exc, InputError) else f"must be a number, got {text!r}") from None
    return parse


# how the command line names and reads some of the run spec's settings; any other setting is
# `--<name>`, read as its field's default is
SPEC_OPTIONS: dict[str, dict] = {
    "cycle": {"help": "built-in cycle name or CSV path (default arterial)"},
    "repeat": {"type": positive_int, "help": "drive the cycle N times back to back"},
    "soc0": {"type": soc_value, "help": "initial SOC (default 0.7)"},
    "dt_s": {"flags": ("--dt",), "type": plant_step, "help": "plant step in s (default 0.001)"},
    "kernel": {"choices": KERNELS, "help": KERNEL_HELP},
    "strategy": {"type": strategy_name, "metavar": "NAME|FILE.py:CLASS",
                 "help": "energy-management strategy: a registered name (see `shev-dash params`) or a class in a Python "
                         "file (default from the vehicle file)"},
    "ambient_c": {"flags": ("--ambient-c",), "type": parameter_value("environment.ambient_c", float), "metavar": "T",
                  "help": "air temperature in degC (environment.ambient_c; default the vehicle file's, 25)"},
    "start": {"type": parameter_value("environment.start"), "metavar": "cold|warm",
              "help": "warm (default): the engine at its thermostat; cold: engine and pack soaked at the ambient "
                      "temperature (environment.start)"},
    "overrides": {"flags": ("--set",), "action": "append", "metavar": "SECTION.KEY=VALUE",
                  "help": "override one parameter (repeatable)"},
}


def spec_options(p, run: str, skip: tuple[str, ...] = (), helps: dict | None = None) -> None:
    """The car (`--vehicle`) and every setting of the run spec that a `run` (`runspec.BATCH`,
    `STUDY`) takes, but `skip` (a command's own form of a setting); `helps` replaces one's help."""
    from sim_core.runspec import FIELDS, RunSpec, fields_for
    p.add_argument("--vehicle", help="vehicle parameter file (TOML); default: the built-in series hybrid")
    defaults = RunSpec()
    for name in fields_for(run):
        if name in skip:
            continue
        option = dict(SPEC_OPTIONS.get(name, {}))
        flags = option.pop("flags", (f"--{name.replace('_', '-')}",))
        option["help"] = (helps or {}).get(name, option.get("help", FIELDS[name]["doc"]))
        if "type" not in option and "choices" not in option and "action" not in option:
            default = getattr(defaults, name)
            option["type"] = type(default) if isinstance(default, (int, float)) and not isinstance(default, bool) else str
        default = [] if option.get("action") == "append" else getattr(defaults, name)
        p.add_argument(*flags, dest=name, default=default, **option)


def run_spec(a, run: str, **fixed):
    """The run spec of a command's options (what `spec_options` added), with `fixed` settings."""
    from sim_core.params import parse_override
    from sim_core.runspec import RunSpec, fields_for
    values = {name: getattr(a, name) for name in fields_for(run) if hasattr(a, name)}
    values["overrides"] = [parse_override(text) for text in values.get("overrides", ())]  # each named if it is bad
    return RunSpec(**{**values, **fixed})


def load_vehicle(a):
    """The car a command's `--vehicle` names (the built-in series hybrid by default)."""
    from sim_core.params import load_params
    return load_params(a.vehicle)


def rt_priority_option(p, what: str = "") -> None:
    from ..live.scheduling import DEFAULT_RT_PRIORITY
    p.add_argument("--rt-priority", type=rt_priority, default=DEFAULT_RT_PRIORITY,
                   help=f"{what}SCHED_FIFO priority of the simulation thread while paced (default {DEFAULT_RT_PRIORITY}; "
                        "0: normal scheduling with a short time slice)")


CONTROLLERS = ("builtin", "can", "can-loopback")


def can_options(p, controller: bool = False, pedals: bool = False) -> None:
    """The CAN link's options (python-can interface and channel, the DBC and its mapping)."""
    if controller:
        p.add_argument("--controller", choices=CONTROLLERS, default="builtin",
                       help="builtin; can: commands from an external controller on the bus; can-loopback: the "
                            "reference controller in this process over a virtual bus (the whole DBC path)")
    if pedals:
        p.add_argument("--pedals", choices=("dashboard", "can"), default="dashboard",
                       help="can: manual driving takes the DRIVER_PEDALS frame from a pedal box on the bus")
    p.add_argument("--can-interface", default="virtual", help="python-can interface: virtual (default), socketcan, ...")
    p.add_argument("--can-channel", default="shev-dash", help="the bus channel (vcan0, can0, ...; default shev-dash)")
    p.add_argument("--can-dbc", help="your own DBC file (default: the one shipped, shev_dash/hil/data/shev_dash.dbc)")
    p.add_argument("--can-mapping", help="TOML naming your DBC's messages and signals ([messages], [signals])")
    if controller:
        p.add_argument("--can-hold-ms", type=in_range(float, 0.0, 10000.0), default=50.0,
                       help="hold the last command this long without a valid answer, then the safe state (default 50)")
        p.add_argument("--can-reply-ms", type=in_range(float, 0.1, 10000.0), default=5.0,
                       help="wait this long (wall time) for each answer (default 5; can-loopback: 1000)")


def can_link(a) -> dict:
    """The CAN options as keywords of `can_link.make_controller` (and `serve`)."""
    return {"interface": a.can_interface, "channel": a.can_channel, "dbc": a.can_dbc, "mapping": a.can_mapping,
            "hold_s": a.can_hold_ms / 1000.0, "reply_timeout_s": a.can_reply_ms / 1000.0}


def cluster_options(p, local: str) -> None:
    """Where studies run: threads of this process, a private local Dask cluster (TLS with a
    pair of its own), or an existing one. `local`: the default for this machine's workers."""
    from ..studies.cluster import LOCAL_KINDS
    p.add_argument("--local", choices=LOCAL_KINDS, default=local,
                   help=f"this machine's workers: threads of this process (the compiled model releases the interpreter "
                        f"lock; nothing to start) or a private Dask cluster of worker processes, TLS on 127.0.0.1 with a "
                        f"certificate pair made for it (default {local})")
    p.add_argument("--scheduler", metavar="tls://HOST:8786", help="an existing Dask cluster's scheduler instead")
    for part, what in (("ca", "the CA file"), ("cert", "this client's certificate"), ("key", "this client's key")):
        p.add_argument(f"--scheduler-tls-{part}", metavar="FILE",
                       help=f"--scheduler's TLS: {what} (default: Dask's configuration, distributed.comm.tls.*)")
    p.add_argument("--workers", type=positive_int,
                   help="this machine's workers (default: threads one per core, processes one fewer than the cores)")
    p.add_argument("--dask-dashboard", action="store_true",
                   help="also Dask's dashboard (off by default), reached on 127.0.0.1 with the token only")


def cluster_spec(a, tokens: tuple[str, ...] = ()):
    from ..studies.cluster import ClusterSpec
    return ClusterSpec(scheduler=a.scheduler, workers=a.workers, tls_ca=a.scheduler_tls_ca, tls_cert=a.scheduler_tls_cert,
                       tls_key=a.scheduler_tls_key, dashboard=a.dask_dashboard, tokens=tokens, local=a.local)


@contextlib.contextmanager
def progress_bar(total_sim_s: float, label: str, stream=None, force: bool = False):
    """A progress bar on a terminal (simulated time, real-time factor, time left); yields a
    function taking the share done (0..1), or None when `stream` is not a terminal."""
    stream = stream or sys.stderr
    if not (force or stream.isatty()):
        yield None
        return
    from tqdm import tqdm
    started = time.perf_counter()
    fmt = "{desc} {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s simulated [{elapsed}<{remaining}{postfix}]"
    with tqdm(total=total_sim_s, desc=label, file=stream, bar_format=fmt, dynamic_ncols=True, leave=False) as bar:
        def update(fraction: float) -> None:
            bar.n = min(total_sim_s, fraction * total_sim_s)
            wall = time.perf_counter() - started
            bar.set_postfix_str(f"{bar.n / wall:.0f}x real time" if wall > 0 else "", refresh=False)
            bar.refresh()
        yield update


def drive_seconds(spec) -> float:
    """The simulated seconds of a spec's drive."""
    return spec.drive().duration_s

