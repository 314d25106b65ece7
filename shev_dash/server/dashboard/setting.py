"""A shared widget of the dashboard that only the driving browser changes: the run settings,
the replay's choices, the calibration to load. Every browser sees one widget; a change from
any other browser (a watcher), or a value off its list, is put back."""

from __future__ import annotations


class Setting:
    """`handle` (a viser widget) with its accepted `value`: a driver's change is taken when it
    passes `check` (and `then(value)` called), any other is put back."""

    def __init__(self, dash, handle, value, check, then=None):
        self.handle, self.value, self.check, self.then = handle, value, check, then
        self._dash = dash
        handle.on_update(self._changed)

    async def _changed(self, event) -> None:
        value = self.handle.value
        # no client: the server's own assignment (a put-back, a new option list), which viser
        # calls back later on its loop; judged then, it could undo a driver's newer change
        if value == self.value or event.client is None:
            return
        if self._dash.allowed(event.client) and self.check(value):
            self.value = value
            if self.then is not None:
                self.then(value)
        else:
            self.handle.value = self.value  # a watcher's change (or an unknown name) is put back

    def offer(self, options: tuple[str, ...]) -> None:
        """Its newest options (a dropdown's); a chosen one stays, the placeholder (or a
        vanished choice) gives way to the first."""
        if tuple(self.handle.options) != options:
            self.handle.options = options
            if self.value not in options:
                self.value = options[0]
                self.handle.value = options[0]
