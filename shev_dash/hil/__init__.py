"""Hardware in the loop: the controller and the pedals over CAN (`can_link`, with the DBC in
`data/`; the `hil` extra) and the plant exported as an FMU (`fmu`, `fmu_plant`; the `fmu`
extra)."""
