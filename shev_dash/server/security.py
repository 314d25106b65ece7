"""The servers' pages and sockets under the access model (`shev_dash.access`): the page a
browser without a token gets, viser's page policy, and the dashboard's websocket server, whose
every handshake the access model sees first.
"""

from __future__ import annotations

import contextlib
import threading

# viser's page is one file of inline script and styles that builds its workers from blobs: its
# policy allows exactly that, and no other origin
VISER_PAGE_POLICY = ("default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' blob:; "
                     "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
                     "worker-src 'self' blob:; connect-src 'self' ws: wss: data: blob:; "
                     "frame-ancestors 'none'; base-uri 'none'; form-action 'self'; object-src 'none'")


def how_to_get_in_page(server: str, token_file: str | None) -> str:
    """What a browser without a token sees instead of a page."""
    import html
    where = f" or read the token from <code>{html.escape(token_file)}</code> (this user only)" if token_file else ""
    return ("<!doctype html><html lang='en'><head><meta charset='utf-8'><title>shev-dash: token needed</title></head>"
            "<body style='font-family:sans-serif;max-width:40em;margin:3em auto'>"
            f"<h1>shev-dash {html.escape(server)}: a token is needed</h1>"
            "<p>This rig answers only browsers that carry its token. Open the URL that "
            "<code>shev-dash serve</code> printed when it started (it has <code>?token=...</code> in it)"
            f"{where}. A <em>view</em> URL lets you watch without driving.</p></body></html>")


# ----- the dashboard's websocket server ------------------------------------------------------------

_PATCH_LOCK = threading.Lock()
REFUSED_MESSAGES_NOTED_S = 10.0  # a malformed message is noted in one line at most this often


class _RefusedMessages:
    """One line on stderr for the browsers' malformed messages, at most every
    REFUSED_MESSAGES_NOTED_S with a count (viser's handler raised on each, and the server
    printed a traceback per connection: a watcher could fill the log)."""

    def __init__(self):
        self.count, self.noted_at = 0, float("-inf")
        self._lock = threading.Lock()

    def note(self, exc: Exception) -> None:
        import sys
        import time
        with self._lock:
            self.count += 1
            now = time.monotonic()
            if now - self.noted_at < REFUSED_MESSAGES_NOTED_S:
                return
            count, self.count, self.noted_at = self.count, 0, now
        print(f"shev-dash dashboard: closed a browser connection that sent a malformed message "
              f"({type(exc).__name__}: {str(exc)[:100]}); {count} in the last {REFUSED_MESSAGES_NOTED_S:.0f} s", file=sys.stderr,
              flush=True)


refused_messages = _RefusedMessages()


@contextlib.contextmanager
def gated_websocket_server(gate, max_message_bytes: int, routes: dict | None = None):
    """viser 1.1 serves its page and its websocket through `websockets.asyncio.server.serve`,
    with a `process_request` hook of its own, and has no option to check an Origin, a Host or
    a token. While a ViserServer is constructed (its constructor returns once the server is
    bound), `serve` is wrapped so that `gate(viser_hook)` sees every request first, and a
    client's message may have `max_message_bytes` (viser allows 50 MiB, for renders sent back
    by the browser; an upload comes in parts of 512 KiB). A websocket whose path is in
    `routes` (path -> coroutine of the connection) is served by that coroutine, not by viser,
    once the same gate has let it in. A connection whose handler fails on what the browser
    sent is closed (1003) and noted in one line (`refused_messages`), never a traceback."""
    import websockets.asyncio.server as ws_server
    import websockets.exceptions
    routes = routes or {}
    with _PATCH_LOCK:
        original = ws_server.serve

        def serve(handler, *args, process_request=None, **kwargs):
            kwargs["max_size"] = max_message_bytes

            async def routed(connection):
                own = routes.get(connection.request.path.partition("?")[0])
                try:
                    return await (own or handler)(connection)
                except (websockets.exceptions.ConnectionClosed, OSError):
                    return None
                except Exception as exc:  # a message viser cannot read (junk, text, an unknown type): that socket closes
                    refused_messages.note(exc)
                    await connection.close(1003, "malformed message")

            return original(routed, *args, process_request=gate(process_request), **kwargs)

        ws_server.serve = serve
        try:
            yield
        finally:
            ws_server.serve = original
