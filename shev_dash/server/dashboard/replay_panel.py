"""The Replay folder: ControlDesk's measurement replay. The instruments and plots show a
recording while the car goes on (only the driver chooses; the list grows as runs end); what
they show is `shown(live)`: the recording at the cursor, with the live car's state in words."""

from __future__ import annotations

import asyncio
import math
import time

from ...live.snapshot import Snapshot
from ..replay import REPLAY_SPEEDS, Recording, Replay
from .setting import Setting

NO_RECORDING = "(no recorded run yet)"
REPLAYABLE = ("finished", "stopped", "interrupted", "failed")  # a run whose journal is complete
REPLAY_ACTIONS = ("Play recording", "Freeze", "Back to live")  # none named as a Run button
RECORDINGS_LISTED = 50  # the newest runs offered for replay
LIST_EVERY_S = 2.0


class ReplayPanel:
    def __init__(self, dash):
        self.dash = dash
        self.replay: Replay | None = None
        self._listed_at = time.monotonic()

    def build(self, gui) -> None:
        dash = self.dash
        recordings = self.recordings()
        self.replay_in = gui.add_dropdown("Recorded run", recordings, initial_value=recordings[0])
        self.choice = Setting(dash, self.replay_in, self.replay_in.value, lambda v: v in self.recordings())
        self.speed_in = gui.add_dropdown("Replay speed", REPLAY_SPEEDS, initial_value="1")
        self.speed = Setting(dash, self.speed_in, "1", lambda v: v in REPLAY_SPEEDS, then=self._set_speed)
        self.at_in = gui.add_slider("Replay at (s)", 0.0, 1.0, 0.1, 0.0)
        Setting(dash, self.at_in, 0.0, lambda v: self.replay is not None, then=lambda v: self.replay.seek(float(v)))
        self._actions(gui.add_button_group("Replay", REPLAY_ACTIONS))

    def recordings(self) -> tuple[str, ...]:
        """The newest recorded runs that can be replayed (ended, with rows), as `id · cycle · strategy · driver`."""
        store = self.dash.rig.store
        found = tuple(f"{r['id']} · {r['cycle'] or 'manual'} · {r['strategy']} · {r['driver']}"
                      for r in (store.list() if store is not None else []) if r["status"] in REPLAYABLE and (r["sim_time_s"] or 0.0) > 0.0)
        return found[:RECORDINGS_LISTED] or (NO_RECORDING,)

    def refresh(self) -> None:
        now = time.monotonic()
        if now - self._listed_at >= LIST_EVERY_S:
            self._listed_at = now
            self.choice.offer(self.recordings())

    def _set_speed(self, value: str) -> None:
        if self.replay is not None:
            self.replay.set_speed(float(value))

    def _actions(self, group) -> None:
        async def clicked(event) -> None:
            client, action = event.client, group.value
            if not self.dash.allowed(client):
                return
            if action == "Back to live":
                self.replay = None
            elif action == "Freeze":
                if self.replay is not None:
                    self.replay.play(False)
            elif action == "Play recording":
                await self._play(client)

        group.on_click(clicked)

    async def _play(self, client) -> None:
        chosen = self.choice.value  # the driver's choice, checked against the list
        run_id = chosen.split(" ", 1)[0]
        if chosen == NO_RECORDING:
            client.add_notification("Nothing to replay", "no run has been recorded yet", color="yellow")
        elif self.replay is not None and self.replay.recording.run_id == run_id:
            self.replay.play(True)
        else:
            try:
                recording = await asyncio.get_running_loop().run_in_executor(None, Recording.from_store,
                                                                             self.dash.rig.store, run_id)
            except (KeyError, OSError, ValueError) as exc:
                client.add_notification("Cannot replay", f"run {run_id}: {exc}", color="red")
                return
            self.replay = Replay(recording, float(self.speed.value))
            self.at_in.max = max(recording.duration_s, 0.1)

    def shown(self, live: Snapshot) -> tuple[Snapshot, float | None]:
        """What the instruments show: the live snapshot, or during a replay the recording at the
        cursor, with the live car's state in words; and the replay's cursor (None when live)."""
        replay = self.replay
        if replay is None:
            return live, None
        at_s = replay.position_s()
        recording = replay.recording
        state = "playing" if replay.playing else "paused"
        snap = recording.snapshot_at(
            at_s, status="replay", reason=(f"of run {recording.run_id} at {at_s:.1f} of {recording.duration_s:.1f} s "
                                           f"({state}, {replay.speed:g}x); the car: {live.status}"),
            run_id=recording.run_id, cycle=recording.summary.get("cycle"), strategy=recording.summary.get("strategy", "?"),
            driver=recording.summary.get("driver", "?"), time_scale=math.nan)
        return snap, at_s
