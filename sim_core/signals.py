"""The signal bus: the only things the driver, the controller and the plant exchange.

Names start with the block that produces them (as in Modelica VehicleInterfaces). Each
record has one writer and is updated in place (slots, no per-step allocation).
"""

from __future__ import annotations


class DriverOutput:
    """Driver -> controller: pedal positions, each 0..1."""

    __slots__ = ("accel_pedal", "brake_pedal")

    def __init__(self) -> None:
        self.accel_pedal = 0.0
        self.brake_pedal = 0.0


class ControlCommand:
    """Controller -> plant."""

    __slots__ = ("eng_on", "eng_trq_cmd_nm", "gen_spd_cmd_radps", "mot_trq_cmd_nm", "brk_frc_cmd_n",
                 "apu_pwr_cmd_w", "dem_pwr_w", "dem_trq_nm", "regen_frc_req_n", "mode")

    def __init__(self) -> None:
        self.eng_on = False
        self.eng_trq_cmd_nm = 0.0
        self.gen_spd_cmd_radps = 0.0
        self.mot_trq_cmd_nm = 0.0
        self.brk_frc_cmd_n = 0.0
        self.apu_pwr_cmd_w = 0.0
        self.dem_pwr_w = 0.0
        self.dem_trq_nm = 0.0
        self.regen_frc_req_n = 0.0
        self.mode = "electric"


class PlantMeasurement:
    """Plant -> controller and driver, as sampled at the end of the last plant step."""

    __slots__ = ("veh_spd_mps", "mot_spd_radps", "mot_trq_max_nm", "mot_trq_min_nm", "batt_soc",
                 "batt_volt_v", "batt_pwr_dis_max_w", "batt_pwr_chg_max_w", "eng_state", "eng_spd_radps",
                 "gen_pwr_w", "acc_pwr_w")

    def __init__(self) -> None:
        for name in self.__slots__:
            setattr(self, name, 0.0)
        self.eng_state = "off"
