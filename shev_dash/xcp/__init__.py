"""XCP and its A2L: the rig as measurement and calibration tools see it."""

DEFAULT_XCP_PORT = 5555  # the XCP on Ethernet port the A2L names unless told otherwise
