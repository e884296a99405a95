"""Memory of UAV node processes, with and without restarts: what a restarted process costs.

Runs Exp-2 (``topologies/exp2-data-mule.yaml``) twice in process isolation, as shipped and
with u2 restarted at step 5 and u1 at step 12, and prints each UAV process's resident set
(VmRSS, MB) at the end of the chosen steps. A restarted process is forked from the same
reasoning zygote as the first one, so it should cost what the first one did.

    PYTHONPATH=$PWD python scripts/restart_rss.py [--steps 4,5,12,14] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import yaml

from testbed.run import mission
from testbed.run.harness import Harness

REPO = Path(__file__).resolve().parent.parent
EXP2 = REPO / "topologies" / "exp2-data-mule.yaml"
RESTARTS = [{"step": 5, "restart": "u2"}, {"step": 12, "restart": "u1"}]


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        return None
    return None


def measure(topo_file: Path, out: Path, steps: set[int]) -> dict[str, dict[int, float | None]]:
    held: dict[str, Harness] = {}
    figures: dict[str, dict[int, float | None]] = {}

    def on_step(rec, _out) -> None:
        if rec.step in steps:
            h = held["h"]
            for uav in h.topo.uav_names:
                child = h.nodes[uav]
                figures.setdefault(uav, {})[rec.step] = rss_mb(child.proc.pid) if child.alive() else None

    mission.run(topo_file, "aware", "process", out, on_start=lambda h: held.update(h=h), on_step=on_step)
    return figures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", default="4,5,12,14", help="steps to sample, comma-separated")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args()
    steps = {int(s) for s in args.steps.split(",")}
    with tempfile.TemporaryDirectory() as tmp:
        data = yaml.safe_load(EXP2.read_text())
        data["name"], data["events"] = "exp2-restart", RESTARTS
        restarted = Path(tmp) / "exp2-restart.yaml"
        restarted.write_text(yaml.safe_dump(data, sort_keys=False))
        rows = {"as shipped": measure(EXP2, Path(tmp) / "plain", steps),
                "restarted (u2 at 5, u1 at 12)": measure(restarted, Path(tmp) / "restarted", steps)}
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"UAV node VmRSS (MB) at the end of steps {sorted(steps)}, Exp-2, process isolation")
    for label, figures in rows.items():
        for uav, by_step in sorted(figures.items()):
            cells = "  ".join(f"{s}: {by_step.get(s)}" for s in sorted(steps))
            print(f"  {label:32s} {uav}  {cells}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
