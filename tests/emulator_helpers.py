"""Shared helpers for the tests that run the real emulator (broker and node processes)."""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from testbed.emu import kernel


def netns_or_skip() -> None:
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    ok, reason = kernel.netns_available()
    if not ok:
        pytest.skip(f"network namespaces unavailable: {reason}")


def write_topology(path: Path, **overrides: Any) -> Path:
    """A small chain scenario: base -- r1 -- u1 (parked at the far end), quick clock."""
    data: dict[str, Any] = {
        "name": "chain",
        "seed": 3,
        "map": {"width": 8, "height": 2, "spacing": 2},
        "radio": {"range": 4.5},
        "home": {"name": "base", "pos": [0, 0]},
        "relays": [{"name": "r1", "pos": [4, 0]}],
        "uavs": [{"name": "u1", "start": [8, 0]}],
        "targets": [{"name": "t1", "pos": [8, 0]}],
        "images": {"size_kb": 16},
        "clock": {"step_seconds": 3.0, "time_scale": 10.0, "max_steps": 3},
    }
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def write_paths(path: Path, paths: dict[str, list[list[int]]]) -> Path:
    path.write_text(json.dumps({"paths": paths}))
    return path


def events(run_dir: Path, node: str, name: str) -> list[dict[str, Any]]:
    with open(run_dir / "nodes" / f"{node}.jsonl") as fh:
        return [e for e in map(json.loads, fh) if e["event"] == name]


def namespaces_left(run_dir: Path) -> set[str]:
    """This run's namespaces that still exist (other runs on the machine are not our business)."""
    run_id = json.loads((run_dir / "resources.json").read_text())["run_id"]
    return {n for n in kernel.list_namespaces() if n.startswith(f"tb-{run_id}-")}


def wait_for_step(proc: subprocess.Popen, step: int, timeout_s: float = 60.0) -> list[str]:
    """Read ``testbed up``'s progress lines until ``step`` is done; the lines read."""
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(f"testbed up ended early: {lines} {proc.stderr.read()}")
        lines.append(line)
        if line.startswith(f"step {step:3d}:"):
            return lines
    raise AssertionError(f"no step {step} within {timeout_s} s: {lines}")
