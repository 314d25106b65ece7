"""An example of a user's strategy, loaded with `--strategy examples/strategies/soc_hold.py:SocHold`.

A proportional charge-sustaining rule: the APU supplies the bus demand plus a correction
that pulls SOC back to its target, P_apu = P_req + k (SOC_target - SOC), with the engine
off below a minimum useful power. It is a file outside the package: nothing in shev-dash
was edited to add it (see `sim_core/strategies/registry.py` for what a strategy needs).
"""

from dataclasses import dataclass

from sim_core.paramspec import spec


class SocHold:
    name = "soc-hold"

    @dataclass(frozen=True)
    class Params:
        soc_target: float = spec(0.7, "-", "SOC to hold", gt=0.1, lt=0.9, live=True)
        gain_w: float = spec(200000.0, "W", "APU power per unit of SOC error", ge=0, le=2e6, live=True)
        min_power_w: float = spec(4000.0, "W", "below this the engine is asked to stop", ge=0, le=1e5, live=True)

    def __init__(self, params: "SocHold.Params"):
        self.p = params

    def retune(self, params: "SocHold.Params") -> None:
        self.p = params

    def reset(self) -> None:
        pass

    def apu_power_w(self, u) -> float:
        p = self.p
        power = u.demand_power_w + p.gain_w * (p.soc_target - u.soc)
        return power if power >= p.min_power_w else 0.0
