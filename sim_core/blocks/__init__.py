"""One module per block of the SHEV block diagram; `sim_core.simulator` wires them."""
