"""Atomic file output: a temporary file beside the target, then one rename.

Every file the project writes for a user (summaries, reports, benchmark JSON,
trial logs, calibrated configs) goes through :func:`atomic_output`, so an
interrupted or failed write leaves the previous file (or none), never half of a
new one. The temporary name is unique (process id and a random token), short
(a long target name cannot make it too long for the file system) and hidden,
so it can neither collide with another writer nor replace a user's own
``NAME.tmp``.
"""

from __future__ import annotations

import json
import math
import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["atomic_output", "json_safe", "write_text_atomic", "write_json_atomic"]


@contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a fresh temporary path; on a clean exit it is renamed to ``path``.

    The folders above ``path`` are created. On an exception the temporary file
    is removed and ``path`` is left as it was. A symbolic link is followed (its
    target is replaced, not the link); an existing target that is no regular file
    (a FIFO, ``/dev/stdout``) cannot be replaced and is written in place.
    """
    path = Path(path)
    if path.exists() and not path.is_file() and not path.is_dir():
        yield path  # a stream (through any links): written directly, nothing to rename
        return
    if path.is_symlink():
        path = Path(os.path.realpath(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name[:32]}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    claimed = False
    try:
        tmp.open("xb").close()  # claims the name (and the umask's mode, unlike mkstemp)
        claimed = True
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        if exc.filename is None or exc.filename == str(tmp):
            exc.filename = str(path)  # name the output, not the hidden temporary
        raise
    finally:
        if claimed:
            tmp.unlink(missing_ok=True)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_output(path) as tmp:
        tmp.write_text(text)


def json_safe(data: Any) -> Any:
    """``data`` with every non-finite float (NaN, ±inf) replaced by None."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {k: json_safe(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [json_safe(v) for v in data]
    return data


def write_json_atomic(path: str | Path, data: Any, indent: int | None = 2) -> None:
    """Write ``data`` as standard JSON to ``path`` atomically.

    Non-finite floats are written as ``null``: Python's ``NaN`` / ``Infinity``
    tokens are not JSON, and browsers' ``JSON.parse``, ``jq`` and most other
    readers refuse the whole file over one of them.
    """
    write_text_atomic(path, json.dumps(json_safe(data), indent=indent, allow_nan=False))
