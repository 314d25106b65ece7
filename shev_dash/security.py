"""Who may change a running simulation from the network."""

from __future__ import annotations

import hmac
import ipaddress
import secrets


def is_loopback(host: str) -> bool:
    """True for addresses only this machine can reach ("" and 0.0.0.0 bind every interface)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def control_token(host: str) -> str | None:
    """A fresh token when bound beyond this machine (every control request must carry it);
    None on loopback, where only local users can reach the service."""
    return None if is_loopback(host) else secrets.token_urlsafe(18)


def token_matches(expected: str, given: str | None) -> bool:
    return given is not None and hmac.compare_digest(expected.encode(), given.encode())
