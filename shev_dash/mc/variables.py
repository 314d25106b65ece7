"""Everything a user can see of a running car, as ControlDesk's variable browser lists it: each
signal with its unit, description and kind, searchable by any of them.

- `recorded`: the catalogue's signals and the rig's real-time ones, in every row the recorder
  takes (at the 10 ms raster): plotted at full rate, in logs, in captures, in trigger
  conditions and calculated signals;
- `drive quality`: SAE J2951's ratings and EPA's tolerance count so far (`dq_...`);
- `energy`: the energy ledger's running terms in kWh (`energy_<item>_kwh`);
- `run`: the run's own figures so far (`RUN_TEXT`: the fuel per distance);
- `calculated`: the user's own (`mc.calculated`).
Drive quality, energy and the run's figures are figures of the live state (the snapshot), sampled where they are
plotted.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from sim_core.catalogue import SIGNALS
from sim_core.drive_quality import FIGURES as QUALITY_FIGURES
from sim_core.simulator import LEDGER_ITEMS

from ..live.pacing import realtime_signals

RECORDED, DRIVE_QUALITY, ENERGY, RUN, CALCULATED = "recorded", "drive quality", "energy", "run", "calculated"
RUN_TEXT = {"fuel_l_per_100km": ("L/100km", "fuel so far per distance driven")}  # fields of the snapshot

QUALITY_TEXT = {  # (unit, description) of each J2951 / EPA figure
    "er_pct": ("%", "energy rating: cycle energy driven against the schedule's (SAE J2951)"),
    "dr_pct": ("%", "distance rating: distance driven against the schedule's (SAE J2951)"),
    "eer_pct": ("%", "energy economy rating: distance per energy against the schedule's (SAE J2951)"),
    "ascr_pct": ("%", "absolute speed change rating (SAE J2951)"),
    "iwr_pct": ("%", "inertial work rating (SAE J2951)"),
    "rmsse_kmh": ("km/h", "RMS speed error against the schedule (SAE J2951)"),
    "cycle_energy_driven_j": ("J", "cycle energy of the driven trace (SAE J2951)"),
    "cycle_energy_target_j": ("J", "cycle energy of the schedule so far (SAE J2951)"),
    "distance_driven_m": ("m", "distance driven, on the 10 Hz trace (SAE J2951)"),
    "distance_target_m": ("m", "distance of the schedule so far (SAE J2951)"),
    "tolerance_violations": ("-", "excursions beyond EPA's 2 mph / 1 s band"),
    "tolerance_violations_1s": ("-", "excursions beyond EPA's band lasting 1 s or more"),
    "tolerance_outside_s": ("s", "time spent beyond EPA's band"),
    "samples_10hz": ("-", "10 Hz samples judged (SAE J2951)"),
}
assert set(QUALITY_TEXT) == set(QUALITY_FIGURES), "every drive-quality figure is described"


@dataclass(frozen=True)
class Variable:
    name: str
    unit: str
    description: str
    kind: str
    expression: str | None = None  # a calculated signal's

    def as_json(self) -> dict:
        return {k: v for k, v in asdict(self).items() if v is not None}

    def matches(self, words: list[str]) -> bool:
        text = f"{self.name} {self.unit} {self.description} {self.kind}".lower()
        return all(word in text for word in words)


def recorded_variables() -> tuple[Variable, ...]:
    return tuple(Variable(sig.name, sig.unit, sig.description, RECORDED) for sig in SIGNALS + realtime_signals(lambda: None))


def figure_variables() -> tuple[Variable, ...]:
    quality = tuple(Variable(f"dq_{name}", *QUALITY_TEXT[name], DRIVE_QUALITY) for name in QUALITY_FIGURES)
    energy = tuple(Variable(f"energy_{item}_kwh", "kWh", f"energy ledger: {item.replace('_', ' ')} since the start", ENERGY)
                   for item in (*LEDGER_ITEMS, "residual"))
    run = tuple(Variable(name, *text, RUN) for name, text in RUN_TEXT.items())
    return quality + energy + run


RECORDED_VARIABLES = recorded_variables()
FIGURE_VARIABLES = figure_variables()
RECORDED_NAMES = frozenset(v.name for v in RECORDED_VARIABLES)
FIGURE_NAMES = frozenset(v.name for v in FIGURE_VARIABLES)


def figure_value(snap, name: str) -> float | None:
    """A drive-quality, energy or run figure of a snapshot (`live.snapshot.Snapshot`), or None."""
    if name in RUN_TEXT:
        value = getattr(snap, name)
        return None if value is None else float(value)
    if name.startswith("dq_"):
        quality = snap.drive_quality
        return None if quality is None else float(quality[name[3:]])
    energies = snap.energy_kwh
    return None if energies is None else float(energies[name[len("energy_"):-len("_kwh")]])


def search(variables, text: str, limit: int = 50) -> list:
    """The variables whose name, unit, description or kind hold every word of `text`."""
    words = [w for w in str(text).lower().split() if w]
    return [v for v in variables if v.matches(words)][:limit]
