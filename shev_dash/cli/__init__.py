"""The command line (`shev-dash`): one module per command (its parser and its handler), the
options several share written once in `options`, and here the program around them."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from sim_core.errors import InputError
from sim_core.simulator import ModelError

from . import bench, drive, hil, info, optimum, report, serve, studies

COMMAND_MODULES = (serve, optimum, hil, drive, studies, report, info, bench)


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    """The parser, and the handler of each subcommand by name."""
    ap = argparse.ArgumentParser(prog="shev-dash", description="Real-time testing of series-hybrid energy-management strategies.")
    sub = ap.add_subparsers(dest="command")
    handlers = {}
    for module in COMMAND_MODULES:
        handlers.update(module.add_parsers(sub))
    return ap, handlers


def main(argv: list[str] | None = None) -> int:
    """The program (`argv` None: the command line) or a call with the given arguments."""
    parser, handlers = build_parser()
    as_program = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help")):
        argv = ["serve"] + argv  # `shev-dash [--port ...]` is `shev-dash serve [--port ...]`
    a = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
    try:
        return handlers[a.command](a)
    except InputError as exc:
        print(f"shev-dash: error: {exc}", file=sys.stderr)
        return 2
    except ModelError as exc:
        print(f"shev-dash: the model stopped: {exc}" + _log_note(a, "log so far in"), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if as_program:  # on the way out, the log written: a further Ctrl-C or SIGTERM changes nothing
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print("shev-dash: interrupted" + _log_note(a, "log so far written to"), file=sys.stderr)
        return 130


def _log_note(a, words: str) -> str:
    """What became of the log after an interruption: only a file that exists is called written."""
    log = getattr(a, "log", None)
    if not log:
        return ""
    return f"; {words} {log}" if Path(log).exists() else f"; no log was written to {log}"


def _terminate(signum, frame):
    """SIGTERM ends a command the way Ctrl-C does, so logs are written on the way out."""
    raise KeyboardInterrupt("terminated")
