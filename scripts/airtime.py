#!/usr/bin/env python3
"""Where each radio's airtime went in a run: routing floods, forwarding, pictures, plans.

Reads a run directory's results.json (``nodes.<node>.airtime``: the frames and wire bytes
each node's radio accepted for transmission, by traffic) and prints, per node, each kind of
traffic with its share of the node's bytes and its mean rate over the run (kbit/s), busiest
node first. Names ending in ``_relayed`` are what the node forwarded for others; ``tc`` and
``hello`` are routing, ``sharing_chunk`` picture data, ``sharing_inventory`` / ``_offer`` /
``_ack`` / ``_done`` the transfer protocol's control messages.

    python scripts/airtime.py RUN_DIR [NODE ...] [--top N] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from testbed.errors import InputError, TestbedError
from testbed.files import read_json


def airtime(results: dict[str, Any], step_seconds: float) -> dict[str, dict[str, Any]]:
    """Per node: total bytes and, per traffic, frames, bytes, share and mean kbit/s."""
    seconds = max(float(results.get("steps_run") or 0) * step_seconds, 1e-9)
    out: dict[str, dict[str, Any]] = {}
    for node, report in (results.get("nodes") or {}).items():
        table = report.get("airtime")
        if not isinstance(table, dict):
            continue
        total = sum(int(v["bytes"]) for v in table.values())
        rows = {what: {"frames": int(v["frames"]), "bytes": int(v["bytes"]),
                       "share": int(v["bytes"]) / total if total else 0.0,
                       "kbps": 8 * int(v["bytes"]) / 1000 / seconds}
                for what, v in sorted(table.items(), key=lambda kv: (-kv[1]["bytes"], kv[0]))}
        out[node] = {"bytes": total, "kbps": 8 * total / 1000 / seconds, "traffic": rows}
    return dict(sorted(out.items(), key=lambda kv: (-kv[1]["bytes"], kv[0])))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path, help="a run directory (holds results.json)")
    ap.add_argument("nodes", nargs="*", help="only these nodes (default: all)")
    ap.add_argument("--top", type=int, default=6, help="traffic kinds shown per node (default 6)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    try:
        results = read_json(args.run_dir / "results.json", "results file")
        step = _step_seconds(args.run_dir)
        table = airtime(results, step)
        unknown = sorted(set(args.nodes) - set(table))
        if unknown:
            raise InputError(f"{args.run_dir}: no airtime figures for {', '.join(unknown)}")
        if not table:
            raise InputError(f"{args.run_dir}: results.json has no airtime figures (a run of an older version?)")
    except TestbedError as err:
        print(f"airtime: {err}", file=sys.stderr)
        return 2
    if args.nodes:
        table = {n: table[n] for n in table if n in args.nodes}
    if args.json:
        print(json.dumps({"run": str(args.run_dir), "step_seconds": step, "nodes": table}, indent=1))
        return 0
    print(f"{'node':>8} {'kbit/s':>7}  traffic: share of the node's bytes (kbit/s)")
    for node, row in table.items():
        parts = [f"{what} {r['share']:.0%} ({r['kbps']:.1f})" for what, r in list(row["traffic"].items())[: args.top]]
        print(f"{node:>8} {row['kbps']:7.1f}  " + ", ".join(parts))
    return 0


def _step_seconds(run_dir: Path) -> float:
    from testbed.model.topology import load

    return float(load(run_dir / "topology.yaml").clock.step_seconds)


if __name__ == "__main__":
    sys.exit(main())
