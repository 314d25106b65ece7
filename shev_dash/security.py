"""Who may reach and who may control a running simulation: one access model for the
dashboard and the API, after Jupyter Server's.

- Every control (pedals, run control, tuning, uploads, deletes, batch jobs) needs the session
  token, on loopback too. `serve` prints the dashboard URL with the token in it, so a local
  user clicks once; the page sets a cookie (HttpOnly, SameSite=Strict) that both servers
  accept from then on. Scripts send `Authorization: Bearer <token>`.
- A request whose `Origin` is not the server's own origin is refused (a page on another site,
  or on another port of this machine, cannot drive the car), and so is a websocket handshake.
- Bound to loopback, a request whose `Host` is not a loopback name is refused: DNS
  rebinding cannot turn a foreign name into this machine. Bound beyond loopback the token
  is what protects (as Jupyter's allow_remote_access).
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import os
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


def split_host(host_header: str) -> str:
    """The host name of a Host header or an origin's netloc, without port or brackets."""
    host = host_header.strip().lower()
    if host.startswith("["):
        return host[1:host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


class AccessPolicy:
    def __init__(self, token: str, bind_host: str = "127.0.0.1", cookie_scope: int | str = ""):
        if not token or len(token) < 8:
            raise ValueError("the session token must have at least 8 characters")
        self.token = token
        self.loopback_only = is_loopback(bind_host)
        self.cookie_name = f"shev_dash_token_{cookie_scope}" if cookie_scope != "" else "shev_dash_token"

    def host_ok(self, host_header: str | None) -> bool:
        if not host_header:
            return False
        return is_loopback(split_host(host_header)) if self.loopback_only else True

    def origin_ok(self, origin: str | None, host_header: str | None) -> bool:
        """Same origin as the request, or no Origin at all (not a browser)."""
        if origin is None:
            return True
        parts = urlsplit(origin)
        return parts.scheme in ("http", "https") and bool(host_header) and parts.netloc.lower() == host_header.strip().lower()

    def token_ok(self, given: str | None) -> bool:
        return token_matches(self.token, given)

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

    def set_cookie_header(self) -> str:
        return f"{self.cookie_name}={self.token}; Path=/; HttpOnly; SameSite=Strict"


def resolve_token(given: str | None) -> str:
    """The session token: `--token`, else $SHEV_DASH_TOKEN, else a fresh one."""
    token = given or os.environ.get(TOKEN_ENV) or new_token()
    if len(token) < 8:
        from sim_core.errors import InputError
        raise InputError("token", "must have at least 8 characters")
    return token


def write_token_file(data_dir: Path, token: str) -> Path:
    """`<data-dir>/token`, readable by this user only (as Jupyter writes its runtime file)."""
    path = Path(data_dir) / "token"
    tmp = path.with_name(f".token.{os.getpid()}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
    os.replace(tmp, path)
    return path


# ----- the dashboard's websocket server ------------------------------------------------------------

_PATCH_LOCK = threading.Lock()


@contextlib.contextmanager
def gated_websocket_server(gate):
    """viser 1.1 serves its page and its websocket through `websockets.asyncio.server.serve`,
    with a `process_request` hook of its own, and has no option to check an Origin, a Host or
    a token. While a ViserServer is constructed (its constructor returns once the server is
    bound), `serve` is wrapped so that `gate(viser_hook)` sees every request first."""
    import websockets.asyncio.server as ws_server
    with _PATCH_LOCK:
        original = ws_server.serve

        def serve(*args, process_request=None, **kwargs):
            return original(*args, process_request=gate(process_request), **kwargs)

        ws_server.serve = serve
        try:
            yield
        finally:
            ws_server.serve = original
