"""Data sets, as INCA's: named parameter sets a user lists, compares and applies. `live` is the
car's set now; saved sets are files in the data directory (`datasets/<name>.toml`, written
whole), imported from TOML or DCM; a finished calibration's best set is `best-<study id>`.
Two sets are compared parameter by parameter, exactly or within a relative tolerance;
exported as TOML or DCM (`mc.dcm`).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from sim_core.cache import write_atomically
from sim_core.errors import InputError, toml_of
from sim_core.params import Params, dump_toml, field_of, load_params, path_keys, refuse_paths

from . import dcm

NAME = re.compile(r"^[A-Za-z0-9_-]{1,40}$")
LIVE = "live"
BEST = "best-"
FORMATS = ("toml", "dcm")


def check_dataset_name(name) -> str:
    if not isinstance(name, str) or not NAME.match(name) or name == LIVE or name.startswith(BEST):
        raise InputError("name", f"a data set's name is 1-40 letters, digits, - or _ (not {LIVE!r} nor {BEST}...), got {name!r}")
    return name


def flat(params: Params) -> dict:
    """Every parameter by `section.key` (a table as a tuple)."""
    out = {}
    for section, values in params.to_dict().items():
        if isinstance(values, dict):
            for key, value in values.items():
                out[f"{section}.{key}"] = tuple(value) if isinstance(value, list) else value
    return out


def same(a, b, rtol: float) -> bool:
    if isinstance(a, tuple) or isinstance(b, tuple):
        return isinstance(a, tuple) and isinstance(b, tuple) and len(a) == len(b) and all(same(x, y, rtol) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool) or isinstance(a, str) or isinstance(b, str):
        return a == b
    if a == b:
        return True
    return rtol > 0 and math.isfinite(a) and math.isfinite(b) and abs(a - b) <= rtol * max(abs(a), abs(b))


def compare(a: Params, b: Params, rtol: float = 0.0) -> list[dict]:
    """The parameters whose values differ (beyond `rtol`, relative), each with both values and
    its unit, in the sets' order."""
    if isinstance(rtol, bool) or not isinstance(rtol, (int, float)) or not 0.0 <= rtol < 1.0:
        raise InputError("rtol", f"must be a relative tolerance in [0, 1), got {rtol!r}")
    fa, fb = flat(a), flat(b)
    out = []
    for key in dict.fromkeys([*fa, *fb]):
        va, vb = fa.get(key), fb.get(key)
        if not same(va, vb, rtol):
            out.append({"key": key, "a": list(va) if isinstance(va, tuple) else va, "b": list(vb) if isinstance(vb, tuple) else vb,
                        "unit": field_of(key).metadata.get("unit", "")})
    return out


def _paths_kept(changes: dict, base: Params) -> dict:
    """`changes` without the file paths it gives as the live set has them (an export of it
    carries them; only a different path is refused)."""
    live = flat(base)
    return {k: v for k, v in changes.items() if not (k in path_keys() and v == live.get(k))}


class DataSets:
    """The data sets of a data directory; `live()` gives the car's set now, `best(id)` a
    calibration's best file (or None)."""

    def __init__(self, folder: Path, live, best=None):
        self.folder, self._live, self._best = Path(folder), live, best

    def list(self, calibrations: list[str] = ()) -> list[dict]:
        saved = sorted(p.stem for p in self.folder.glob("*.toml") if NAME.match(p.stem)) if self.folder.exists() else []
        return ([{"name": LIVE, "kind": "live"}] + [{"name": n, "kind": "saved"} for n in saved]
                + [{"name": f"{BEST}{study}", "kind": "calibration"} for study in calibrations])

    def get(self, name: str) -> Params:
        if name == LIVE:
            return self._live()
        if isinstance(name, str) and name.startswith(BEST) and self._best is not None:
            path = self._best(name[len(BEST):])
            if path is None or not Path(path).exists():
                raise KeyError(name)
            return load_params(path)
        path = self.folder / f"{check_dataset_name(name)}.toml"
        if not path.exists():
            raise KeyError(name)
        return load_params(path)

    def save(self, name: str, params: Params) -> Path:
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"{check_dataset_name(name)}.toml"
        write_atomically(path, dump_toml(params).encode())
        return path

    def delete(self, name: str) -> None:
        try:
            (self.folder / f"{check_dataset_name(name)}.toml").unlink()
        except FileNotFoundError:
            raise KeyError(name) from None

    def imported(self, text: str, fmt: str) -> Params:
        """A set from the network (TOML, whole or in part, or DCM blocks) on top of the live
        set: every value checked by its declaration, no file path the live car does not have."""
        base = self._live()
        if fmt == "dcm":
            changes = _paths_kept(dcm.params_changes(dcm.read(text)), base)
            refuse_paths(changes, base)
            return base.with_overrides(changes)
        if fmt != "toml":
            raise InputError("format", f"must be one of {', '.join(FORMATS)}, got {fmt!r}")
        data = toml_of(text, "data set")
        changes = {}
        for section, values in data.items():
            if not isinstance(values, dict):
                raise InputError(section, "must be a table of parameters ([section] with key = value lines)")
            changes.update((f"{section}.{key}", value) for key, value in values.items())
        changes = _paths_kept(changes, base)
        refuse_paths(changes, base)
        return base.with_overrides(changes)

    def exported(self, name: str, fmt: str) -> str:
        params = self.get(name)
        if fmt == "dcm":
            return dcm.write(dcm.params_entries(params), f"shev-dash data set {name}")
        if fmt != "toml":
            raise InputError("format", f"must be one of {', '.join(FORMATS)}, got {fmt!r}")
        return dump_toml(params)
