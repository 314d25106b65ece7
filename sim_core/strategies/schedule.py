"""A schedule played back: the APU power asked for at each time, from a list (the optimum's
schedule, `shev-dash optimum --out schedule.json`). The controller still switches the engine
by its own rules (start and stop thresholds, minimum on and off times), so the replay shows
what a forward-facing car does with the schedule."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import ParameterError
from .base import StrategyInputs


class ScheduleStrategy:
    name = "schedule"

    def __init__(self, step_s: float, apu_power_w: list[float]):
        if step_s <= 0 or not apu_power_w:
            raise ParameterError("schedule", "needs a step > 0 s and at least one APU power")
        self.step_s, self.powers = float(step_s), [float(p) for p in apu_power_w]

    @classmethod
    def from_file(cls, path: str | Path) -> "ScheduleStrategy":
        try:
            data = json.loads(Path(path).read_text())
            return cls(data["step_s"], data["apu_power_w"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ParameterError("schedule", f"cannot read {path}: {exc}") from None

    def apu_power_w(self, u: StrategyInputs) -> float:
        k = int(u.time_s / self.step_s + 1e-9)
        return self.powers[k] if k < len(self.powers) else 0.0

    def reset(self) -> None:
        pass
