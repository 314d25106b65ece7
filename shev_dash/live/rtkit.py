"""Real-time priority for a normal user, through RealtimeKit (rtkit) on the system bus.

Desktop Linux (GNOME, KDE, anything with PipeWire or PulseAudio) runs `rtkit-daemon`, which
moves a thread of a user in an active session into `SCHED_RR` on request, the way audio
servers get their real-time threads without root or an `rtprio` limit. Its terms
(`org.freedesktop.RealtimeKit1`, rtkit's README): the priority at most its
`MaxRealtimePriority` (20 by default); the asking process's `RLIMIT_RTTIME` hard limit set and
at most `RTTimeUSecMax` (200 ms by default), so that a thread that spins that long without
blocking is killed by the kernel instead of taking the machine; the thread gets
`SCHED_RESET_ON_FORK`. The paced loop blocks at least every `pacing.LONGEST_RUN_WITHOUT_SLEEP_S`
for that reason.

jeepney (pure Python, no other dependency) speaks D-Bus; without it, without a system bus or
without rtkit, `make_thread_realtime` says which.
"""

from __future__ import annotations

import resource
import threading

RTKIT = dict(object_path="/org/freedesktop/RealtimeKit1", bus_name="org.freedesktop.RealtimeKit1")
INTERFACE = "org.freedesktop.RealtimeKit1"
# The loop asks at the start of a paced run, in its own thread: 3-4 ms here (25 ms when the bus
# first starts rtkit). A bus that does not answer costs at most this per step of the exchange.
ANSWER_TIMEOUT_S = 0.25


def open_system_bus():
    """A blocking jeepney connection to the system bus."""
    from jeepney.io.blocking import open_dbus_connection
    return open_dbus_connection(bus="SYSTEM", auth_timeout=ANSWER_TIMEOUT_S)


def _call(connection, interface: str, member: str, signature: str, body: tuple):
    """One method call to rtkit; its reply's body, or RuntimeError with the error's name and text."""
    from jeepney import DBusAddress, MessageType, new_method_call
    reply = connection.send_and_get_reply(new_method_call(DBusAddress(**RTKIT, interface=interface), member, signature, body),
                                          timeout=ANSWER_TIMEOUT_S)
    if reply.header.message_type == MessageType.error:
        name = reply.header.fields.get(4, "error")  # HeaderFields.error_name
        raise RuntimeError(f"{name}: {reply.body[0] if reply.body else ''}".rstrip(": "))
    return reply.body


def _property(connection, name: str) -> int:
    (_signature, value), = _call(connection, "org.freedesktop.DBus.Properties", "Get", "ss", (INTERFACE, name))
    return int(value)


def make_thread_realtime(priority: int, thread_id: int | None = None, connect=open_system_bus) -> tuple[int, str]:
    """Ask rtkit for `SCHED_RR` at `priority` (lowered to rtkit's ceiling) for `thread_id` (the
    calling thread by default); sets the process's `RLIMIT_RTTIME` to rtkit's limit first.
    Returns (the priority got, "") or (0, why not, in words)."""
    thread_id = thread_id or threading.get_native_id()
    try:
        connection = connect()
    except ImportError:
        return 0, "rtkit not tried: jeepney is not installed"
    except Exception as exc:  # no system bus: a container, a server without D-Bus
        return 0, f"rtkit not reachable: no system bus ({type(exc).__name__}: {exc})"
    try:
        with connection:
            ceiling = _property(connection, "MaxRealtimePriority")
            rttime_us = _property(connection, "RTTimeUSecMax")
            got = min(priority, ceiling)
            _soft, hard = resource.getrlimit(resource.RLIMIT_RTTIME)
            if hard == resource.RLIM_INFINITY or hard > rttime_us:
                resource.setrlimit(resource.RLIMIT_RTTIME, (rttime_us, rttime_us))
            _call(connection, INTERFACE, "MakeThreadRealtime", "tu", (thread_id, got))
    except RuntimeError as exc:
        if "ServiceUnknown" in str(exc) or "NameHasNoOwner" in str(exc):
            return 0, "rtkit is not running"
        return 0, f"rtkit refused: {exc}"
    except (OSError, TimeoutError, ValueError) as exc:
        return 0, f"rtkit did not answer: {type(exc).__name__}: {exc}"
    return got, ""
