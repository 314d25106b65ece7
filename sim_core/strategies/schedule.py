"""A schedule played back: the APU power asked for at each time, from a list (the optimum's
schedule, `shev-dash optimum --out schedule.json`). The controller still switches the engine
by its own rules (start and stop thresholds, minimum on and off times), so the replay shows
what a forward-facing car does with the schedule.

It runs inside the compiled controller like a built-in strategy: its powers are a table of
the controller's bank (`place`), read by `schedule_apu_power_w`."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import ParameterError
from ..kernel import RecordSpec, kernel_function
from .base import StrategyInputs, StrategyKernel

# `powers`: where the schedule's powers start in the table bank, `count` of them, one per `step_s`
SCHEDULE_CONSTANTS = RecordSpec("ScheduleConstants", ("step_s", "powers", "count"))


@kernel_function
def schedule_apu_power_w(k, tables, u):
    """The power of the schedule's step that time u.time_s lies in (0 W after its end)."""
    i = int(u.time_s / k.step_s + 1e-9)
    return tables[int(k.powers) + i] if i < k.count else 0.0


SCHEDULE_KERNEL = StrategyKernel("schedule", None, SCHEDULE_CONSTANTS, schedule_apu_power_w)


class ScheduleStrategy:
    name = "schedule"
    kernel = SCHEDULE_KERNEL

    def __init__(self, step_s: float, apu_power_w: list[float], bank=None, compiled: bool = False):
        """The schedule of `apu_power_w`, one per `step_s`; its powers in table `bank` (a
        controller's, see `place`), or in a list of its own."""
        if step_s <= 0 or not apu_power_w:
            raise ParameterError("schedule", "needs a step > 0 s and at least one APU power")
        self.step_s, self.powers = float(step_s), [float(p) for p in apu_power_w]
        self.k = SCHEDULE_CONSTANTS.new(compiled, step_s=self.step_s, count=float(len(self.powers)))
        self.bank = bank
        self.k.powers = float(bank.add_values(self.powers)) if bank is not None else 0.0

    @classmethod
    def from_file(cls, path: str | Path) -> "ScheduleStrategy":
        try:
            data = json.loads(Path(path).read_text())
            return cls(data["step_s"], data["apu_power_w"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ParameterError("schedule", f"cannot read {path}: {exc}") from None

    def place(self, bank, compiled: bool) -> "ScheduleStrategy":
        """The same schedule with its powers in `bank` and its records for the `compiled`
        kernel or not: what a controller drives with (`VehicleController(strategy=...)`)."""
        return ScheduleStrategy(self.step_s, self.powers, bank, compiled)

    def apu_power_w(self, u: StrategyInputs) -> float:
        return schedule_apu_power_w(self.k, self.bank.values if self.bank is not None else self.powers, u)

    def reset(self) -> None:
        pass
