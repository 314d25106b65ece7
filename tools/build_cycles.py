"""Write the SAE J1376 phases (Arterial, CBD, Commuter) into cycles/ from their structure.

    python tools/build_cycles.py
"""

from pathlib import Path

from sim_core.cycles import write_cycle_csv
from sim_core.sae_j1376 import PHASES

if __name__ == "__main__":
    out = Path(__file__).resolve().parent.parent / "cycles"
    for name, build in PHASES.items():
        cycle = build()
        (out / f"{name}.csv").write_text(write_cycle_csv(cycle))
        print(f"{name}: {cycle.summary()}")
