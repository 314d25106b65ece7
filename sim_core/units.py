"""Unit conversions, each written once. Names say what they turn into what (multiply by them)."""

import math

KMH_PER_MPS = 3.6                       # km/h in one m/s
RPM_PER_RADPS = 60.0 / (2.0 * math.pi)  # rpm in one rad/s
J_PER_KWH = 3.6e6                       # J in one kWh
KELVIN_AT_0C = 273.15                   # K at 0 degC
MPS_PER_MPH = 0.44704                   # m/s in one mph (exact, from 1 mile = 1609.344 m)
KMH_PER_MPH = 1.609344                  # km/h in one mph
N_PER_LBF = 4.4482216152605              # N in one pound-force (exact, from the pound and g_n)
