"""A wait that says nothing itself (the model's first compilation) is said on the terminal."""

import io
import re
import time

from shev_dash.progress import still_working


def test_a_silent_wait_is_told_while_it_lasts_and_when_it_ends():
    stream = io.StringIO()
    with still_working(stream, "compiling", "10-40 s on 2 cores", every_s=0.05):
        time.sleep(0.28)
    lines = stream.getvalue().splitlines()
    ticks = [line for line in lines if re.fullmatch(r"  compiling: \d+ s so far \(10-40 s on 2 cores\)", line)]
    assert 3 <= len(ticks) <= 6 and len(lines) == len(ticks) + 1
    assert re.fullmatch(r"  compiling: done in 0\.[2-9] s; the next start loads it", lines[-1])
    quiet = io.StringIO()
    with still_working(quiet, "compiling", "", every_s=10.0):
        pass
    assert quiet.getvalue().count("\n") == 1  # a short wait: only its end


def test_a_process_age_counts_from_the_interpreters_start():
    """`optimum` prints its wall time from the process's start: a process that waited 0.6 s
    before asking is at least that old, in seconds (not clock ticks), and not a minute."""
    import subprocess
    import sys
    code = "import time; time.sleep(0.6); from shev_dash.progress import process_age_s; print(process_age_s())"
    age_s = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert 0.6 <= age_s < 60.0, age_s
