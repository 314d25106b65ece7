"""The real-time engine: pacing, control of a run, live inputs, clean stops, logs on disk."""

import gc
import os
import threading
import math
import time

import pytest
from helpers import fifo_allowed, kernel_takes_slices, wait_until

from sim_core.errors import InputError, ParameterError
from sim_core.simulator import ModelError
from shev_dash.live.pedals import check_pedal
from shev_dash.live.realtime import RealtimeRunner
from shev_dash.io.store import RunStore



@pytest.fixture
def store(tmp_path):
    return RunStore(tmp_path / "data")


class FakeClock:
    """Wall time that passes only when the paced thread sleeps: the pacing is judged on it,
    whatever this machine's speed."""

    def __init__(self):
        self.now = 1000.0
        self.slept = 0.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds
        self.slept += seconds
        time.sleep(0.0002)  # let the test's thread run


@pytest.mark.parametrize("scale", [1.0, 2.0, 5.0])
def test_paced_run_keeps_to_the_clock(store, scale):
    clock = FakeClock()
    r = RealtimeRunner(store=store, clock=clock, sleep=clock.sleep, rt_priority=0)
    r.start(cycle="arterial", driver="pi", time_scale=scale)
    assert wait_until(lambda: clock.slept >= 3.0)
    r.stop()
    sim_s, wall_s = r.sim.time_s, clock.now - 1000.0
    # simulated time = time scale x wall time, behind by at most the frame the thread slept
    # through before it saw the stop, plus the part of a plant step a frame leaves (steps are whole)
    assert 0.0 <= scale * wall_s - sim_s <= scale * r.frame_s + r.sim.dt_s + 1e-6
    m = r.metrics.summary()
    assert m["dropped_steps"] == 0 and m["overruns"] == 0 and m["frames"] >= 300
    assert abs(m["drift_max_ms"]) <= scale * r.frame_s * 1000.0
    assert r.status == "stopped" and r.reason == "by the user"  # the status line reads "stopped by the user", once


def test_the_frames_own_work_is_aimed_for(store):
    """At time scale 10 a frame's work (here 40 us of clock per step: about 8 ms a frame) is
    ten times as much simulated time: the steps aim at where the clock will be once they are
    done, so the drift after a frame stays small instead of -work x scale."""

    class WorkingClock(FakeClock):
        def __call__(self):
            self.now += 20e-6  # each reading costs time, as the steps between readings do
            return self.now

    clock = WorkingClock()
    r = RealtimeRunner(store=store, clock=clock, sleep=clock.sleep, rt_priority=0)
    r.start(cycle="arterial", driver="pi", time_scale=10.0)
    assert wait_until(lambda: clock.now - 1000.0 >= 1.0)
    r.metrics.take_window()  # past the first frames, while the average learns the work
    assert wait_until(lambda: clock.now - 1000.0 >= 3.0)
    window = r.metrics.take_window()
    r.stop()
    frame_sim_ms = r.frame_s * 1000.0 * 10.0
    assert r.metrics.overruns == 0 and r.metrics.dropped_steps == 0
    assert window["drift_max_ms"] < 0.25 * frame_sim_ms, window  # without the aim: 40.8 ms (0.41 frames)


def run_with_stalls(store, stalls: list[tuple[float, float]], time_scale: float, until_s: float):
    """A paced PI run on a fake clock that loses `stall_s` of wall time once, at the first
    sleep after `at_s` seconds of sleeping, for each (at_s, stall_s); stopped after `until_s`."""
    clock = FakeClock()
    pending = sorted(stalls)

    def sleep(seconds):
        if pending and clock.slept > pending[0][0]:
            clock.now += pending.pop(0)[1]
        clock.sleep(seconds)

    r = RealtimeRunner(store=store, clock=clock, sleep=sleep, rt_priority=0)
    r.start(cycle="arterial", driver="pi", time_scale=time_scale)
    assert wait_until(lambda: clock.slept >= until_s)
    r.stop()
    return r, clock


def test_a_late_frame_is_caught_up_and_a_long_stall_drops_counted_steps(store):
    """A wake-up 50 ms late is caught up in the next frame; one later than the 250 ms lag
    limit drops the steps beyond it, and says how many."""
    r, clock = run_with_stalls(store, [(1.0, 0.05), (2.0, 0.6)], time_scale=1.0, until_s=3.0)
    m = r.metrics.summary()
    assert m["dropped_steps"] == pytest.approx(350, abs=10)  # 0.6 s late, 0.25 s caught up: 0.35 s of 1 ms steps
    behind = (clock.now - 1000.0) - m["dropped_steps"] * 0.001 - r.sim.time_s
    assert 0.0 <= behind <= r.frame_s + r.sim.dt_s + 1e-6  # everything else was caught up
    # both late wake-ups are kept as stalls, with how late they started; on-time frames are not
    lates = sorted(round(s.wake_late_ms) for s in r.metrics.stall_log.stalls)
    assert lates == [50, 600], lates


def test_a_slow_collection_is_recorded_with_its_thread_and_explains_a_stall():
    from shev_dash.live.stalls import Stall, StallLog, describe
    log = StallLog()
    log.watch_collector()
    try:
        garbage = [[i] for i in range(300_000)]  # enough objects that a full collection takes over a millisecond
        gc_start = time.monotonic()
        gc.collect()
        del garbage
    finally:
        log.unwatch_collector()
    # the allocation may trigger collections of its own; the explicit one starts after gc_start
    slow = [m for m in log.moments if m.what.startswith("gc gen 2 in MainThread") and m.at_s >= gc_start]
    assert slow and slow[0].ms >= 1.0
    stall = Stall(at_s=slow[0].at_s + 0.001, work_ms=12.0, cpu_ms=2.0, worst_step_ms=10.0, wake_late_ms=0.0,
                  steps=100, preempted=0, faults=0)
    assert slow[0] in log.explain(stall)
    # 12 ms of wall time, 2 ms of CPU, neither queued nor blocked: 10 ms the kernel cannot account for
    assert "10.0 ms unexplained" in describe(stall, slow[:1]) and "gc gen 2" in describe(stall, slow[:1])
    waited = stall._replace(blocked=2, queued_ms=1.5)  # it blocked (the lock) and queued: no steal claimed
    assert "2 lock or I/O waits" in describe(waited, []) and "1.5 ms queued" in describe(waited, [])
    assert "unexplained" not in describe(waited, [])
    far = stall._replace(at_s=stall.at_s + 10.0)
    assert log.explain(far) == []


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="reads Linux's per-thread schedstat")
def test_the_census_names_the_thread_that_ran_while_this_one_waited():
    from shev_dash.live.stalls import ThreadCensus, Stall, describe
    census = ThreadCensus()
    started, done, release = threading.Event(), threading.Event(), threading.Event()

    def burn():
        started.wait()
        end = time.thread_time() + 0.05
        while time.thread_time() < end:  # 50 ms of this thread's own CPU time, holding the interpreter lock most of it
            pass
        done.set()
        release.wait()  # an ended thread's counters are gone: it stays until it has been read

    burner = threading.Thread(target=burn, name="burner")
    burner.start()
    try:
        before = census.read(time.monotonic())
        started.set()
        done.wait(10.0)
        after = census.read(time.monotonic())
        ran = dict(census.busiest(before, after, skip=threading.get_native_id()))
    finally:
        release.set()
        burner.join()
        census.close()
    assert ran.get("burner", 0.0) >= 45.0, ran  # schedstat counts ns on a core: 50 ms is 50 ms, not 50 s or 0.05
    assert threading.current_thread().name not in ran  # the waiting thread itself is skipped
    stall = Stall(at_s=0.0, work_ms=30.0, cpu_ms=1.0, worst_step_ms=30.0, wake_late_ms=0.0, steps=10, preempted=0,
                  faults=0, blocked=12, others=(("burner", ran["burner"]),))
    assert "other threads ran burner" in describe(stall, [])


def test_manual_driving_from_another_thread(store):
    r = RealtimeRunner(store=store)
    r.start(cycle=None, driver="manual", time_scale=5.0)
    r.set_pedals(0.6, 0.0)
    assert wait_until(lambda: r.snapshot().signals.vehicle_speed_kmh > 30.0)
    for _ in range(10):  # a pedal device repeats its values: only changes are events
        r.set_pedals(0.0, 0.8)
    assert wait_until(lambda: r.snapshot().signals.vehicle_speed_kmh == 0.0)
    r.stop()
    kinds = [e["kind"] for e in r.events]
    assert kinds.count("pedals") == 2 and kinds[0] == "start" and kinds[-1] == "stopped"
    pedal_events = [e for e in r.events if e["kind"] == "pedals"]
    assert pedal_events[1]["sim_time_s"] > pedal_events[0]["sim_time_s"]


@pytest.mark.parametrize("accel, brake, field", [
    (7, 0, "accelerator"), (float("nan"), 0, "accelerator"), ("0.5", 0, "accelerator"), (0.2, -0.1, "brake"),
    (True, 0, "accelerator"), (0.1, None, "brake"),
])
def test_bad_pedals_rejected_never_applied(accel, brake, field):
    r = RealtimeRunner()
    r.start(cycle=None, driver="manual", time_scale=5.0)
    with pytest.raises(InputError) as err:
        r.set_pedals(accel, brake)
    assert err.value.field == field
    time.sleep(0.1)
    r.stop()
    assert r.sim.pedals.accel_pedal == 0.0 and r.status == "stopped"


def test_pi_mode_refuses_pedals():
    r = RealtimeRunner()
    with pytest.raises(InputError, match="PI driver"):
        r.set_pedals(0.5, 0.0)


def test_live_parameter_change_is_applied_and_recorded():
    r = RealtimeRunner()
    r.start(cycle="arterial", time_scale="max")
    assert r.set_params({"vehicle.mass_kg": 1600.0, "driver.kp_per_mps": 1.0}) == ["driver.kp_per_mps", "vehicle.mass_kg"]
    assert wait_until(lambda: any(e["kind"] == "params" for e in r.events))
    r.stop()
    assert r.sim.params.vehicle.mass_kg == 1600.0 and r.sim.driver.p.kp_per_mps == 1.0
    assert r.sim.vehicle.equivalent_mass_kg > 1600.0
    with pytest.raises(ParameterError, match="motor.inertia_kg_m2: cannot change during a run"):
        r.set_params({"motor.inertia_kg_m2": 0.06})
    with pytest.raises(ParameterError, match="vehicle.mass_kg"):
        r.set_params({"vehicle.mass_kg": -1.0})


def test_pause_resume_and_time_scale():
    r = RealtimeRunner()
    r.start(cycle="arterial", time_scale=5.0)
    assert wait_until(lambda: r.snapshot().sim_time_s > 1.0)
    r.pause()
    assert wait_until(lambda: r.status == "paused")
    frozen = r.snapshot().sim_time_s
    time.sleep(0.3)
    assert r.snapshot().sim_time_s == frozen
    r.resume()
    r.set_time_scale("max")
    assert wait_until(lambda: r.snapshot().sim_time_s > frozen + 20.0)
    r.stop()
    with pytest.raises(InputError, match="time_scale"):
        r.set_time_scale(50)


def exported(store, run_id, fmt) -> bytes:
    from shev_dash.io.export import export_journal
    with store.open_export(run_id, fmt, export_journal) as log:
        return log.read()


@pytest.mark.slow
def test_run_to_the_end_of_the_cycle_saves_the_log(store):
    r = RealtimeRunner(store=store)
    run_id = r.start(cycle="arterial", time_scale="max")
    assert r.wait(timeout=60)
    assert r.status == "finished" and r.reason == "end of cycle"
    row = store.get(run_id)
    assert row["status"] == "finished" and row["fuel_g"] is not None
    for fmt in ("csv", "parquet", "mf4"):
        assert len(exported(store, run_id, fmt)) > 1000
    lines = exported(store, run_id, "csv").decode().splitlines()
    assert len(lines) - 2 == pytest.approx(291 / 0.01, abs=2)  # every 10 ms sample, from the start
    assert lines[1].startswith("s,km/h,") and lines[2].startswith("0.001,")  # the units line, then the rows


def test_model_exception_stops_cleanly_with_log(store, monkeypatch):
    from shev_dash.io.export import read_journal
    r = RealtimeRunner(store=store)
    run_id = r.start(cycle="arterial", time_scale="max")
    original = r.sim.advance

    def failing_advance(steps):  # the model fails 20 s into the run
        if r.sim.step_count >= 20000:
            raise ModelError("battery cannot deliver 1e9 W")
        return original(steps)

    monkeypatch.setattr(r.sim, "advance", failing_advance)
    assert r.wait(timeout=30)
    assert r.status == "error" and "battery cannot deliver" in r.reason
    row = store.get(run_id)
    assert row["status"] == "error" and row["sim_time_s"] > 5.0
    assert read_journal(store.journal(run_id)).num_rows == pytest.approx(2000, abs=2)


@pytest.mark.slow
def test_the_log_streams_through_the_writer_thread_and_memory_holds_a_window_only(store, monkeypatch):
    """The simulation thread only hands blocks over; a slow disk costs it nothing."""
    import threading
    from shev_dash.io import export
    writers = []
    original = export.Journal.append

    def slow_append(self, block):
        writers.append(threading.current_thread().name)
        time.sleep(0.05)
        original(self, block)

    monkeypatch.setattr(export.Journal, "append", slow_append)
    r = RealtimeRunner(store=store)
    run_id = r.start(cycle="arterial", time_scale=5.0)
    assert wait_until(lambda: len(writers) >= 8)
    r.stop()
    assert set(writers) == {"shev-log-writer"}
    assert r.metrics.overruns == 0 and r.metrics.dropped_steps == 0
    assert r.history.blocks == [] and r.history._ring.shape[0] == r.history.window_rows  # nothing kept beyond the window
    rows = export.read_journal(store.journal(run_id)).num_rows
    assert rows == len(r.history) and store.get(run_id)["status"] == "stopped"


def _policy_of(runner):
    import os
    return os.sched_getscheduler(runner._thread.native_id)


def test_paced_thread_runs_in_the_fifo_class_where_allowed():
    import os
    r = RealtimeRunner(rt_priority=12)
    r.start(cycle="arterial", time_scale=1.0)
    assert wait_until(lambda: r.metrics.scheduling != "normal")
    scheduling = r.metrics.scheduling
    policy = _policy_of(r)
    r.set_time_scale("max")  # flat out: no real-time class, the core goes back to the others
    assert wait_until(lambda: r.metrics.scheduling == "normal (time scale max)")
    fast_policy = _policy_of(r)
    r.stop()
    if fifo_allowed(12):
        assert scheduling == "SCHED_FIFO 12" and policy == os.SCHED_FIFO
    elif scheduling.startswith("SCHED_RR"):  # a normal user on a desktop: rtkit gave it, and the words say so
        assert scheduling == "SCHED_RR 12 through rtkit (SCHED_FIFO refused: Operation not permitted)"
        assert policy == os.SCHED_RR | os.SCHED_RESET_ON_FORK
    else:  # refused, and it says why and how to get it
        assert "(SCHED_FIFO refused: " in scheduling and "rtkit" in scheduling and "rtprio 12" in scheduling
        assert policy == os.SCHED_OTHER
    assert fast_policy & ~os.SCHED_RESET_ON_FORK == os.SCHED_OTHER  # the flag rtkit set stays: only CAP_SYS_NICE clears it
    assert r.summary()["realtime"]["scheduling"] == "normal (time scale max)"
    assert [e for e in r.events if e["kind"] == "scheduling"]


def test_probe_tells_what_a_run_will_get_without_changing_the_caller():
    import os
    from shev_dash.live.scheduling import probe_fifo_scheduling
    from shev_dash.live.scheduling import current_slice_ns
    normal = "normal, 0.1 ms EEVDF slice" if kernel_takes_slices() else "normal"
    slice_before = current_slice_ns()
    got = probe_fifo_scheduling(7)
    if fifo_allowed(7):
        assert got == "SCHED_FIFO 7"
    else:  # rtkit's SCHED_RR on a desktop, else normal scheduling with the reasons
        assert got == "SCHED_RR 7 through rtkit (SCHED_FIFO refused: Operation not permitted)" or \
            got.startswith(f"{normal} (SCHED_FIFO refused: ")
    assert os.sched_getscheduler(0) == os.SCHED_OTHER and current_slice_ns() == slice_before
    assert probe_fifo_scheduling(0) == f"{normal} (real-time priority off)"


def test_paced_thread_without_fifo_asks_for_the_short_slice():
    """With the real-time priority off the paced thread stays in normal scheduling; EEVDF
    (Linux 6.12+) takes a slice from any user: the paced thread's is 0.1 ms, the flat-out
    thread's the kernel's default again."""
    import os
    from shev_dash.live.scheduling import SHORT_SLICE_NS, current_slice_ns
    r = RealtimeRunner(rt_priority=0)
    r.start(cycle="arterial", time_scale=1.0)
    assert wait_until(lambda: r.snapshot().scheduling != "normal")
    paced, paced_slice = r.metrics.scheduling, current_slice_ns(r._thread.native_id)
    assert paced.endswith("(real-time priority off)") and _policy_of(r) == os.SCHED_OTHER
    r.set_time_scale("max")
    assert wait_until(lambda: r.metrics.scheduling == "normal (time scale max)")
    fast_slice = current_slice_ns(r._thread.native_id)
    r.stop()
    if not kernel_takes_slices():
        assert paced == "normal (real-time priority off)"
        return
    assert paced == "normal, 0.1 ms EEVDF slice (real-time priority off)" and paced_slice == SHORT_SLICE_NS
    assert fast_slice != SHORT_SLICE_NS


def test_bad_real_time_priorities_are_named():
    for bad in (-1, 100, 2.5, True, "10"):
        with pytest.raises(InputError) as err:
            RealtimeRunner(rt_priority=bad)
        assert err.value.field == "rt_priority"


def test_a_host_that_steals_100_ms_costs_no_step_at_time_scale_10(store):
    """The lag limit is wall time: 100 ms stolen at time scale 10 leaves the simulation 1 s of
    simulated time behind, which the next frame catches up (a limit of 0.25 s of simulated
    time dropped most of it)."""
    r, _ = run_with_stalls(store, [(1.0, 0.1)], time_scale=10.0, until_s=2.0)
    m = r.metrics.summary()
    assert m["dropped_steps"] == 0 and max(round(s.wake_late_ms) for s in r.metrics.stall_log.stalls) == 100


@pytest.mark.slow
def test_thread_that_keeps_overrunning_gives_up_the_real_time_class(monkeypatch):
    """A model too slow for its time scale must not hold a core in the FIFO class (nor keep the
    short slice it asks for without one)."""
    r = RealtimeRunner(frame_s=0.001, rt_priority=10)
    r.start(cycle="arterial", time_scale=1.0)
    original = r.sim.advance

    def slow_advance(steps):
        time.sleep(0.0015 * steps)  # 1.5 ms of work per 1 ms step
        return original(steps)

    monkeypatch.setattr(r.sim, "advance", slow_advance)
    assert wait_until(lambda: r.metrics.scheduling != "normal")
    assert r.metrics.scheduling.startswith("SCHED_FIFO 10" if fifo_allowed(10) else ("normal", "SCHED_RR 10 through rtkit"))
    assert wait_until(lambda: r.metrics.scheduling == "normal (frames overran for 1 s)", timeout=30)
    r.stop()
    assert r.metrics.late_wakeups > 0 and r.metrics.dropped_steps > 0


def test_config_errors_name_the_field():
    r = RealtimeRunner()
    for changes, field in (({"driver": "robot"}, "driver"), ({"strategy": "magic"}, "strategy"),
                           ({"cycle": None, "driver": "pi"}, "cycle"), ({"soc0": 2.0}, "soc0"),
                           ({"time_scale": 0.0}, "time_scale")):
        with pytest.raises(InputError) as err:
            r.start(**changes)
        assert err.value.field == field
    assert r.status == "ready"


def test_check_pedal():
    assert check_pedal("brake", 1) == 1.0
    with pytest.raises(InputError):
        check_pedal("brake", math.inf)


def test_store_rejects_bad_ids(store):
    with pytest.raises(InputError, match="run_id"):
        store.folder("../../etc")
    with pytest.raises(KeyError):
        store.get("20260101-000000-000")


def test_frames_that_never_sleep_still_block_often_enough_for_rtkit():
    """A thread rtkit promoted is killed after 200 ms without blocking (RLIMIT_RTTIME): a
    frame of 100 control periods of 30 ms each (3 s without time to sleep) naps at least every
    50 ms, and a frame with time to spare takes no nap."""
    from shev_dash.live.pacing import LONGEST_RUN_WITHOUT_SLEEP_S, NAP_S, Metrics, Pacer

    clock = FakeClock()
    blocked_at = []

    def sleep(seconds):
        blocked_at.append((clock.now, seconds))
        clock.now += seconds

    class SlowModel:
        steps_per_control, step_count, finished = 10, 0, False

        def advance(self, steps, period_s=0.030):
            clock.now += period_s * steps / 10
            self.step_count += steps
            return steps

    pacer = Pacer(Metrics(), 0.01, 10.0, clock, sleep)
    pacer.start(0.0)
    model = SlowModel()
    pacer.begin_frame(True)
    start = clock.now
    pacer.run_steps(model, 1000)
    marks = [start] + [at for at, _ in blocked_at] + [clock.now]
    assert all(seconds == NAP_S for _, seconds in blocked_at) and len(blocked_at) >= 40
    assert max(b - a for a, b in zip(marks, marks[1:])) <= LONGEST_RUN_WITHOUT_SLEEP_S + 0.030 + 1e-9
    pacer.wait_for_next_frame(1.0, clock.now)
    blocked_at.clear()
    pacer.begin_frame(True)
    model.advance = lambda steps: SlowModel.advance(model, steps, period_s=0.001)
    pacer.run_steps(model, 10)
    assert not blocked_at  # 1 ms of work, 1 ms after a sleep: no nap


def test_rtkit_is_asked_on_its_own_terms_and_its_answers_are_told(monkeypatch):
    """The D-Bus exchange with rtkit (org.freedesktop.RealtimeKit1): its ceiling and its
    RLIMIT_RTTIME are read first, the limit is set before the call, the priority is lowered
    to the ceiling; a refusal, a missing daemon, a bus that does not answer and a missing bus
    are each named."""
    import resource
    from jeepney import new_error, new_method_return
    from shev_dash.live import rtkit

    limits = {"rttime": (resource.RLIM_INFINITY, resource.RLIM_INFINITY)}
    monkeypatch.setattr(rtkit.resource, "getrlimit", lambda which: limits["rttime"])
    monkeypatch.setattr(rtkit.resource, "setrlimit", lambda which, value: limits.update(rttime=value))

    class FakeBus:
        def __init__(self, refuse=None):
            self.refuse, self.calls = refuse, []

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def send_and_get_reply(self, message, timeout):
            fields = message.header.fields
            assert fields[6] == "org.freedesktop.RealtimeKit1" and fields[1] == "/org/freedesktop/RealtimeKit1"
            self.calls.append((fields[3], message.body, limits["rttime"]))
            if fields[3] == "Get":
                value = {"MaxRealtimePriority": ("i", 20), "RTTimeUSecMax": ("x", 200_000)}[message.body[1]]
                return new_method_return(message, "v", (value,))
            if self.refuse:
                return new_error(message, self.refuse, "s", ("Operation not permitted",))
            return new_method_return(message)

    bus = FakeBus()
    assert rtkit.make_thread_realtime(30, thread_id=4242, connect=lambda: bus) == (20, "")
    member, body, limit_then = bus.calls[-1]
    assert member == "MakeThreadRealtime" and body == (4242, 20) and limit_then == (200_000, 200_000)
    assert [c[0] for c in bus.calls[:-1]] == ["Get", "Get"]

    got, why = rtkit.make_thread_realtime(10, connect=lambda: FakeBus("org.freedesktop.DBus.Error.AccessDenied"))
    assert got == 0 and why == "rtkit refused: org.freedesktop.DBus.Error.AccessDenied: Operation not permitted"
    got, why = rtkit.make_thread_realtime(10, connect=lambda: FakeBus("org.freedesktop.DBus.Error.ServiceUnknown"))
    assert (got, why) == (0, "rtkit is not running")

    class SilentBus(FakeBus):
        def send_and_get_reply(self, message, timeout):
            assert timeout <= rtkit.ANSWER_TIMEOUT_S  # a bus that never answers holds the loop this long at most
            raise TimeoutError("no reply")

    got, why = rtkit.make_thread_realtime(10, connect=SilentBus)
    assert got == 0 and why == "rtkit did not answer: TimeoutError: no reply"

    def no_bus():
        raise FileNotFoundError(2, "No such file or directory")

    got, why = rtkit.make_thread_realtime(10, connect=no_bus)
    assert got == 0 and why.startswith("rtkit not reachable: no system bus")


def test_a_normal_user_is_told_what_rtkit_gave_or_why_not(monkeypatch):
    """Where SCHED_FIFO is refused the paced thread's words say what rtkit gave, or why it
    gave nothing beside the administrator's rtprio line."""
    from shev_dash.live import scheduling

    def refuse_fifo(pid, policy, param):
        if policy == os.SCHED_FIFO:
            raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(scheduling.os, "sched_setscheduler", refuse_fifo)
    monkeypatch.setattr(scheduling, "make_thread_realtime", lambda priority: (priority, ""))
    assert scheduling.use_fifo_scheduling(10, through_rtkit=True) == \
        "SCHED_RR 10 through rtkit (SCHED_FIFO refused: Operation not permitted)"
    monkeypatch.setattr(scheduling, "make_thread_realtime", lambda priority: (0, "rtkit is not running"))
    words = scheduling.use_fifo_scheduling(10, through_rtkit=True)
    assert words.startswith("normal (SCHED_FIFO refused: Operation not permitted; rtkit is not running; ")
    assert "rtprio 10" in words
    assert "rtkit" not in scheduling.use_fifo_scheduling(10)  # a helper thread does not ask rtkit
