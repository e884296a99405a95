#!/usr/bin/env python3
"""Goodput of one picture over one hop against bandwidth_kbps, over a SIMULATED link.

This measures the transfer protocol (testbed.transfer Sender/Inbox) and the transmit
scheduler (testbed.middleware.Scheduler pacing each side at bandwidth_kbps) over an
in-process, event-driven link model: per-frame loss (seeded), delay_ms latency, and the
real frame overhead (19-byte frame header + 8-byte network header + 16-byte MAC per
message). It does not run the emulator (broker, node processes); that measurement is added
by the node runtime.

goodput = picture bytes * 8 / (time from the first transmission to the verified copy at the
receiver) / bandwidth. Goals (issue 4): >= 90 % without loss, >= 80 % at 5 % loss.

    python scripts/bench_transfer.py [--json] [--size-kb 48] [--seeds 10]
"""

from __future__ import annotations

import argparse
import heapq
import json
import random
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from testbed.camera import take_picture  # noqa: E402
from testbed.middleware import Scheduler, TrafficClass  # noqa: E402
from testbed.transfer import Inbox, Sender  # noqa: E402

OVERHEAD = 19 + 8 + 16
BANDWIDTHS = (64, 128, 256, 512, 1024, 2048)
LOSSES = (0.0, 0.05)
GOALS = {0.0: 0.90, 0.05: 0.80}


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    ap.add_argument("--size-kb", type=float, default=48.0, help="picture size (default 48, the topology default)")
    ap.add_argument("--seeds", type=int, default=10, help="runs per point, averaged (default 10)")
    ap.add_argument("--delay-ms", type=float, default=5.0, help="one-hop latency (default 5)")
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
