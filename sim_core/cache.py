"""Where the model keeps what is slow to make and never changes for the same inputs: the
compiled kernel's machine code, fuzzy surfaces and DP optima. Each entry is named by a hash of
everything it depends on, so a changed source or rule file can never meet a stale entry.

The place is `$SHEV_DASH_CACHE_DIR`, else `$XDG_CACHE_HOME/shev-dash`, else
`~/.cache/shev-dash`; when it cannot be written, nothing is cached (only slower).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path


def cache_root() -> Path:
    explicit = os.environ.get("SHEV_DASH_CACHE_DIR")
    if explicit:
        return Path(explicit)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "shev-dash"


def cache_dir(*parts: str) -> Path | None:
    """The folder `parts` under the cache root, made if needed; None if it cannot be written."""
    folder = cache_root().joinpath(*parts)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=folder, prefix=".probe-", delete=True)
        probe.close()
    except OSError:
        return None
    return folder


def digest(*chunks: bytes | str) -> str:
    h = hashlib.sha256()
    for chunk in chunks:
        h.update(chunk.encode() if isinstance(chunk, str) else chunk)
        h.update(b"\0")
    return h.hexdigest()[:20]


def model_sources() -> list[Path]:
    """Every source file of the model (`sim_core`), in a fixed order: a cache entry whose
    content the model computes is named by them too, so a changed equation misses it."""
    return sorted(Path(__file__).resolve().parent.rglob("*.py"))


def write_atomically(path: Path, data: bytes) -> None:
    """Write to a temporary name beside `path`, then rename: a reader never sees half a file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def read_json(path: Path | None):
    """The JSON kept at `path`, or None (no cache, none yet, or a damaged entry)."""
    if path is not None and path.exists():
        with contextlib.suppress(OSError, ValueError):
            return json.loads(path.read_text())
    return None


def keep_json(path: Path | None, value) -> None:
    """`value` as JSON at `path` (written whole, or not at all; nothing without a cache)."""
    if path is not None:
        with contextlib.suppress(OSError):
            write_atomically(path, json.dumps(value, default=float).encode())
