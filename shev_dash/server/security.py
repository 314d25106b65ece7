"""Who may reach, watch and control a running simulation: one access model for the
dashboard, the API and the studies' Dask dashboard, after Jupyter Server's.

- Every request but the health check and the pages' static assets needs a token, on loopback
  too: the session token (drive: pedals, run control, tuning, uploads, deletes, jobs) or the
  view token (watch: every read, never a change; a second screen's link). `serve` prints a
  URL with each, so a local user clicks once; the page sets a cookie (HttpOnly,
  SameSite=Strict) that the servers accept from then on. Scripts send `Authorization: Bearer
  <token>`. A browser without either gets a page saying how to get in.
- A request whose `Origin` is not the server's own origin is refused (a page on another site,
  or on another port of this machine, cannot drive the car), and so is a websocket handshake.
- Bound to loopback, a request whose `Host` is not a loopback name is refused: DNS
  rebinding cannot turn a foreign name into this machine. A Host that is not a plain
  `name[:port]` (`localhost:8000@evil.com`) is refused wherever the server is bound. Bound
  beyond loopback the token is what protects (as Jupyter's allow_remote_access).
- Every answer carries the OWASP secure headers (`SECURITY_HEADERS`).
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import os
import re
import secrets
import threading
from http.cookies import SimpleCookie
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

TOKEN_ENV = "SHEV_DASH_TOKEN"
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")


def is_loopback(host: str) -> bool:
    """True for addresses only this machine can reach ("" and 0.0.0.0 bind every interface)."""
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def new_token() -> str:
    return secrets.token_urlsafe(24)


def token_matches(expected: str, given: str | None) -> bool:
    return isinstance(given, str) and hmac.compare_digest(expected.encode(), given.encode())


HOST_HEADER = re.compile(r"^(\[[0-9a-f:.]+\]|[a-z0-9._-]+)(:[0-9]{1,5})?$")

# OWASP's secure headers: no framing (clickjacking), no type sniffing, no referrer with the
# token in it, and scripts and connections from this origin only (a page's own websocket
# included). Inline styles are allowed (the report's stylesheet and figures carry them; a style
# runs no code); inline scripts are not, but for a page that names its own by hash
# (`script_hash_policy`). viser's page is one file of inline script and styles that builds its
# workers from blobs: its policy (VISER_PAGE_POLICY) allows exactly that, and no other origin.
CONTENT_SECURITY_POLICY = ("default-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
                           "frame-ancestors 'none'; base-uri 'none'; form-action 'self'; object-src 'none'")
VISER_PAGE_POLICY = ("default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' blob:; "
                     "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
                     "worker-src 'self' blob:; connect-src 'self' ws: wss: data: blob:; "
                     "frame-ancestors 'none'; base-uri 'none'; form-action 'self'; object-src 'none'")
SECURITY_HEADERS = {"X-Frame-Options": "DENY", "X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer",
                    "Content-Security-Policy": CONTENT_SECURITY_POLICY}


def script_hash_policy(page: str) -> str:
    """CONTENT_SECURITY_POLICY that also runs the inline scripts of `page` (by their SHA-256)."""
    import base64
    import hashlib
    hashes = " ".join(f"'sha256-{base64.b64encode(hashlib.sha256(body.encode()).digest()).decode()}'"
                      for body in re.findall(r"<script>(.*?)</script>", page, re.S))
    return CONTENT_SECURITY_POLICY.replace("default-src 'self';", f"default-src 'self'; script-src 'self' {hashes};")


def split_host(host_header: str) -> str | None:
    """The host name of a Host header or an origin's netloc, without port or brackets; None
    when it is not a plain `name[:port]` (userinfo, paths, spaces, several ports)."""
    match = HOST_HEADER.match(host_header.strip().lower())
    if match is None:
        return None
    name = match.group(1)
    return name[1:-1] if name.startswith("[") else name


class AccessPolicy:
    """`token` drives; `view_token` (optional) only watches."""

    def __init__(self, token: str, bind_host: str = "127.0.0.1", cookie_scope: int | str = "", view_token: str | None = None):
        for name, value in (("session token", token), ("view token", view_token)):
            if value is not None and len(value) < 8:
                raise ValueError(f"the {name} must have at least 8 characters")
        if view_token is not None and view_token == token:
            raise ValueError("the view token must differ from the session token")
        self.token = token
        self.view_token = view_token
        self.loopback_only = is_loopback(bind_host)
        self.cookie_name = f"shev_dash_token_{cookie_scope}" if cookie_scope != "" else "shev_dash_token"
        self.dashboard_port: int | None = None  # the dashboard's, once it serves (`dashboard_origin_ok`)

    def host_ok(self, host_header: str | None) -> bool:
        if not host_header:
            return False
        name = split_host(host_header)
        if name is None:
            return False
        return is_loopback(name) if self.loopback_only else True

    def origin_ok(self, origin: str | None, host_header: str | None) -> bool:
        """Same origin as the request, or no Origin at all (not a browser)."""
        if origin is None:
            return True
        parts = urlsplit(origin)
        return parts.scheme in ("http", "https") and bool(host_header) and parts.netloc.lower() == host_header.strip().lower()

    def dashboard_origin_ok(self, origin: str | None) -> bool:
        """A page of this rig's own dashboard (its port, a host name this policy serves): the
        one other origin the API's pedal socket takes, so the dashboard's sliders reach the car
        without viser's round trip. Never for any other endpoint."""
        if origin is None or self.dashboard_port is None:
            return False
        parts = urlsplit(origin)
        try:
            port = parts.port
        except ValueError:
            return False
        return (parts.scheme in ("http", "https") and port == self.dashboard_port
                and parts.path in ("", "/") and self.host_ok(parts.netloc))

    def refusal(self, host_header: str | None, origin: str | None) -> tuple[int, str, str] | None:
        """(status, field, message) for a request whose Host or Origin may not pass, else None:
        the one answer of all three servers (the API, the dashboard, Dask's dashboard)."""
        if not self.host_ok(host_header):
            return 403, "host", f"unknown Host {host_header!r}: this server answers to its loopback names only"
        if not self.origin_ok(origin, host_header):
            return 403, "origin", "requests from pages of another origin are refused"
        return None

    def token_ok(self, given: str | None) -> bool:
        """May drive: the session token."""
        return token_matches(self.token, given)

    def may_watch(self, given: str | None) -> bool:
        """May read: the session token or the view token."""
        return self.token_ok(given) or (self.view_token is not None and token_matches(self.view_token, given))

    def given_token(self, headers, query: str = "") -> str | None:
        """The token a request carries: `?token=`, `Authorization: Bearer`, or our cookie."""
        from_query = parse_qs(query).get("token")
        if from_query:
            return from_query[0]
        auth = headers.get("authorization") or headers.get("Authorization") or ""
        if auth.startswith("Bearer "):
            return auth[7:]
        cookie = headers.get("cookie") or headers.get("Cookie")
        if cookie:
            jar = SimpleCookie()
            with contextlib.suppress(Exception):
                jar.load(cookie)
            if self.cookie_name in jar:
                return jar[self.cookie_name].value
        return None

    def set_cookie_header(self, given: str | None = None) -> str:
        """The cookie that keeps `given` (a token this policy knows; the session token by default)."""
        token = given if given is not None and self.may_watch(given) else self.token
        return f"{self.cookie_name}={token}; Path=/; HttpOnly; SameSite=Strict"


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


def resolve_token(given: str | None) -> str:
    """The session token: `--token`, else $SHEV_DASH_TOKEN, else a fresh one."""
    token = given or os.environ.get(TOKEN_ENV) or new_token()
    if len(token) < 8:
        from sim_core.errors import InputError
        raise InputError("token", "must have at least 8 characters")
    return token


def write_token_file(data_dir: Path, token: str, name: str = "token") -> Path:
    """`<data-dir>/token` (or `name`), readable by this user only (as Jupyter writes its runtime file)."""
    path = Path(data_dir) / name
    tmp = path.with_name(f".{name}.{os.getpid()}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
    os.replace(tmp, path)
    return path


# ----- the dashboard's websocket server ------------------------------------------------------------

_PATCH_LOCK = threading.Lock()


@contextlib.contextmanager
def gated_websocket_server(gate, max_message_bytes: int, routes: dict | None = None):
    """viser 1.1 serves its page and its websocket through `websockets.asyncio.server.serve`,
    with a `process_request` hook of its own, and has no option to check an Origin, a Host or
    a token. While a ViserServer is constructed (its constructor returns once the server is
    bound), `serve` is wrapped so that `gate(viser_hook)` sees every request first, and a
    client's message may have `max_message_bytes` (viser allows 50 MiB, for renders sent back
    by the browser; an upload comes in parts of 512 KiB). A websocket whose path is in
    `routes` (path -> coroutine of the connection) is served by that coroutine, not by viser,
    once the same gate has let it in."""
    import websockets.asyncio.server as ws_server
    routes = routes or {}
    with _PATCH_LOCK:
        original = ws_server.serve

        def serve(handler, *args, process_request=None, **kwargs):
            kwargs["max_size"] = max_message_bytes

            async def routed(connection):
                own = routes.get(connection.request.path.partition("?")[0])
                return await (own or handler)(connection)

            return original(routed, *args, process_request=gate(process_request), **kwargs)

        ws_server.serve = serve
        try:
            yield
        finally:
            ws_server.serve = original
