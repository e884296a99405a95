#!/usr/bin/env python3
"""Where each radio's airtime went in a run: routing floods, forwarding, pictures, plans.

Reads a run directory's results.json (``nodes.<node>.airtime``: the frames and wire bytes
each node's radio sent, by traffic; ``airtime_steps``: the same bytes by mission step) and
prints, per node, each kind of traffic with its share of the node's bytes and its mean rate
(kbit/s), busiest node first: over the whole run, or over the steps ``--steps A-B`` (a
picture's crossing, say), or step by step (``--by-step``). Names ending in ``_relayed`` are
what the node forwarded for others; ``tc`` and ``hello`` are routing, ``sharing_chunk``
picture data, ``sharing_inventory`` / ``_offer`` / ``_ack`` / ``_done`` the transfer
protocol's control messages.

    python scripts/airtime.py RUN_DIR [NODE ...] [--steps A-B] [--by-step] [--top N] [--json]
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


def airtime(results: dict[str, Any], step_seconds: float, steps: tuple[int, int] | None = None) -> dict[str, dict[str, Any]]:
    """Per node: total bytes and, per traffic, bytes, share and mean kbit/s (and frames, over
    the whole run), over the whole run or over ``steps`` (first, last; inclusive)."""
    if steps is None:
        seconds = max(float(results.get("steps_run") or 0) * step_seconds, 1e-9)
    else:
        seconds = (steps[1] - steps[0] + 1) * step_seconds
    out: dict[str, dict[str, Any]] = {}
    for node, report in (results.get("nodes") or {}).items():
        table = report.get("airtime") if steps is None else report.get("airtime_steps")
        if not isinstance(table, dict):
            continue
        if steps is None:
            figures = {what: (int(v["frames"]), int(v["bytes"])) for what, v in table.items()}
        else:
            figures = {what: (None, sum(int(b) for b in row[steps[0] : steps[1] + 1])) for what, row in table.items()}
            figures = {what: fb for what, fb in figures.items() if fb[1]}
        total = sum(b for _, b in figures.values())
        rows = {}
        for what, (frames, nbytes) in sorted(figures.items(), key=lambda kv: (-kv[1][1], kv[0])):
            rows[what] = {"bytes": nbytes, "share": nbytes / total if total else 0.0,
                          "kbps": 8 * nbytes / 1000 / seconds}
            if frames is not None:
                rows[what]["frames"] = frames
        out[node] = {"bytes": total, "kbps": 8 * total / 1000 / seconds, "traffic": rows}
    return dict(sorted(out.items(), key=lambda kv: (-kv[1]["bytes"], kv[0])))


def steps_run(results: dict[str, Any]) -> int:
    """How many steps the airtime figures cover (the longest per-step row)."""
    rows = [row for r in (results.get("nodes") or {}).values() for row in (r.get("airtime_steps") or {}).values()]
    return max((len(row) for row in rows), default=0)


def parse_steps(text: str) -> tuple[int, int]:
    """``A-B`` or ``A`` (one step) as (first, last); ValueError otherwise."""
    first, _, last = text.partition("-")
    a, b = int(first), int(last or first)
    if a < 0 or b < a:
        raise ValueError(text)
    return a, b


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path, help="a run directory (holds results.json)")
    ap.add_argument("nodes", nargs="*", help="only these nodes (default: all)")
    ap.add_argument("--steps", help="only these mission steps, A-B inclusive (default: the whole run)")
    ap.add_argument("--by-step", action="store_true", help="one line per node and step")
    ap.add_argument("--top", type=int, default=6, help="traffic kinds shown per node (default 6)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    try:
        try:
            steps = parse_steps(args.steps) if args.steps is not None else None
        except ValueError:
            raise InputError(f"--steps wants A-B with 0 <= A <= B, not {args.steps!r}") from None
        results = read_json(args.run_dir / "results.json", "results file")
        step = _step_seconds(args.run_dir)
        if (steps is not None or args.by_step) and not steps_run(results):
            raise InputError(f"{args.run_dir}: results.json has no per-step airtime (a run of an older version?)")
        if args.by_step:
            first, last = steps if steps is not None else (0, steps_run(results) - 1)
            tables = {s: airtime(results, step, (s, s)) for s in range(first, last + 1)}
        else:
            tables = {None: airtime(results, step, steps)}
        known = set().union(*(t.keys() for t in tables.values()))
        unknown = sorted(set(args.nodes) - known)
        if unknown:
            raise InputError(f"{args.run_dir}: no airtime figures for {', '.join(unknown)}")
        if not known:
            raise InputError(f"{args.run_dir}: results.json has no airtime figures (a run of an older version?)")
    except TestbedError as err:
        print(f"airtime: {err}", file=sys.stderr)
        return 2
    if args.nodes:
        tables = {s: {n: t[n] for n in t if n in args.nodes} for s, t in tables.items()}
    if args.json:
        doc: dict[str, Any] = {"run": str(args.run_dir), "step_seconds": step}
        if args.by_step:
            doc["steps"] = {str(s): t for s, t in tables.items()}
        else:
            doc["nodes"], doc["over_steps"] = tables[None], list(steps) if steps is not None else None
        print(json.dumps(doc, indent=1))
        return 0
    print(f"{'node':>8} {'step' if args.by_step else '':>5} {'kbit/s':>7}  traffic: share of the node's bytes (kbit/s)")
    nodes = sorted(known, key=lambda n: (-sum(t.get(n, {}).get("bytes", 0) for t in tables.values()), n))
    for node in nodes:
        for s, table in tables.items():
            row = table.get(node)
            if row is None:
                continue
            parts = [f"{what} {r['share']:.0%} ({r['kbps']:.1f})" for what, r in list(row["traffic"].items())[: args.top]]
            print(f"{node:>8} {'' if s is None else s:>5} {row['kbps']:7.1f}  " + ", ".join(parts))
    return 0


def _step_seconds(run_dir: Path) -> float:
    from testbed.model.topology import load

    return float(load(run_dir / "topology.yaml").clock.step_seconds)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BrokenPipeError:  # piped into `head` and the reader left: not an error
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        sys.exit(0)
