"""Who moves the pedals, and the check every pedal value passes before it reaches the car."""

from __future__ import annotations

import math
from typing import Any

from sim_core.errors import InputError

# who moves the pedals (`set_pedals`'s source): a script, the dashboard's sliders by viser's
# path or straight to the API's pedal socket (the same sliders, sooner), the /drive page, CAN
PEDAL_SOURCES = ("api", "dashboard sliders", "drive page", "CAN pedal box", "dashboard sliders, direct")
API_PEDALS, DASHBOARD_PEDALS, DRIVE_PAGE_PEDALS, CAN_PEDALS, DASHBOARD_DIRECT = PEDAL_SOURCES


def check_pedal(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(name, f"must be a number in [0, 1], got {value!r}")
    if not math.isfinite(value) or not 0.0 <= value <= 1.0:
        raise InputError(name, f"must be in [0, 1], got {value}")
    return float(value)


def checked_pedals(driver: str, accelerator: Any, brake: Any) -> tuple[float, float]:
    """Both pedals checked, for a run whose driver is `driver` (the PI driver's are its own)."""
    accel, brk = check_pedal("accelerator", accelerator), check_pedal("brake", brake)
    if driver == "pi":
        raise InputError("driver", "the PI driver holds the pedals; start a manual or assist run to drive")
    return accel, brk
