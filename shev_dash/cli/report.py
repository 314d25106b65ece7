"""`shev-dash report`: a report (HTML or PDF) of a run or a log file, or a comparison of several."""

from __future__ import annotations

from pathlib import Path

from sim_core.errors import InputError


def add_parsers(sub) -> dict:
    report = sub.add_parser("report", help="a report (HTML or PDF) of a run or a log file, or a comparison of several")
    report.add_argument("sources", nargs="+", metavar="RUN|LOG",
                        help="a run id from the data directory, or a log file (.csv, .parquet, .mf4 with its .json sidecar)")
    report.add_argument("--out", default="report.html", help="report.html or report.pdf (default report.html)")
    report.add_argument("--data-dir", help="where the runs are (default ~/.local/share/shev-dash)")
    return {"report": cmd_report}


def cmd_report(a) -> int:
    from ..io.report import ReportError, from_log, from_store, write_report
    from ..io.store import RUN_ID, RunStore
    store = None
    runs = []
    try:
        for source in a.sources:
            if RUN_ID.fullmatch(source) and not Path(source).exists():
                if store is None:
                    from ..server.serve import default_data_dir
                    store = RunStore(a.data_dir or default_data_dir(), read_only=True)  # a server may be using it
                try:
                    runs.append(from_store(store, source))
                except (KeyError, FileNotFoundError):
                    raise InputError("run", f"no run {source} with a log in {store.root}") from None
            else:
                runs.append(from_log(source))
        out = write_report(runs, a.out)
    except ReportError as exc:
        raise InputError("report", str(exc)) from None
    print(f"report written to {out}")
    return 0
