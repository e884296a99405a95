#!/usr/bin/env python3
"""Goodput of one picture over one hop against bandwidth_kbps, over a SIMULATED link and in the emulator.

Simulated (always): the transfer protocol (testbed.net.transfer Sender/Inbox) and the transmit
scheduler (testbed.net.middleware.Scheduler pacing each side at bandwidth_kbps) over an
in-process, event-driven link model: per-frame loss (seeded), delay_ms latency, and the
real per-packet overhead (frame header, network header with the origin's tag, MAC). It
carries the transfer alone: no routing traffic.

Emulator (``--emulator``): the same over one real hop of the emulator, with the broker and
two node processes (``testbed.run.mission.run`` in paths mode, lockstep): home ``base`` and
UAV ``u1`` within range. u1 starts one waypoint from its target, still in range of base, so
routing has converged when it reaches the target at step 1 and takes the picture; the time
runs from u1's ``picture_taken`` event to base's ``picture_stored`` event (emulated seconds
from the node logs), so it includes the sharing protocol's inventory exchange and offer and
the signed HELLO/TC frames that share u1's rate. Loss is the topology's ``radio.loss`` (on
every frame, HELLOs included). Each point is the median of ``--emulator-repeat`` runs
(seeds 0, 1, ...). The lossless points are fitted to the capacity model's
``8 * size / (EFFICIENCY * (bandwidth - CONTROL_KBPS))`` (testbed/model/capacity.py), and
the constants in use are shown beside the fit with their error at every rate.

goodput = picture bytes * 8 / (time from the first transmission, or picture_taken, to the
verified copy at the receiver) / bandwidth. Goals (issue 4): >= 90 % without loss, >= 80 %
at 5 % loss.

    python scripts/bench_transfer.py [--json] [--size-kb 48] [--seeds 10] [--emulator]
"""

from __future__ import annotations

import argparse
import heapq
import json
import random
import statistics
import sys
import tempfile
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from testbed.model.camera import take_picture
from testbed.net import frames, packets
from testbed.net.middleware import Scheduler, TrafficClass
from testbed.net.transfer import Inbox, Sender

OVERHEAD = frames.HEADER_LEN + packets.OVERHEAD + frames.MAC_LEN  # frame header, network header and origin tag, MAC
BANDWIDTHS = (64, 128, 256, 512, 1024, 2048)
LOSSES = (0.0, 0.05)
GOALS = {0.0: 0.90, 0.05: 0.80}
EMULATOR_BANDWIDTHS = (128, 512, 2048)


def one_transfer(size_kb: float, rate_kbps: float, loss: float, delay_ms: float, seed: int) -> dict:
    picture = take_picture("t1", 1, "u1", size_kb, seed)
    rng = random.Random(seed * 7919 + int(rate_kbps) + int(loss * 1000))
    sender, inbox = Sender(picture), Inbox()
    sched = {"s": Scheduler(rate_kbps, 256_000, True), "r": Scheduler(rate_kbps, 256_000, True)}
    air: list[tuple[float, int, str, bytes]] = []
    n = 0
    t, t0, stored_at = 0.0, 0.0, None
    delay = delay_ms / 1000.0
    wire_bytes = 0
    for _ in range(1_000_000):
        while air and air[0][0] <= t + 1e-12:
            _, _, to, msg = heapq.heappop(air)
            if to == "r":
                for reply in inbox.on_message(msg, t):
                    sched["r"].enqueue(reply + bytes(OVERHEAD), TrafficClass.MISSION)
                if stored_at is None and picture.sha256 in inbox.store:
                    stored_at = t
            else:
                sender.on_message(msg, t)
        if stored_at is not None:
            break
        for msg in sender.poll(t):
            sched["s"].enqueue(msg + bytes(OVERHEAD), TrafficClass.MISSION)
        for name, other in (("s", "r"), ("r", "s")):
            while (frame := sched[name].dequeue(t)) is not None:
                if name == "s":
                    wire_bytes += len(frame)
                if rng.random() < loss:
                    continue
                n += 1
                arrival = t + sched[name].tx_seconds(len(frame)) + delay
                heapq.heappush(air, (arrival, n, other, frame[: len(frame) - OVERHEAD]))
        times = [air[0][0]] if air else []
        times += [x for x in (sched["s"].next_departure(t), sched["r"].next_departure(t), sender.next_wakeup()) if x is not None]
        later = [x for x in times if x > t + 1e-12]
        if not later:
            if not times:
                raise RuntimeError("simulation stalled")
            t += 1e-4
        else:
            t = min(later)
    assert stored_at is not None and inbox.store[picture.sha256].data == picture.data
    seconds = stored_at - t0
    return {
        "seconds": seconds,
        "goodput": picture.size * 8 / 1000.0 / seconds / rate_kbps,
        "retransmitted": sender.stats.chunks_retransmitted,
        "chunks": sender.n_chunks,
        "wire_bytes": wire_bytes,
        "picture_bytes": picture.size,
    }


# -- the same over one real hop of the emulator -------------------------------------------------
def emulator_transfer(size_kb: float, rate_kbps: float, loss: float, delay_ms: float, seed: int, workdir: Path,
                      isolation: str = "auto", time_scale: float = 1.0) -> dict:
    """One picture from u1 to base over one hop of the emulator; figures from the node logs."""
    from testbed.run import mission

    # Four times the transfer at the full rate: room for retransmissions at 5 % loss.
    step_s = max(5.0, round(4 * size_kb * 8 / rate_kbps, 1))
    topo = {
        "name": "bench-one-hop", "seed": seed,
        "map": {"width": 4, "height": 2, "spacing": 2},
        "radio": {"range": 4.5, "bandwidth_kbps": rate_kbps, "delay_ms": delay_ms, "loss": loss},
        "home": {"name": "base", "pos": [0, 0]},
        "uavs": [{"name": "u1", "start": [2, 0]}],
        "targets": [{"name": "t1", "pos": [4, 0]}],
        "images": {"size_kb": size_kb},
        "clock": {"step_seconds": step_s, "time_scale": time_scale, "max_steps": 3},
    }  # fmt: skip
    tag = f"{int(rate_kbps)}-{int(loss * 100)}-{seed}"
    topo_file, paths_file, out = workdir / f"{tag}.yaml", workdir / f"{tag}.json", workdir / f"run-{tag}"
    topo_file.write_text(yaml.safe_dump(topo, sort_keys=False))
    paths_file.write_text(json.dumps({"paths": {"u1": [[2, 0], [4, 0]]}}))
    results = mission.run(topo_file, isolation=isolation, out=out, paths_file=paths_file)

    def first(node: str, event: str) -> dict | None:
        with open(out / "nodes" / f"{node}.jsonl") as fh:
            return next((e for e in map(json.loads, fh) if e["event"] == event), None)

    taken, stored = first("u1", "picture_taken"), first("base", "picture_stored")
    fig = {"seconds": None, "goodput": None, "isolation": results["isolation"], "step_seconds": step_s,
           "retransmitted": results.get("transfer", {}).get("u1", {}).get("chunks_retransmitted")}  # fmt: skip
    if taken is not None and stored is not None:
        fig["seconds"] = stored["t"] - taken["t"]
        fig["picture_bytes"] = taken["bytes"]
        fig["goodput"] = taken["bytes"] * 8 / 1000.0 / fig["seconds"] / rate_kbps
    return fig


def fit_capacity(size_kb: float, points: list[tuple[float, float]]) -> dict:
    """EFFICIENCY and CONTROL_KBPS fitted to (bandwidth_kbps, seconds) points: 1/seconds is
    linear in the bandwidth, weighted so that every rate counts by its relative error."""
    import numpy as np

    from testbed.model import capacity

    bw = np.array([p[0] for p in points], dtype=float)
    secs = np.array([p[1] for p in points], dtype=float)
    slope, intercept = np.polyfit(bw, 1.0 / secs, 1, w=secs)
    efficiency, control = float(slope * 8 * size_kb), float(-intercept / slope)

    def errors(eff: float, ctl: float) -> dict[str, float]:
        return {f"{b:g}": round(100 * (8 * size_kb / (eff * (b - ctl)) / s - 1), 2) for b, s in points}

    return {"efficiency": round(efficiency, 4), "control_kbps": round(control, 3),
            "error_pct": errors(efficiency, control),
            "in_use": {"efficiency": capacity.EFFICIENCY, "control_kbps": capacity.CONTROL_KBPS,
                       "error_pct": errors(capacity.EFFICIENCY, capacity.CONTROL_KBPS)}}


def emulator_rows(size_kb: float, delay_ms: float, repeat: int, isolation: str, time_scale: float,
                  bandwidths=EMULATOR_BANDWIDTHS) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="tb-bench-transfer-") as tmp:
        for loss in LOSSES:
            for bw in bandwidths:
                runs = [emulator_transfer(size_kb, bw, loss, delay_ms, seed, Path(tmp), isolation, time_scale)
                        for seed in range(repeat)]  # fmt: skip
                # A picture that did not arrive counts as goodput 0 (never as a gap in the median).
                goodputs = [r["goodput"] or 0.0 for r in runs]
                secs = [r["seconds"] for r in runs if r["seconds"] is not None]
                rows.append({
                    "bandwidth_kbps": bw,
                    "loss": loss,
                    "goodput_median": round(statistics.median(goodputs), 4),
                    "goodput_min": round(min(goodputs), 4),
                    "goodput_runs": [round(g, 4) for g in goodputs],
                    "seconds_median": round(statistics.median(secs), 4) if secs else None,
                    "retransmitted_median": statistics.median(r["retransmitted"] or 0 for r in runs),
                    "delivered": len(secs),
                    "runs": len(runs),
                    "step_seconds": runs[0]["step_seconds"],
                    "isolation": runs[0]["isolation"],
                    "goal": GOALS[loss],
                    "meets_goal": statistics.median(goodputs) >= GOALS[loss],
                })  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    ap.add_argument("--size-kb", type=float, default=48.0, help="picture size (default 48, the topology default)")
    ap.add_argument("--seeds", type=int, default=10, help="runs per point, averaged (default 10)")
    ap.add_argument("--delay-ms", type=float, default=5.0, help="one-hop latency (default 5)")
    ap.add_argument("--emulator", action="store_true", help="also measure over one real hop of the emulator")
    ap.add_argument("--emulator-repeat", type=int, default=3, help="emulator runs per point, median (default 3)")
    ap.add_argument("--emulator-bandwidths", default=",".join(map(str, EMULATOR_BANDWIDTHS)),
                    help="kbit/s, comma separated (default %(default)s)")
    ap.add_argument("--isolation", choices=("auto", "netns", "process"), default="auto", help="emulator isolation")
    ap.add_argument("--time-scale", type=float, default=1.0, help="emulator time_scale (default 1: real time)")
    args = ap.parse_args(argv)
    rows = []
    for loss in LOSSES:
        for bw in BANDWIDTHS:
            runs = [one_transfer(args.size_kb, bw, loss, args.delay_ms, seed) for seed in range(args.seeds)]
            goodputs = [r["goodput"] for r in runs]
            rows.append({
                "bandwidth_kbps": bw,
                "loss": loss,
                "goodput_mean": round(statistics.mean(goodputs), 4),
                "goodput_min": round(min(goodputs), 4),
                "seconds_mean": round(statistics.mean(r["seconds"] for r in runs), 4),
                "retransmitted_mean": round(statistics.mean(r["retransmitted"] for r in runs), 2),
                "chunks": runs[0]["chunks"],
                "goal": GOALS[loss],
                "meets_goal": statistics.mean(goodputs) >= GOALS[loss],
            })
    result = {
        "what": "transfer protocol + scheduler over a SIMULATED one-hop link (not the emulator)",
        "picture_kb": args.size_kb,
        "delay_ms": args.delay_ms,
        "frame_overhead_bytes": OVERHEAD,
        "seeds": args.seeds,
        "rows": rows,
        "all_goals_met": all(r["meets_goal"] for r in rows),
    }
    if args.emulator:
        bws = tuple(float(b) if "." in b else int(b) for b in args.emulator_bandwidths.split(","))
        emu = emulator_rows(args.size_kb, args.delay_ms, args.emulator_repeat, args.isolation, args.time_scale, bws)
        lossless = [(r["bandwidth_kbps"], r["seconds_median"]) for r in emu
                    if r["loss"] == 0.0 and r["seconds_median"] is not None]
        result["emulator"] = {
            "what": "one picture u1 -> base over ONE REAL HOP of the emulator (broker + node processes), "
                    "picture_taken to picture_stored, emulated seconds",
            "time_scale": args.time_scale,
            "repeat": args.emulator_repeat,
            "rows": emu,
            "all_goals_met": all(r["meets_goal"] for r in emu),
            "capacity_fit": fit_capacity(args.size_kb, lossless) if len(lossless) >= 2 else None,
        }  # fmt: skip
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"Transfer goodput, one {args.size_kb:g} kB picture over ONE SIMULATED HOP "
          f"(delay {args.delay_ms:g} ms, {OVERHEAD} B frame overhead, mean of {args.seeds} seeds).")
    print("This measures the protocol and the scheduler over a simulated link, not the emulator.")
    print(f"{'bandwidth kbit/s':>16} {'loss':>5} {'goodput':>8} {'min':>6} {'seconds':>8} {'retx':>5} {'goal':>5}  ok")
    for r in rows:
        print(f"{r['bandwidth_kbps']:>16} {r['loss']:>5.0%} {r['goodput_mean']:>8.1%} {r['goodput_min']:>6.1%} "
              f"{r['seconds_mean']:>8.3f} {r['retransmitted_mean']:>5.1f} {r['goal']:>5.0%}  {'yes' if r['meets_goal'] else 'NO'}")
    print("all goals met" if result["all_goals_met"] else "SOME GOALS NOT MET")
    if args.emulator:
        emu = result["emulator"]
        sim = {(r["bandwidth_kbps"], r["loss"]): r for r in rows}
        print()
        print(f"The same over ONE REAL HOP of the emulator (broker + node processes, {emu['rows'][0]['isolation']}, "
              f"time_scale {emu['time_scale']:g}, median of {emu['repeat']}), beside the simulated figure.")  # fmt: skip
        print(f"{'bandwidth kbit/s':>16} {'loss':>5} {'emulator':>8} {'min':>6} {'seconds':>8} {'retx':>5} "
              f"{'simulated':>9} {'goal':>5}  ok")  # fmt: skip
        for r in emu["rows"]:
            s_row = sim.get((r["bandwidth_kbps"], r["loss"]))
            simulated = f"{s_row['goodput_mean']:.1%}" if s_row else "-"
            secs = f"{r['seconds_median']:.3f}" if r["seconds_median"] is not None else "-"
            print(f"{r['bandwidth_kbps']:>16} {r['loss']:>5.0%} {r['goodput_median']:>8.1%} {r['goodput_min']:>6.1%} "
                  f"{secs:>8} {r['retransmitted_median']:>5} {simulated:>9} {r['goal']:>5.0%}  "
                  f"{'yes' if r['meets_goal'] else 'NO'}")  # fmt: skip
        print("all emulator goals met" if emu["all_goals_met"] else "SOME EMULATOR GOALS NOT MET")
        if (fit := emu["capacity_fit"]) is not None:
            use = fit["in_use"]
            print(f"capacity model fit (lossless): EFFICIENCY {fit['efficiency']}, CONTROL_KBPS {fit['control_kbps']} "
                  f"(error % by rate {fit['error_pct']}); in testbed/model/capacity.py: {use['efficiency']}, "
                  f"{use['control_kbps']} (error % {use['error_pct']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
