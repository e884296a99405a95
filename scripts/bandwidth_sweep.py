#!/usr/bin/env python3
"""Planned against executed over a range of radio rates, both network models side by side.

For each rate (``--rates``, kbit/s) and each scenario (default: the paper's four experiments,
topologies/exp*.yaml), the scenario is run in the emulator with agents (strategy aware,
lockstep) once per network model (``planner.network``: ``capacity``, the default, and
``instant``, the paper's), and the plan's mission length and total staleness are printed
beside what home actually received: the mission quality achieved. ``--fault-free`` drops the
scenarios' events (exp4's relay failure); ``--all`` takes every topologies/*.yaml. A mission
that fails (a picture missing at ``clock.max_steps``) shows as failed, never as a number.

    python scripts/bandwidth_sweep.py [--rates 32,64,128,512,2048] [--models capacity,instant]
                                      [--fault-free] [--all] [--json] [TOPOLOGY ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from testbed.errors import TestbedError  # noqa: E402
from testbed.model import capacity  # noqa: E402
from testbed.model.topology import parse  # noqa: E402
from testbed.run import mission  # noqa: E402

RATES = (32, 64, 128, 512, 2048)
MODELS = ("capacity", "instant")


def variant(data: dict[str, Any], kbps: float, model: str, fault_free: bool) -> dict[str, Any]:
    """The scenario at ``kbps`` with ``planner.network: model`` (and without events)."""
    out = json.loads(json.dumps(data))
    out["radio"] = {**out["radio"], "bandwidth_kbps": kbps}
    out["planner"] = {**out.get("planner", {}), "network": model}
    if fault_free:
        out["events"] = []
    return out


def run_one(data: dict[str, Any], tmp: Path, isolation: str) -> dict[str, Any]:
    name = f"{data['name']}-{int(data['radio']['bandwidth_kbps'])}-{data['planner']['network']}"
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    started = time.monotonic()
    try:
        r = mission.run(path, "aware", isolation, tmp / f"run-{name}")
    except TestbedError as err:
        return {"error": str(err), "wall_s": round(time.monotonic() - started, 1)}
    diagnoses = sum(1 for calls in r.get("solver", {}).values() for c in calls if c.get("call") == "diagnosis")
    return {
        "planned": [r["planned_mission_length"], r["planned_total_staleness"]],
        "plan_optimal": r["plan_optimal"],
        "executed": None if r["failed"] else [r["mission_length"], r["total_staleness"]],
        "failed": r["failed"],
        "error": r["error"],
        "diagnoses": diagnoses,
        "wall_s": round(time.monotonic() - started, 1),
    }


def within(row: dict[str, Any], steps: int = 1, staleness: int = 2) -> bool | None:
    """Executed within ``steps`` of the planned length and ``staleness`` of its staleness."""
    if row.get("planned") is None or None in row["planned"]:
        return None
    if row.get("executed") is None:
        return False
    (pl, ps), (el, es) = row["planned"], row["executed"]
    return abs(el - pl) <= steps and abs(es - ps) <= staleness


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default=",".join(map(str, RATES)), help="kbit/s, comma separated")
    ap.add_argument("--models", default=",".join(MODELS), help="network models, comma separated")
    ap.add_argument("--fault-free", action="store_true", help="drop every scenario's events")
    ap.add_argument("--all", action="store_true", help="every topologies/*.yaml, not only exp*")
    ap.add_argument("topologies", nargs="*", type=Path, help="scenario files (default: topologies/exp*.yaml)")
    ap.add_argument("--isolation", choices=("auto", "netns", "process"), default="auto")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--table", nargs="+", type=Path, metavar="JSON",
                    help="only print the table of earlier --json outputs (later rows replace earlier ones)")
    args = ap.parse_args(argv)
    if args.table:
        merged: dict[tuple, dict[str, Any]] = {}
        for path in args.table:
            for r in json.loads(path.read_text())["rows"]:
                merged[(r["scenario"], r["kbps"], r["model"])] = r
        print(table(sorted(merged.values(), key=lambda r: (r["scenario"], r["kbps"], r["model"]))))
        return 0
    try:
        rates = [float(x) if "." in x else int(x) for x in args.rates.split(",")]
        models = args.models.split(",")
        if not rates or any(r <= 0 for r in rates) or any(m not in MODELS for m in models):
            raise ValueError
    except ValueError:
        print(f"bandwidth_sweep: --rates wants positive numbers and --models some of {','.join(MODELS)}",
              file=sys.stderr)
        return 2
    files = args.topologies or sorted((ROOT / "topologies").glob("*.yaml" if args.all else "exp*.yaml"))
    rows = []
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="tb-sweep-") as tmp:
        for path in files:
            data = yaml.safe_load(path.read_text())
            for kbps in rates:
                for model in models:
                    v = variant(data, kbps, model, args.fault_free)
                    cap = capacity.of(parse(v, str(path)))
                    row = {"scenario": data["name"], "kbps": kbps, "model": model,
                           "slots": cap.slots, "units": cap.units, **run_one(v, Path(tmp), args.isolation)}
                    row["within_1_and_2"] = within(row)
                    rows.append(row)
                    print(_line(row), file=sys.stderr, flush=True)
    out = {"date": time.strftime("%Y-%m-%d %H:%M"), "fault_free": args.fault_free, "rows": rows,
           "wall_s": round(time.monotonic() - started, 1)}
    if args.json:
        print(json.dumps(out))
    else:
        print(table(rows))
        print(f"\n{'Fault-free (events dropped). ' if args.fault_free else ''}"
              f"total wall time {out['wall_s']} s")
    return 0


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown: one line per scenario and rate, the two models side by side."""
    models = list(dict.fromkeys(r["model"] for r in rows))
    head = "| scenario | kbit/s | slots / units |" + "".join(
        f" {m}: planned | {m}: executed | within 1 / 2 |" for m in models)
    lines = [head, "|" + "---|" * (3 + 3 * len(models))]
    keys = list(dict.fromkeys((r["scenario"], r["kbps"]) for r in rows))
    for scenario, kbps in keys:
        mine = {r["model"]: r for r in rows if (r["scenario"], r["kbps"]) == (scenario, kbps)}
        first = next(iter(mine.values()))
        cells = [scenario, str(kbps), f"{first['slots']} / {first['units']}"]
        for m in models:
            r = mine.get(m)
            if r is None or "planned" not in r:
                cells += ["error" if r else "", (r or {}).get("error", "")[:60], ""]
                continue
            star = " (not proven)" if r.get("plan_optimal") is False else ""
            cells += [_pair(r["planned"]) + star, _pair(r["executed"]), {True: "yes", False: "no", None: ""}[r["within_1_and_2"]]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _pair(p: list[int] | None) -> str:
    return "failed" if p is None else f"{p[0]}/{p[1]}"


def _line(r: dict[str, Any]) -> str:
    if "planned" not in r:
        return f"{r['scenario']:<20} {r['kbps']:>5} {r['model']:<8} error: {r['error']}"
    ok = {True: "yes", False: "NO", None: "-"}[r["within_1_and_2"]]
    return (f"{r['scenario']:<20} {r['kbps']:>5} {r['model']:<8} slots {r['slots']:>2} units {r['units']} "
            f"planned {_pair(r['planned']):>7} executed {_pair(r['executed']):>7} within {ok:<3} "
            f"({r['wall_s']} s)")


if __name__ == "__main__":
    raise SystemExit(main())
