#!/usr/bin/env python3
"""Real faults, the way a user causes them: ``kill -9`` of a process of a running ``testbed up``.

Three runs, each a ``testbed up`` subprocess; the pid to kill is read from the run's
``resources.json`` (the entry whose label is the node's name, or ``broker``), checked
against its recorded start time, and killed once the progress display shows step 1:

1. ``relay``: u1 flies from home to t1 and relies on relay r1 to send the picture home;
   r1's process is killed. The run goes on (r1 is a crashed radio), and u1's log shows the
   diagnosis ``hpd(break(r1),S)`` and a new plan: it flies the picture home itself.
2. ``uav``: two UAVs; u1's process is killed. The run goes on, u2 explains u1's silence
   (``aborted`` or ``unpredictable``) and takes over u1's target.
3. ``broker``: the broker is killed. ``testbed up`` ends with one line and exit status 1,
   the logs and partial results stay, and nothing of the run is left running or in the kernel.

    python scripts/fault_demo.py [--isolation process|netns] [--keep] [only ...]

Prints what each run showed; exit status 1 if any of them did not behave as described.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from testbed.emu import kernel
from testbed.run import registry

CHAIN: dict[str, Any] = {
    "name": "demo-relay", "seed": 3, "map": {"width": 8, "height": 2, "spacing": 2}, "radio": {"range": 4.5},
    "home": {"name": "base", "pos": [0, 0]}, "relays": [{"name": "r1", "pos": [4, 0]}],
    "uavs": [{"name": "u1", "start": [0, 0]}], "targets": [{"name": "t1", "pos": [8, 0]}],
    "images": {"size_kb": 16}, "clock": {"step_seconds": 3.0, "time_scale": 6.0, "max_steps": 14},
}
CORRIDOR: dict[str, Any] = {
    "name": "demo-uav", "seed": 3, "map": {"width": 12, "height": 4, "spacing": 2}, "radio": {"range": 4.0},
    "home": {"name": "base", "pos": [0, 0]}, "relays": [{"name": "r1", "pos": [4, 0]}, {"name": "r2", "pos": [8, 0]}],
    "uavs": [{"name": "u1", "start": [0, 0]}, {"name": "u2", "start": [0, 0]}],
    "targets": [{"name": "t1", "pos": [12, 0]}, {"name": "t2", "pos": [12, 4]}],
    "images": {"size_kb": 16}, "clock": {"step_seconds": 3.0, "time_scale": 6.0, "max_steps": 16},
}
BROKER: dict[str, Any] = {**CHAIN, "name": "demo-broker", "uavs": [{"name": "u1", "start": [8, 0]}],
                          "targets": [{"name": "t1", "pos": [2, 2]}], "clock": {"max_steps": 30}}

DEMOS = {"relay": (CHAIN, "r1", False), "uav": (CORRIDOR, "u1", False), "broker": (BROKER, "broker", True)}


def _same(pid: int, create_time: float | None) -> bool:
    now = registry.process_create_time(pid)
    return now is not None and create_time is not None and abs(now - create_time) <= 1.0


def _events(run: Path, node: str, name: str) -> list[dict[str, Any]]:
    try:
        with open(run / "nodes" / f"{node}.jsonl") as fh:
            return [e for e in map(json.loads, fh) if e["event"] == name]
    except OSError:
        return []


def run_demo(name: str, work: Path, isolation: str) -> tuple[bool, list[str]]:
    scenario, victim, with_paths = DEMOS[name]
    topo = work / f"{name}.yaml"
    topo.write_text(yaml.safe_dump(scenario, sort_keys=False))
    out = work / f"run-{name}"
    argv = [sys.executable, "-m", "testbed", "up", str(topo), "--isolation", isolation, "--out", str(out)]
    if with_paths:
        paths = work / f"{name}-paths.json"
        paths.write_text(json.dumps({"paths": {"u1": [[8, 0]]}}))
        argv += ["--paths", str(paths)]
    env = {**os.environ, registry.STATE_ENV: str(work / "state"), "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    lines: list[str] = []
    try:
        for line in proc.stdout:  # the progress display, one line per step when not a terminal
            if line.startswith("step   1:"):
                break
        record = json.loads((out / "resources.json").read_text())
        (entry,) = [p for p in record["pids"] if p["label"] == victim and not p["removed"]]
        assert _same(entry["pid"], entry["create_time"]), "the recorded process is not ours any more"
        os.kill(entry["pid"], signal.SIGKILL)
        lines.append(f"kill -9 {entry['pid']} ({victim}) after step 1")
        _, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    results = json.loads((out / "results.json").read_text())
    record = json.loads((out / "resources.json").read_text())
    still = [p for p in record["pids"] if _same(p["pid"], p["create_time"])]
    left_ns = [n for n in kernel.list_namespaces() if n.startswith(f"tb-{record['run_id']}-")]
    lines.append(f"testbed up exit {proc.returncode}; crashed {results['crashed']}; steps run {results['steps_run']}; "
                 f"mission {'FAILED' if results['failed'] else 'complete'}")
    lines.append(f"left behind: {len(still)} processes, {len(left_ns)} namespaces")
    ok = not still and not left_ns
    if name == "broker":
        errors = [e for e in stderr.splitlines() if e.startswith("testbed up:")]
        lines += [f"stderr: {e}" for e in errors]
        ok &= proc.returncode == 1 and len(errors) == 1 and "the broker died" in errors[0]
        ok &= results["steps_run"] >= 2 and (out / "nodes" / "base.jsonl").stat().st_size > 0
        return ok, lines
    watcher = "u1" if name == "relay" else "u2"
    diagnoses = [(e["step"], e["explanation"]) for e in _events(out, watcher, "diagnosis") if e["explanation"]]
    for step, exp in diagnoses[:3]:
        lines.append(f"{watcher} diagnosis at step {step}: {', '.join(exp)}")
    expected = ("hpd(break(r1),",) if name == "relay" else ("hpd(aborted(u1),", "hpd(unpredictable(u1),")
    ok &= proc.returncode == 0 and results["error"] is None and results["crashed"] == [victim]
    ok &= any(a.startswith(expected) for _, exp in diagnoses for a in exp)
    return ok, lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("only", nargs="*", choices=[[], *DEMOS], help="demos to run (default: all)")
    p.add_argument("--isolation", choices=("process", "netns"), default="process")
    p.add_argument("--keep", action="store_true", help="keep the run directories (their path is printed)")
    args = p.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="tb-faults-"))
    failed = 0
    try:
        for name in args.only or list(DEMOS):
            started = time.monotonic()
            ok, lines = run_demo(name, work, args.isolation)
            failed += not ok
            print(f"{name}: {'as described' if ok else 'NOT as described'} ({time.monotonic() - started:.1f} s)")
            for line in lines:
                print(f"  {line}")
    finally:
        if args.keep:
            print(f"run directories kept in {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
