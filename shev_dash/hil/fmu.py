"""`shev-dash fmu export`: the plant as an FMI 2.0 co-simulation FMU, built with pythonfmu
from `fmu_plant.py`, with the vehicle file (and the map and rule files it names) in the FMU's
resources, so the FMU reads the same everywhere it is unpacked."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from sim_core.errors import InputError, ParameterError
from sim_core.params import Params, dump_toml, path_keys

from ..extras import require

INPUT_KINDS = ("commands", "pedals")


def export_fmu(params: Params, out: str | Path, inputs: str = "commands", soc0: float = 0.7) -> Path:
    require("fmu")
    from pythonfmu import FmuBuilder
    out = Path(out)
    if out.suffix.lower() != ".fmu":
        raise InputError("out", f"an FMU is written as .fmu, got {out.name!r}")
    if inputs not in INPUT_KINDS:
        raise InputError("inputs", f"must be one of {', '.join(INPUT_KINDS)}, got {inputs!r}")
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        files, changes = [], {}
        for dotted in sorted(path_keys()):  # a map or rule file travels with the FMU, by its own name
            section, key = dotted.split(".")
            value = getattr(getattr(params, section), key)
            if value:
                source = Path(value) if Path(value).is_absolute() else Path(params.base_dir) / value
                if not source.is_file():
                    raise ParameterError(dotted, f"file not found: {source}")
                target = folder / f"{section}-{source.name}"
                shutil.copyfile(source, target)
                files.append(target)
                changes[dotted] = target.name
        (folder / "vehicle.toml").write_text(dump_toml(params.with_overrides(changes) if changes else params))
        (folder / "fmu.toml").write_text(f'inputs = "{inputs}"\nsoc0 = {float(soc0)!r}\n')
        script = folder / "ShevPlant.py"
        shutil.copyfile(Path(__file__).with_name("fmu_plant.py"), script)
        out.parent.mkdir(parents=True, exist_ok=True)
        built = FmuBuilder.build_FMU(script, dest=folder, project_files=[folder / "vehicle.toml", folder / "fmu.toml", *files])
        partial = out.with_name(f".{out.name}.partial")
        shutil.copyfile(built, partial)
        partial.replace(out)  # a half-written FMU never carries the final name
    return out
