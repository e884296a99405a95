#!/usr/bin/env python3
"""What origin authentication costs: bytes per frame, frames per second, memory per node.

Figures (issue 14):

* ``crypto``: in this process, microseconds to sign (Ed25519) and verify a full message as
  a TC is, to recognise a TC's flood copy, to tag and open a full packet (the pairwise
  key's BLAKE2b), and the frame MAC alone for comparison; what one core can sign or verify
  per second; the bytes each adds (76 per TC, 28 per packet) as a share of a full frame.
* ``scale``: the same 100-radio run (``scripts/bench_clock.py``'s mesh: home, relays in a
  grid, 2 UAVs, no agents; lockstep phases of one emulated second for ``--emulated-s``
  seconds, in ``process`` isolation), once with the code of ``--old`` (a source tree of
  the code before, which has ``scripts/bench_clock.py``) and once with this checkout's,
  alternating, ``--repeat`` times, both byte-compiled first:
  frames and bytes on the air, mean bytes per frame, the broker's frames per wall second of
  the phases, CPU seconds of the whole run (harness, zygotes, broker, nodes: their rusage)
  per thousand frames, when routing converged, and the nodes' memory (RSS, USS, PSS; goal
  RSS <= 40 MB each).

    python scripts/bench_origin.py (--old DIR | --old-rev REV) [--repeat N] [--radios N] [--json]

Traffic goes only to loopback. ``--old`` is a source tree with ``testbed/`` in it;
``--old-rev`` a git revision of this repository, exported to a temporary tree
(``09ad54c``: main before origin authentication).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def crypto(n: int = 2000) -> dict:
    """Per-message costs, measured here (best of 5 rounds of ``n``)."""
    sys.path.insert(0, str(ROOT))
    from testbed.net import frames, origin, packets

    (seed, pk), (seed2, pk2) = origin.new_keypair(), origin.new_keypair()
    keys = {1: pk, 2: pk2}
    a, b = origin.Sealer(1, seed, keys), origin.Sealer(2, seed2, keys)
    body = bytes(packets.MAX_BODY)
    ctx = packets.context(1, 2, 1, 1)
    sealed = [a.seal(ctx, body, 2, float(i)) for i in range(n)]
    key = bytes(32)
    frame = frames.Frame(frames.Kind.DATA, 1, 2, 7, bytes(frames.MAX_PAYLOAD), 0.0)

    def best(fn) -> float:
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return min(times) / n * 1e6

    seal_us = best(lambda: [a.seal(ctx, body, 2, 0.0) for _ in range(n)])
    verify_us = best(lambda: [b.verify("k", ctx, 1, s) for s in sealed])
    tagged = [a.seal_to(2, ctx, body, "p", float(i)) for i in range(5 * n)]
    tag_us = best(lambda: [a.seal_to(2, ctx, body, 2, 0.0) for _ in range(n)])
    it = iter(tagged)
    fresh = origin.Freshness(None, window=1 << 16)
    open_us = best(lambda: [b.open_from("p", ctx, 1, next(it), fresh, 1, 0.0) for _ in range(n)])
    b.verify("tc", b"T", 1, tc := a.seal(b"T", bytes(600), "tc", 0.0), flood=True)
    copy_us = best(lambda: [b.verify("tc", b"T", 1, tc, flood=True) for _ in range(n)])
    data = frames.encode(frame, key)
    mac_us = best(lambda: [frames.decode(data, lambda src: key) for _ in range(n)])
    return {
        "seal_us": round(seal_us, 1),
        "verify_us": round(verify_us, 1),
        "packet_tag_us": round(tag_us, 2),
        "packet_open_us": round(open_us, 2),
        "bytes_per_packet": origin.PAIR_OVERHEAD,
        "flood_copy_us": round(copy_us, 2),
        "frame_mac_check_us": round(mac_us, 2),
        "seals_per_s_one_core": round(1e6 / seal_us),
        "verifies_per_s_one_core": round(1e6 / verify_us),
        "bytes_per_tc": origin.OVERHEAD,
        "share_of_a_full_frame_pct": {"packet": round(100 * origin.PAIR_OVERHEAD / frames.MAX_FRAME, 1),
                                      "tc": round(100 * origin.OVERHEAD / frames.MAX_FRAME, 1)},
    }


# -- the scale run, in a child process with the code of one tree -----------------------------------
def _scale_child(n_radios: int, emulated_s: float) -> dict:
    """Runs with sys.path[0] = the tree under test (old or new): uses only the API both share."""
    sys.path.insert(0, str(Path(os.environ["BENCH_TREE"]) / "scripts"))
    import bench_clock

    from testbed.emu import protocol
    from testbed.model import topology
    from testbed.run.harness import Harness

    relays, w, h = bench_clock._grid(n_radios)
    with tempfile.TemporaryDirectory(prefix="tb-bench-origin-") as tmp:
        topo_file = Path(tmp) / f"mesh-{n_radios}.yaml"
        topo_file.write_text(bench_clock.SCALE_TOPOLOGY.format(n=n_radios, w=w, h=h, relays=relays))
        topo = topology.load(topo_file)
        radios = list(topo.radios)
        with Harness(topo, topo_file, Path(tmp) / "run", isolation="process", agents=False) as hs:
            bench_clock.apply_start_state(hs, topo)
            t, wall, converged = 0.0, 0.0, None
            while t < emulated_s:
                w0 = time.monotonic()
                hs.broker.send(protocol.Run(0, t, t + 1.0, radios))
                hs.broker.expect(protocol.Ran, 3600)
                wall += time.monotonic() - w0
                t += 1.0
                print(f"  {os.environ['BENCH_TREE']}: {t:.0f} emulated s, {wall:.1f} wall s", file=sys.stderr, flush=True)
                if converged is None:
                    reports = [c.ask(protocol.GetReport(t), protocol.Report, 120).report for c in hs.nodes.values()]
                    if all(len(r["routes"]) == len(radios) - 1 for r in reports):
                        converged = t
            memory = bench_clock._memory([c.proc.pid for c in hs.nodes.values()])
            memory["by_role"] = bench_clock.memory_by_role(hs, topo)
            final = [c.ask(protocol.GetReport(t), protocol.Report, 120).report for c in hs.nodes.values()]
            # An honest run refuses nothing (the old code has no seals: none there either).
            refused = sum(n for r in final for k, n in r.get("origin_auth", {}).items() if not k.endswith("_accepted"))
            stats = hs.broker.ask(protocol.GetStats(), protocol.Stats, 120).stats
    frames = sum(r["sent_frames"] for r in stats["radios"].values())
    sent = sum(r["sent_bytes"] for r in stats["radios"].values())
    return {"frames": frames, "bytes": sent, "phase_wall_s": round(wall, 2), "convergence_emulated_s": converged,
            "memory": memory, "seal_refusals": refused}


def scale_once(tree: Path, n_radios: int, emulated_s: float) -> dict:
    """One run of the tree's code in a child process; its CPU (and its children's) from rusage."""
    env = {**os.environ, "PYTHONPATH": str(tree), "BENCH_TREE": str(tree)}
    code = (f"import sys, json; sys.path.insert(0, {str(tree)!r}); sys.path.insert(1, {str(ROOT / 'scripts')!r});"
            f"import bench_origin; print(json.dumps(bench_origin._scale_child({n_radios}, {emulated_s})))")
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True, cwd=tree)
    out = proc.stdout.read() if proc.stdout else ""
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"scale run of {tree} failed with status {proc.returncode}")
    r = json.loads(out.strip().splitlines()[-1])
    cpu = usage.ru_utime + usage.ru_stime
    r["cpu_s"] = round(cpu, 2)
    r["bytes_per_frame"] = round(r["bytes"] / r["frames"], 1)
    r["frames_per_wall_s"] = round(r["frames"] / r["phase_wall_s"])
    r["cpu_ms_per_1000_frames"] = round(1000 * 1000 * cpu / r["frames"], 1)
    return r


def scale(old: Path, n_radios: int, emulated_s: float, repeat: int) -> dict:
    runs: dict[str, list[dict]] = {"old": [], "new": []}
    for tree in (old, ROOT):  # byte-compiled, as an installed package is, in both trees alike
        subprocess.run([sys.executable, "-m", "compileall", "-q", "testbed", "agent", "asp"], cwd=tree, check=True,
                       stdout=subprocess.DEVNULL)
    for _ in range(repeat):  # alternating, so that the machine's load falls on both alike
        runs["old"].append(scale_once(old, n_radios, emulated_s))
        runs["new"].append(scale_once(ROOT, n_radios, emulated_s))
    keys = ("frames", "bytes_per_frame", "frames_per_wall_s", "cpu_ms_per_1000_frames", "cpu_s",
            "convergence_emulated_s")
    med = {side: {k: statistics.median(r[k] for r in rs if r[k] is not None) for k in keys}
           for side, rs in runs.items()}
    for side, rs in runs.items():
        for m in ("rss_mb_mean", "rss_mb_max", "uss_mb_mean", "pss_mb_mean"):
            med[side][m] = statistics.median(r["memory"][m] for r in rs)
    ratio = {k: round(med["new"][k] / med["old"][k], 3) for k in ("bytes_per_frame", "frames_per_wall_s",
                                                                 "cpu_ms_per_1000_frames")}
    return {"radios": n_radios, "emulated_s": emulated_s, "repeat": repeat, "old_tree": str(old),
            "median": med, "new_over_old": ratio, "runs": runs,
            "rss_goal_met": med["new"]["rss_mb_max"] <= 40.0,
            "seal_refusals_new": sum(r.get("seal_refusals", 0) for r in runs["new"])}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--old", type=Path, help="source tree of the code before (e.g. git archive main | tar -x -C DIR)")
    p.add_argument("--old-rev", help="a git revision of this repository to export as the old tree")
    p.add_argument("--radios", type=int, default=100)
    p.add_argument("--emulated-s", type=float, default=20.0, help="emulated seconds per run (default %(default)s)")
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--only", choices=("crypto", "scale"))
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="tb-bench-origin-old-") as tmp:
        if args.old_rev is not None and args.only != "crypto":
            args.old = Path(tmp)
            try:
                archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.old_rev], capture_output=True,
                                         check=True).stdout
            except (OSError, subprocess.CalledProcessError):
                print(f"bench_origin: --old-rev {args.old_rev}: not a revision of {ROOT}", file=sys.stderr)
                return 2
            subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        if args.only != "crypto" and (args.old is None or not (args.old / "testbed" / "emu").is_dir()):
            print(f"bench_origin: --old {args.old}: not a source tree with testbed/ in it", file=sys.stderr)
            return 2
        return _measure(args)


def _measure(args: argparse.Namespace) -> int:
    out: dict = {"machine": {"cpus": os.cpu_count(), "load": os.getloadavg()[0]}, "date": time.strftime("%Y-%m-%d %H:%M")}
    if args.only in (None, "crypto"):
        out["crypto"] = crypto()
    if args.only in (None, "scale"):
        out["scale"] = scale(args.old.resolve(), args.radios, args.emulated_s, args.repeat)
    if args.json:
        print(json.dumps(out))
        return 0
    if "crypto" in out:
        c = out["crypto"]
        print(f"TC: sign {c['seal_us']} us, verify {c['verify_us']} us, flood copy {c['flood_copy_us']} us "
              f"(one core: {c['seals_per_s_one_core']} signs/s, {c['verifies_per_s_one_core']} verifies/s), "
              f"+{c['bytes_per_tc']} bytes; packet: tag {c['packet_tag_us']} us, open {c['packet_open_us']} us, "
              f"+{c['bytes_per_packet']} bytes; frame MAC {c['frame_mac_check_us']} us; share of a full frame "
              f"{c['share_of_a_full_frame_pct']} %")
    if "scale" in out:
        s = out["scale"]
        print(f"{s['radios']} radios, {s['emulated_s']} emulated s, median of {s['repeat']} (old: {s['old_tree']})")
        cols = ("frames", "bytes_per_frame", "frames_per_wall_s", "cpu_ms_per_1000_frames", "convergence_emulated_s",
                "rss_mb_mean", "rss_mb_max", "uss_mb_mean", "pss_mb_mean")
        print(f"{'':>4} " + " ".join(f"{c:>14.14}" for c in cols))
        for side in ("old", "new"):
            print(f"{side:>4} " + " ".join(f"{s['median'][side][c]:>14}" for c in cols))
        print(f"new/old: {s['new_over_old']}; RSS goal (<= 40 MB per node) met: {s['rss_goal_met']}; "
              f"seals refused in these honest runs: {s['seal_refusals_new']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
