"""Who may reach, watch and control the rig: one access model for the dashboard, the API and
the studies' Dask dashboard, after Jupyter Server's (the servers' pages and sockets are
`server.security`'s).

- Every request but the health check and the pages' static assets needs a token, on loopback
  too: the session token (drive: pedals, run control, tuning, uploads, deletes, jobs) or the
  view token (watch: every read, never a change; a second screen's link). Scripts send
  `Authorization: Bearer <token>`; pages carry `?token=`. A token is never a cookie: a browser
  sends a cookie to every port of a host, so any other local server a page links to would
  receive it (OWASP: a credential is bound to one origin).
- A request whose `Origin` is not the server's own origin is refused, and so is a websocket
  handshake. Bound to loopback, a request whose `Host` is not a loopback name is refused (DNS
  rebinding); a `Host` that is not a plain `name[:port]` is refused wherever the server is bound.
- Every answer carries the OWASP secure headers (`SECURITY_HEADERS`).
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import re
import secrets
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

TOKEN_ENV = "SHEV_DASH_TOKEN"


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
# runs no code); inline scripts are not (the dashboard's viser page has a policy of its own,
# server.security.VISER_PAGE_POLICY).
CONTENT_SECURITY_POLICY = ("default-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
                           "frame-ancestors 'none'; base-uri 'none'; form-action 'self'; object-src 'none'")
SECURITY_HEADERS = {"X-Frame-Options": "DENY", "X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer",
                    "Content-Security-Policy": CONTENT_SECURITY_POLICY}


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

    def __init__(self, token: str, bind_host: str = "127.0.0.1", view_token: str | None = None):
        for name, value in (("session token", token), ("view token", view_token)):
            if value is not None and len(value) < 8:
                raise ValueError(f"the {name} must have at least 8 characters")
        if view_token is not None and view_token == token:
            raise ValueError("the view token must differ from the session token")
        self.token = token
        self.view_token = view_token
        self.loopback_only = is_loopback(bind_host)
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

    @staticmethod
    def given_token(headers, query: str = "") -> str | None:
        """The token a request carries: `?token=` or `Authorization: Bearer` (never a cookie)."""
        from_query = parse_qs(query).get("token")
        if from_query:
            return from_query[0]
        auth = headers.get("authorization") or headers.get("Authorization") or ""
        if auth.startswith("Bearer "):
            return auth[7:]
        return None


def read_token_file(path: str | Path) -> str:
    """The token in a file (`--token-file`): its first line. The file must be this user's
    alone (as ssh takes a key), else others could read or swap the token."""
    import stat
    from sim_core.errors import InputError
    try:
        info = os.stat(path)
        with open(path, encoding="utf-8") as f:
            token = f.readline().strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError("token-file", f"cannot read {path}: {getattr(exc, 'strerror', None) or exc}") from None
    if info.st_uid != os.geteuid() or stat.S_IMODE(info.st_mode) & 0o077:
        raise InputError("token-file", f"{path} may be read by other users (mode {stat.S_IMODE(info.st_mode):o}): "
                                       f"chmod 600 {path}")
    return token


def resolve_token(given: str | None) -> str:
    """The session token: `--token` (or `--token-file`'s), else $SHEV_DASH_TOKEN, else a fresh one."""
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
