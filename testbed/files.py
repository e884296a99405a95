"""Files written atomically and read within bounds: what every layer uses to touch the disk.

A result is written to a temporary file in its directory and renamed over the target, so a
reader never sees half of it; an input file is read from an open descriptor after checking
that it is a regular file of bounded size.
"""

from __future__ import annotations

import json
import os
import stat
import tempfile
from pathlib import Path
from typing import Any

from testbed.errors import InputError


def write_json(path: str | Path, data: Any) -> None:
    """Write JSON atomically: a temporary file in the same directory, then rename."""
    write_bytes(path, (json.dumps(data, indent=2, sort_keys=False, default=_default) + "\n").encode())


def write_bytes(path: str | Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _default(obj: object) -> object:
    if isinstance(obj, set | frozenset | tuple):
        return sorted(obj) if isinstance(obj, set | frozenset) else list(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot serialise {type(obj).__name__}")


MAX_INPUT_BYTES = 16 * 1024 * 1024


class NotRegularFile(OSError):
    """A FIFO, a device or a directory where a file of data was expected."""


def read_bounded(path: str | Path, max_bytes: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``.

    Opened without blocking and checked on the open descriptor, so that a FIFO or a device
    (``/dev/zero``) given by mistake is refused instead of hanging or filling the memory.
    Raises FileNotFoundError, NotRegularFile, or ValueError when the file is too large.
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise NotRegularFile(f"{path} is not a regular file")
        with os.fdopen(fd, "rb") as fh:
            fd = -1
            raw = fh.read(max_bytes + 1)
    finally:
        if fd >= 0:
            os.close(fd)
    if len(raw) > max_bytes:
        raise ValueError(f"larger than {max_bytes // (1024 * 1024)} MiB")
    return raw


def read_json(path: str | Path, what: str) -> Any:
    """Read a JSON file of a run, with a one-line InputError when it is missing or corrupt."""
    path = Path(path)
    try:
        return json.loads(read_bounded(path).decode("utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no {what} here") from None
    except NotRegularFile:
        raise InputError(f"{path}: not a regular file (a {what} is JSON text)") from None
    except (OSError, ValueError, RecursionError) as err:
        raise InputError(f"{path}: not a readable {what} ({err.__class__.__name__})") from None
