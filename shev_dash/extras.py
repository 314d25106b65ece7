"""The optional parts of the install, named once.

The base install drives the car: the model and its compiled kernel, the real-time board,
the dashboard, the API and the CSV/Parquet/MF4 logs. Everything else is an extra of
`pyproject.toml`, and a feature that needs one calls `require(extra)` first, so a user who
lacks it reads one line naming the `pip install` that brings it, not a traceback.
"""

from __future__ import annotations

import importlib.util

from sim_core.errors import InputError

# extra -> (the modules it brings, what it is for); the same names as pyproject.toml's extras
EXTRAS: dict[str, tuple[tuple[str, ...], str]] = {
    "studies": (("dask", "distributed", "optuna", "cryptography"), "sweeps and calibrations on a Dask cluster"),
    "hil": (("can", "cantools"), "the CAN link to an external controller"),
    "fmu": (("pythonfmu",), "exporting the plant as an FMU"),
    "report": (("matplotlib",), "report pages and PDFs"),
}


class MissingExtra(InputError):
    """A feature was asked for whose extra is not installed (`field` is the extra)."""


def missing_modules(extra: str) -> list[str]:
    modules, _ = EXTRAS[extra]
    return [name for name in modules if importlib.util.find_spec(name) is None]


def require(extra: str) -> None:
    """Raise `MissingExtra` naming the install command when a module of `extra` is missing."""
    missing = missing_modules(extra)
    if missing:
        _, purpose = EXTRAS[extra]
        raise MissingExtra(extra, f"{purpose} needs the '{extra}' extra ({', '.join(missing)} not installed): "
                                  f"pip install 'shev-dash[{extra}]'")
