#!/usr/bin/env python3
"""How long pictures take home over relay chains and shared relays, in the emulator.

Small missions with given paths (lockstep, 5 s steps, 48 kB pictures, range 1 on a unit
lattice, no loss), one per case and rate; for every picture the seconds from the step its
contact began to home's store, and the step of that contact it reached home in (1 = the
same step). The figures behind the capacity model's route and sharing rules
(docs/capacity.md):

* ``hops<k>``: one UAV takes a picture where a chain of k-1 relays reaches home (k hops);
* ``four<k>``: one UAV takes four pictures out of range, then meets the chain (k hops);
* ``crowd<n>``: ``hops3`` with n idle relays beside the chain (1-30): the same route, more
  radios flooding routing traffic through its relays;
* ``shared``: two UAVs, one picture each, both behind relay r1;
* ``apart``: two UAVs, one picture each, each next to home over its own radio.

    python scripts/bench_routes.py [--cases hops1,hops3,shared,apart] [--rates 64,128] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from testbed.errors import TestbedError
from testbed.run import mission

STEP = 5.0
DEFAULT_CASES = "hops1,hops2,hops3,hops4,hops5,shared,apart,four1,four3"


def scenario(case: str) -> tuple[list, list, dict, int, int] | None:
    """(relays, targets, paths, steps, map height) of ``case``; None for an unknown case."""
    if case.startswith("hops") and case[4:].isdigit() and int(case[4:]) >= 1:
        k = int(case[4:])
        return [(f"r{i}", (i, 0)) for i in range(1, k)], [("t1", (k, 0))], {"u1": [(k, 1), (k, 0)]}, 8, 2
    if case.startswith("four") and case[4:].isdigit() and 1 <= int(case[4:]) <= 5:
        k = int(case[4:])
        path = [(x, 1) for x in range(9, k - 1, -1)] + [(k, 0)]
        targets = [(f"t{i + 1}", (9 - i, 1)) for i in range(4)]
        return [(f"r{i}", (i, 0)) for i in range(1, k)], targets, {"u1": path}, len(path) + 4, 2
    if case.startswith("crowd") and case[5:].isdigit() and 1 <= int(case[5:]) <= 30:
        # hops3 with n idle relays beside the chain (rows above home, r1 and r2, in range of
        # the chain and of each other): the route is the same, the routing floods grow with n.
        n = int(case[5:])
        side = [(f"s{i + 1}", (i % 3, 1 + i // 3)) for i in range(n)]
        return [("r1", (1, 0)), ("r2", (2, 0)), *side], [("t1", (3, 0))], {"u1": [(3, 1), (3, 0)]}, 8, 2 + (n - 1) // 3
    if case == "shared":
        return [("r1", (1, 0))], [("t1", (2, 0)), ("t2", (1, 1))], {"u1": [(3, 0), (2, 0)], "u2": [(2, 1), (1, 1)]}, 8, 2
    if case == "apart":
        return [], [("t1", (1, 0)), ("t2", (0, 1))], {"u1": [(2, 0), (1, 0)], "u2": [(0, 2), (0, 1)]}, 8, 3
    return None


def run_case(case: str, rate: float, tmp: Path, isolation: str) -> dict[str, Any]:
    relays, targets, paths, steps, height = scenario(case)  # type: ignore[misc]
    tag = f"{case}-{int(rate)}"
    topo = {"name": tag, "seed": 0, "map": {"width": 10, "height": height, "spacing": 1},
            "radio": {"range": 1.0, "bandwidth_kbps": rate},
            "home": {"name": "base", "pos": [0, 0]},
            "relays": [{"name": n, "pos": list(p)} for n, p in relays],
            "uavs": [{"name": u, "start": list(p[0])} for u, p in paths.items()],
            "targets": [{"name": n, "pos": list(p)} for n, p in targets],
            "clock": {"step_seconds": STEP, "max_steps": steps}}  # fmt: skip
    (tmp / f"{tag}.yaml").write_text(yaml.safe_dump(topo, sort_keys=False))
    (tmp / f"{tag}.json").write_text(json.dumps({"paths": {u: [list(x) for x in p] for u, p in paths.items()}}))
    out = tmp / f"run-{tag}"
    results = mission.run(tmp / f"{tag}.yaml", isolation=isolation, out=out, paths_file=tmp / f"{tag}.json")
    # the contact with home's component begins when the last UAV reaches its last point
    contact = max(len(p) for p in paths.values()) - 1
    stored = {}
    with open(out / "nodes" / "base.jsonl") as fh:
        for e in map(json.loads, fh):
            if e["event"] == "picture_stored":
                stored[e["target"]] = e["t"]
    pictures = {t: {"seconds": round(s - contact * STEP, 2), "contact_step": int((s - contact * STEP) // STEP) + 1}
                for t, s in sorted(stored.items())}
    retx = {n: v.get("chunks_retransmitted") for n, v in results.get("transfer", {}).items() if v.get("chunks_sent")}
    return {"case": case, "kbps": rate, "pictures": pictures, "missing": sorted({t for t, _ in targets} - set(stored)),
            "retransmitted": retx}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=DEFAULT_CASES, help=f"comma separated (default {DEFAULT_CASES})")
    ap.add_argument("--rates", default="64,128,512", help="kbit/s, comma separated (default 64,128,512)")
    ap.add_argument("--isolation", choices=("auto", "netns", "process"), default="auto")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    cases = [c for c in args.cases.split(",") if c]
    bad = [c for c in cases if scenario(c) is None]
    try:
        rates = [float(r) for r in args.rates.split(",")]
    except ValueError:
        rates = []
    if bad or not cases or not rates or any(r <= 0 for r in rates):
        what = f"unknown case {bad[0]!r}" if bad else "--rates wants positive numbers"
        print(f"bench_routes: {what} (cases: hops<k>, four<1-5>, crowd<1-30>, shared, apart)", file=sys.stderr)
        return 2
    rows = []
    with tempfile.TemporaryDirectory(prefix="tb-routes-") as tmp:
        for rate in rates:
            for case in cases:
                try:
                    rows.append(run_case(case, rate, Path(tmp), args.isolation))
                except TestbedError as err:
                    rows.append({"case": case, "kbps": rate, "error": str(err)})
    if args.json:
        print(json.dumps({"step_seconds": STEP, "rows": rows}))
        return 0
    print(f"{'case':>8} {'kbit/s':>7}  pictures: seconds from the contact's start (step of the contact)")
    for r in rows:
        if "error" in r:
            print(f"{r['case']:>8} {r['kbps']:>7g}  error: {r['error']}")
            continue
        pics = ", ".join(f"{t} {p['seconds']:.2f} s ({p['contact_step']})" for t, p in r["pictures"].items())
        extra = f"; missing {', '.join(r['missing'])}" if r["missing"] else ""
        print(f"{r['case']:>8} {r['kbps']:>7g}  {pics}{extra}; retransmitted {r['retransmitted']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
