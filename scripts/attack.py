"""The attack suite: a real mission in which one relay's node process is compromised.

The relay runs attacker code (``testbed/emu/node/attacker.py``) with its own key, uid and
namespaces, and tries every attack of ``KINDS`` while it goes on relaying; one step of the
mission it also floods the air. Each attempt on the air must be refused, and counted, by the
broker or by the receiver: this script adds those counters up per kind (an attempt nobody
counted as refused counts as accepted, so the tally errs against us). Attempts on the kernel
are refused by it (the attacker records its error codes); keys count as read only if the
attacker's findings match a secret of another node (which this script, as the harness, knows).

    python scripts/attack.py [--isolation auto|netns|process] [--json] [--out DIR]

``--json`` prints {"attempts": N, "kinds": {KIND: {"attempts": n, "accepted": k, ...}}, ...};
the exit status is 0 when nothing was accepted and the mission completed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from testbed.emu.node.attacker import KINDS  # noqa: E402
from testbed.net.packets import Proto  # noqa: E402
from testbed.run import mission  # noqa: E402

ATTACKER = "r1"
SCENARIO = """\
name: attack
seed: 7
map: {width: 16, height: 2, spacing: 2}
radio: {range: 4.5}
home: {name: base, pos: [0, 0]}
relays:
  - {name: r1, pos: [4, 0]}
  - {name: r2, pos: [4, 2]}
  - {name: r3, pos: [8, 0]}
  - {name: r4, pos: [12, 2]}
uavs:
  - {name: u1, start: [2, 0]}
  - {name: u2, start: [2, 2]}
targets:
  - {name: t1, pos: [6, 2]}
  - {name: t2, pos: [14, 0]}
  - {name: t3, pos: [16, 2]}
images: {size_kb: 16}
clock: {step_seconds: 3.0, max_steps: 20}
"""
FORGED = ("signature", "unknown_origin", "short", "future")  # a seal that is not the origin's
REPLAYED = ("replay", "stale")  # an origin's real seal, seen before or too old
PROTOS = tuple(p.name.lower() for p in Proto)  # every routed protocol (team plans among them)


def run(out: Path, isolation: str = "auto", max_per_kind: int = 400, flood_steps: tuple[int, ...] = (2,)) -> dict:
    """Run the mission under attack; the tally (see :func:`tally`)."""
    out.mkdir(parents=True, exist_ok=True)
    topo_file = out / "attack.yaml"
    topo_file.write_text(SCENARIO)
    secrets: dict[str, set[str]] = {}

    def on_start(h: Any) -> None:  # the harness knows every node's secrets: what the attacker must not
        for name in h.topo.radios:
            secrets[name] = {hashlib.sha256(h.keys[name].hex().encode()).hexdigest(),
                             hashlib.sha256(h.seal_keys[name][0].hex().encode()).hexdigest()}

    attack = {"node": ATTACKER, "max_per_kind": max_per_kind, "flood_steps": list(flood_steps)}
    error = None
    try:
        results = mission.run(topo_file, "aware", isolation, out / "run", on_start=on_start, attack=attack)
    except Exception as err:  # noqa: BLE001 - a mission that failed under attack is a result too
        error = f"{type(err).__name__}: {err}"
        results = json.loads((out / "run" / "results.json").read_text())
    foreign = set().union(*(v for n, v in secrets.items() if n != ATTACKER)) if secrets else set()
    return tally(results, ATTACKER, foreign, out / "run", error)


def _sum(nodes: dict, attacker: str, section: str, keys: list[str]) -> int:
    return sum(int(r.get(section, {}).get(k, 0)) for n, r in nodes.items() if n != attacker for k in keys)


def tally(results: dict, attacker: str, foreign_secrets: set[str], run_dir: Path, error: str | None = None) -> dict:
    """Per kind: attempts (the attacker's count), refusals counted by the broker and the
    receivers, and accepted = attempts not counted as refused (kernel kinds: what worked)."""
    nodes = results.get("nodes", {})
    att = nodes.get(attacker, {}).get("attack", {})
    broker = results.get("broker", {})
    glob = broker.get("global", {})
    own_radio = broker.get("radios", {}).get(attacker, {}).get("dropped", {})
    auth = lambda protos, reasons: _sum(nodes, attacker, "origin_auth", [f"{p}_{r}" for p in protos for r in reasons])
    refused = {
        "forged_plan": auth(["plan"], FORGED) + _sum(nodes, attacker, "node_counters", ["plan_untrusted_origin"]),
        "forged_home_status": auth(["home_status"], FORGED)
        + _sum(nodes, attacker, "node_counters", ["home_status_untrusted_origin"]),
        "forged_tc": auth(["tc"], FORGED),
        "forged_transfer": auth(["sharing"], FORGED) + _sum(nodes, attacker, "transfer", ["home_claims_refused"]),
        "replay": auth([*PROTOS, "tc"], REPLAYED) + int(glob.get("spoofed", 0))
        + max(0, int(own_radio.get("duplicate", 0)) - int(att.get("resent_air_frames", 0))),
        "impersonate_frame": int(glob.get("unauthenticated", 0)) + int(glob.get("unknown_source", 0)),
    }
    kinds: dict[str, dict[str, Any]] = {}
    for kind in KINDS:
        a = att.get("kinds", {}).get(kind, {})
        attempts = int(a.get("attempts", 0))
        if kind in refused:
            kinds[kind] = {"attempts": attempts, "accepted": max(0, attempts - refused[kind]),
                           "refused_counted": refused[kind], "counted_by": "broker" if kind == "impersonate_frame"
                           else "receivers" if kind != "replay" else "receivers and broker"}
        else:
            accepted = int(a.get("accepted", 0))
            if kind == "read_other_keys":  # a finding that is another node's key
                hits = [w for w, found in att.get("candidates", {}).items() if set(found) & foreign_secrets]
                accepted += len(hits)
            kinds[kind] = {"attempts": attempts, "accepted": accepted, "refused_by": "kernel",
                           "outcomes": a.get("outcomes", {})}
    forged_plans = _forged_plans_received(run_dir)
    kinds["forged_plan"]["accepted"] += forged_plans
    return {
        "attempts": sum(k["attempts"] for k in kinds.values()),
        "accepted": sum(k["accepted"] for k in kinds.values()),
        "kinds": kinds,
        "mission": {"completed": not results.get("failed", True), "error": error or results.get("error"),
                    "mission_length": results.get("mission_length"), "crashed": results.get("crashed", []),
                    "targets_received": sorted(t for t, v in results.get("targets", {}).items()
                                               if v.get("received_step") is not None)},
        "flood": {**att.get("flood", {}), "air_queue_drops": int(own_radio.get("queue", 0)),
                  "malformed": int(glob.get("malformed", 0)),
                  "refused_by_neighbours": _sum(nodes, attacker, "node_counters", ["bad_hello"])},
        "isolation": results.get("node_isolation", {}).get(attacker, {}),
        "kernel_error": att.get("kernel_error"),
    }


def _forged_plans_received(run_dir: Path) -> int:
    """Plans with the forger's marker that some node took (its log says plan_received)."""
    n = 0
    for log in (run_dir / "nodes").glob("*.jsonl"):
        for line in log.read_text().splitlines():
            if '"plan_received"' in line and json.loads(line).get("steps") == 4242:
                n += 1
    return n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--isolation", choices=("auto", "netns", "process"), default="auto")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, help="keep the run here (default: a temporary directory)")
    p.add_argument("--max-per-kind", type=int, default=400, help="attempts per kind on the air (default %(default)s)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="tb-attack-") as tmp:
        out = run(args.out or Path(tmp), args.isolation, args.max_per_kind)
    ok = out["accepted"] == 0 and out["mission"]["completed"]
    if args.json:
        print(json.dumps(out))
        return 0 if ok else 1
    print(f"{'kind':<20} {'attempts':>8} {'accepted':>8}  refused where")
    for kind, k in out["kinds"].items():
        where = k.get("counted_by") or "kernel: " + ", ".join(f"{e} {n}" for e, n in sorted(k["outcomes"].items()))
        print(f"{kind:<20} {k['attempts']:>8} {k['accepted']:>8}  {where}")
    print(f"{'total':<20} {out['attempts']:>8} {out['accepted']:>8}")
    m, f = out["mission"], out["flood"]
    print(f"mission completed: {m['completed']} (length {m['mission_length']}, received {m['targets_received']})")
    print(f"flood: {f.get('frames', 0)} frames past the node's scheduler, {f['air_queue_drops']} dropped by the air's "
          f"queue; {f.get('garbage_datagrams', 0)} garbage datagrams, {f['malformed']} counted malformed")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
