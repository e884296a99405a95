"""The run directory: its layout and atomic writes.

    runs/<scenario>-<time>/
      topology.yaml   the scenario as given          plan.json      the mission plan (if any)
      results.json    metrics, counters (atomic)     resources.json what the run created
      nodes/<node>.jsonl  per-node event logs        images/<node>/<target>.png  pictures held
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from testbed.errors import InputError


def default_dir(scenario: str, strategy: str, base: str | Path = "runs") -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = Path(base) / f"{scenario}-{strategy}-{stamp}"
    n = 1
    while path.exists():
        n += 1
        path = Path(base) / f"{scenario}-{strategy}-{stamp}-{n}"
    return path


def create(path: str | Path) -> Path:
    """Create a fresh run directory; refuse an existing non-empty one (a run is never overwritten)."""
    path = Path(path)
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise InputError(f"--out {path}: exists and is not an empty directory (a run directory is never overwritten)")
    try:
        (path / "nodes").mkdir(parents=True, exist_ok=True)
        (path / "images").mkdir(exist_ok=True)
    except OSError as err:
        raise InputError(f"--out {path}: cannot create it ({err.strerror})") from None
    return path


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


def read_json(path: str | Path, what: str) -> Any:
    """Read a JSON file of a run, with a one-line InputError when it is missing or corrupt."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no {what} here") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"{path}: not a readable {what} ({err.__class__.__name__})") from None
