"""The run directory: its layout, its default name, and its creation (never over another run).

    runs/<scenario>-<time>/
      topology.yaml   the scenario as given          plan.json      the mission plan (if any)
      results.json    metrics, counters (atomic)     resources.json what the run created
      nodes/<node>.jsonl  per-node event logs        images/<node>/<target>.png  pictures held
"""

from __future__ import annotations

import time
from pathlib import Path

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
