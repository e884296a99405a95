#!/usr/bin/env python3
"""Benchmarks of the broker (the emulated air); prints a table, or one JSON object with --json.

Figures (issue 2, "Benchmarks"):

* ``broker_vs_raw``: frames per second the broker forwards under saturation, divided by the
  frames per second a bare Python UDP relay (a blocking ``recvfrom``/``sendto`` loop in its
  own process) forwards, measured in the same run with the same sender and frames. Goal >= 0.5.
* ``bandwidth_error_pct``: worst relative error of the goodput a saturating sender gets
  through the broker at 64, 512 and 2048 kbit/s, in emulated time, from the broker's
  counters (whole frame bytes, which is what the broker's rate limit counts). Goal <= 3 %.
  ``bandwidth_wall_error_pct`` is the same measured at the receiving socket with the wall
  clock (first to last delivery, times ``time_scale``), which also catches scheduling lag.
* ``tc_tbf_error_pct`` (root with ``tc`` only): the same measured for ``tc tbf`` on a veth
  pair between two network namespaces created here (``tb-bench-*``) and deleted in
  ``finally``; goodput in the bytes tbf shapes (Ethernet frames: UDP payload + 42), in wall
  time, from the second to the last packet (so tbf's initial burst does not count).
* ``nodes_100``: start-up time, routing convergence and memory per node (rss, uss, pss) for
  100 radios in one connected mesh, with the real harness and node processes, in lockstep at
  the default routing timers (``scripts/bench_clock.py``, which also measures 25 and 250;
  ``--nodes-only`` runs only this, ``--no-nodes`` skips it, ``--nodes-isolation`` chooses the
  isolation). ``memory_by_role`` gives relays (forked from the base zygote) apart from home
  and the UAVs (forked from the reasoning zygote, with clingo and Pillow).

The broker_vs_raw and bandwidth figures measure the realtime air (the wall-clock broker);
the lockstep air's rates are exact by construction (tests/test_air.py).

Traffic goes only to loopback and to the namespaces this script creates.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from testbed.emu import lockstep, protocol
from testbed.emu.control import SyncControl
from testbed.net.frames import MAX_PAYLOAD, Frame, Kind, encode

RATES_KBPS = (64, 512, 2048)
WAIT_S = 30.0


# -- a broker subprocess with two radios a -> b ----------------------------------------------
class Broker:
    def __init__(self, *, bandwidth_kbps: float, time_scale: float, queue_kb: float = 256.0, delay_ms: float = 5.0):
        self.keys = {"a": os.urandom(32), "b": os.urandom(32)}
        self.socks = {}
        parent, child = socket.socketpair()
        env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "testbed.emu.broker", "--control-fd", str(child.fileno())],
                pass_fds=[child.fileno()], cwd=ROOT, env=env,
            )  # fmt: skip
        finally:
            child.close()
        self.ctl = SyncControl(parent, "broker")
        self.time_scale, self.t, self.seq = time_scale, 0.0, 0
        try:
            for n in ("a", "b"):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
                s.bind(("127.0.0.1", 0))
                self.socks[n] = s
            radios = {n: protocol.RadioEntry(i, self.keys[n].hex(), self.socks[n].getsockname()[:2])
                      for i, n in enumerate(("a", "b"))}
            reply = self.ctl.request(protocol.BrokerConfig(
                radios=radios, range=10.0, bandwidth_kbps=bandwidth_kbps, delay_ms=delay_ms, queue_kb=queue_kb,
                mode="realtime", time_scale=time_scale), WAIT_S)  # the wall-clock air: its forwarding speed
            if not isinstance(reply, protocol.Ready):
                raise RuntimeError(f"broker config failed: {reply}")
            self.addr = tuple(reply.addr)
            self.ctl.send(protocol.AirState(0, {"a": (0, 0), "b": (1, 0)}, {}))
        except BaseException:
            self.close()
            raise

    def frames(self, count: int, payload: bytes, dst: int = 1) -> list[bytes]:
        out = []
        key = self.keys["a"]
        for _ in range(count):
            self.seq += 1
            out.append(encode(Frame(Kind.DATA, 0, dst, self.seq, payload), key))
        return out

    def stats(self) -> dict:
        return self.ctl.request(protocol.GetStats(), WAIT_S).stats

    def run(self, dt: float) -> float:
        t0, self.t = self.t, self.t + dt
        self.ctl.send(protocol.Run(0, t0, self.t))
        return self.t

    def close(self) -> None:
        try:
            if self.proc.poll() is None:
                try:
                    self.ctl.send(protocol.Stop())
                    self.proc.wait(5)
                except Exception:
                    self.proc.terminate()
                    try:
                        self.proc.wait(3)
                    except subprocess.TimeoutExpired:
                        self.proc.kill()
                        self.proc.wait(3)
        finally:
            self.ctl.close()
            for s in self.socks.values():
                s.close()


# -- broker_vs_raw ------------------------------------------------------------------------------
RAW_RELAY = r"""
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
s.bind(("127.0.0.1", 0))
sink, warm = ("127.0.0.1", int(sys.argv[1])), float(sys.argv[2])
print(s.getsockname()[1], flush=True)
recv, send, clock, cpu = s.recvfrom, s.sendto, time.monotonic, time.process_time
n, samples = 0, []
while True:
    data, addr = recv(2048)
    if data == b"STOP":
        break
    send(data, sink)
    n += 1
    if n & 4095 == 0:  # sampled only while forwarding, so idle time never counts
        samples.append((clock(), n, cpu()))
start = next(x for x in samples if x[0] >= samples[0][0] + warm)
t2, n2, c2 = samples[-1]
print((n2 - start[1]) / (t2 - start[0]), (n2 - start[1]) / max(c2 - start[2], 1e-9), flush=True)
"""


def _blast(sock: socket.socket, dst, frames: list[bytes], seconds: float) -> int:
    """Send frames as fast as possible for ``seconds``; returns how many were sent."""
    send, end, i = sock.sendto, time.monotonic() + seconds, 0
    n = len(frames)
    while i < n:
        for d in frames[i : i + 256]:
            try:
                send(d, dst)
            except OSError:
                pass
        i += 256
        if time.monotonic() >= end:
            break
    return i


def measure_raw_relay(frames: list[bytes], warm_s: float, measure_s: float) -> tuple[float, float]:
    """(frames per wall second, frames per CPU second of the relay process)."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    src = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    proc = subprocess.Popen(
        [sys.executable, "-c", RAW_RELAY, str(sink.getsockname()[1]), str(warm_s)], stdout=subprocess.PIPE, text=True
    )
    try:
        dst = ("127.0.0.1", int(proc.stdout.readline()))
        _blast(src, dst, frames, warm_s + measure_s)
        time.sleep(0.3)  # let it drain its socket buffer
        for _ in range(100):  # STOP may be lost in a full buffer: repeat it
            src.sendto(b"STOP", dst)
            time.sleep(0.01)
            if proc.poll() is not None:
                break
        out, _ = proc.communicate(timeout=WAIT_S)
        wall, cpu = out.split()
        return float(wall), float(cpu)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        sink.close()
        src.close()


def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def measure_broker_forwarding(frames: list[bytes], broker: Broker, warm_s: float, measure_s: float) -> tuple[float, float]:
    """(frames per wall second, frames per CPU second of the broker process)."""
    src = broker.socks["a"]
    sent = _blast(src, broker.addr, frames, warm_s)
    w1, f1 = time.monotonic(), broker.stats()["radios"]["a"]["forwarded_frames"]
    c1 = _cpu_seconds(broker.proc.pid)
    _blast(src, broker.addr, frames[sent:], measure_s)
    w2, f2 = time.monotonic(), broker.stats()["radios"]["a"]["forwarded_frames"]
    c2 = _cpu_seconds(broker.proc.pid)
    return (f2 - f1) / (w2 - w1), (f2 - f1) / max(c2 - c1, 1e-9)


def broker_vs_raw(rounds: int = 3, payload: int = 200, warm_s: float = 0.3, measure_s: float = 1.0) -> dict:
    """Best of ``rounds`` back-to-back pairs (the least disturbed samples on a shared machine)."""
    raw_rates, broker_rates, raw_cpu, broker_cpu = [], [], [], []
    per_round = 400_000
    for _ in range(rounds):
        broker = Broker(bandwidth_kbps=10_000_000, time_scale=10.0, queue_kb=100_000)
        try:
            broker.run(1e9)  # a clock that runs for the whole measurement
            frames = broker.frames(per_round, b"r" * payload)
            wall, cpu = measure_raw_relay(frames, warm_s, measure_s)
            raw_rates.append(wall)
            raw_cpu.append(cpu)
            wall, cpu = measure_broker_forwarding(frames, broker, warm_s, measure_s)
            broker_rates.append(wall)
            broker_cpu.append(cpu)
        finally:
            broker.close()
    raw, brk = max(raw_rates), max(broker_rates)
    return {
        "broker_fps": round(brk),
        "raw_fps": round(raw),
        "broker_vs_raw": round(brk / raw, 3),
        "broker_vs_raw_cpu": round(max(broker_cpu) / max(raw_cpu), 3),
        "broker_fps_per_cpu_s": round(max(broker_cpu)),
        "raw_fps_per_cpu_s": round(max(raw_cpu)),
        "raw_fps_rounds": [round(r) for r in raw_rates],
        "broker_fps_rounds": [round(r) for r in broker_rates],
        "frame_bytes": len(frames[0]),
    }


# -- bandwidth --------------------------------------------------------------------------------
def broker_goodput(kbps: float, window_s: float, time_scale: float = 10.0) -> dict:
    broker = Broker(bandwidth_kbps=kbps, time_scale=time_scale)
    arrivals: list[tuple[float, int]] = []
    stop = threading.Event()
    rx = broker.socks["b"]
    rx.settimeout(0.2)

    def receive():
        while not stop.is_set():
            try:
                data = rx.recv(2048)
            except TimeoutError:
                continue
            except OSError:
                return
            arrivals.append((time.monotonic(), len(data) - lockstep.DELIVER_HEADER))  # the frame itself

    th = threading.Thread(target=receive, daemon=True)
    th.start()
    try:
        payload = b"g" * MAX_PAYLOAD
        frame_bytes = len(broker.frames(1, payload)[0])
        src = broker.socks["a"]
        for d in broker.frames(200, payload):  # fill the queue while the clock is frozen
            src.sendto(d, broker.addr)
        time.sleep(0.1)
        t1 = broker.run(window_s)
        wall_rate = kbps * 1000 / 8 * time_scale / frame_bytes  # frames per wall second
        deadline = time.monotonic() + window_s / time_scale + WAIT_S
        last_check = 0.0
        while True:  # keep the queue full: offer about twice the rate, in small bursts
            for d in broker.frames(max(1, int(wall_rate * 0.02)), payload):
                src.sendto(d, broker.addr)
            time.sleep(0.01)
            now = time.monotonic()
            if now - last_check > 0.1:
                last_check = now
                st = broker.stats()
                if st["t"] >= t1:
                    break
                if now > deadline:
                    raise RuntimeError("broker clock did not reach the end of the window")
        time.sleep(0.3)
        stop.set()
        th.join(2)
        got = st["radios"]["b"]["delivered_bytes"]
        rate = got * 8 / 1000 / window_s
        wall = None
        if len(arrivals) > 2:
            (ta, _), (tb, _) = arrivals[0], arrivals[-1]
            body = sum(n for _, n in arrivals[1:])
            wall = body * 8 / 1000 / ((tb - ta) * time_scale)
        return {
            "kbps": kbps,
            "goodput_kbps": round(rate, 3),
            "error_pct": round(abs(rate - kbps) / kbps * 100, 3),
            "wall_goodput_kbps": None if wall is None else round(wall, 3),
            "wall_error_pct": None if wall is None else round(abs(wall - kbps) / kbps * 100, 3),
            "queue_drops": st["radios"]["a"]["dropped"]["queue"],
        }
    finally:
        stop.set()
        broker.close()


# -- tc tbf on a veth pair between two namespaces made here -------------------------------------
TC_SENDER = r"""
import socket, sys, time
rate, seconds, payload = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
data = b"t" * payload
pps = rate * 1000 / 8 / (payload + 42) * 1.5   # offer 1.5 times the shaped rate
end, sent, t0 = time.monotonic() + seconds, 0, time.monotonic()
while time.monotonic() < end:
    due = int((time.monotonic() - t0) * pps) + 4
    while sent < due:
        try:
            s.sendto(data, (sys.argv[4], 5001))
        except OSError:
            pass
        sent += 1
    time.sleep(0.002)
"""

TC_RECEIVER = r"""
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind((sys.argv[1], 5001))
s.settimeout(float(sys.argv[2]))
print("ready", flush=True)
times = []
try:
    while True:
        n = len(s.recv(4096))
        times.append((time.monotonic(), n))
except (TimeoutError, socket.timeout):
    pass
if len(times) < 3:
    print("nan")
else:
    l2 = sum(n + 42 for _, n in times[1:])
    print(l2 * 8 / 1000 / (times[-1][0] - times[0][0]))
"""


def _run(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=30)


def tc_available() -> bool:
    return os.geteuid() == 0 and shutil.which("tc") is not None and shutil.which("ip") is not None


def measure_tc_tbf(rates=RATES_KBPS, seconds: float = 4.0) -> dict:
    tag = f"{os.getpid() & 0xFFFFF:05x}"
    ns_a, ns_b = f"tb-bench-{tag}-a", f"tb-bench-{tag}-b"
    veth_a, veth_b = f"tbb{tag}a", f"tbb{tag}b"  # <= 15 characters
    addr_a, addr_b = "10.254.77.1", "10.254.77.2"  # exist only inside the two namespaces
    created: list[str] = []
    results = []
    try:
        for ns in (ns_a, ns_b):
            _run("ip", "netns", "add", ns)
            created.append(ns)
        _run("ip", "link", "add", veth_a, "netns", ns_a, "type", "veth", "peer", "name", veth_b, "netns", ns_b)
        for ns, dev, addr in ((ns_a, veth_a, addr_a), (ns_b, veth_b, addr_b)):
            _run("ip", "-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            _run("ip", "-n", ns, "link", "set", dev, "up")
            _run("ip", "-n", ns, "link", "set", "lo", "up")
        for kbps in rates:
            # burst: one MTU-sized packet (the smallest tbf accepts here); latency bounds the queue
            _run("tc", "-n", ns_a, "qdisc", "replace", "dev", veth_a, "root", "tbf",
                 "rate", f"{kbps}kbit", "burst", "1600", "latency", "100ms")  # fmt: skip
            rx = subprocess.Popen(["ip", "netns", "exec", ns_b, sys.executable, "-c", TC_RECEIVER, addr_b, "1.0"],
                                  stdout=subprocess.PIPE, text=True)  # fmt: skip
            try:
                rx.stdout.readline()
                subprocess.run(["ip", "netns", "exec", ns_a, sys.executable, "-c", TC_SENDER, str(kbps), str(seconds),
                                str(MAX_PAYLOAD), addr_b], check=True, timeout=seconds + WAIT_S)  # fmt: skip
                out, _ = rx.communicate(timeout=WAIT_S)
            finally:
                if rx.poll() is None:
                    rx.kill()
                    rx.wait(5)
            rate = float(out.strip())
            results.append({"kbps": kbps, "goodput_kbps": round(rate, 3), "error_pct": round(abs(rate - kbps) / kbps * 100, 3)})
    finally:
        for ns in reversed(created):  # deleting a namespace deletes the veth end in it, and its peer
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)
    return {"tc_tbf_error_pct": max(r["error_pct"] for r in results), "tc_tbf": results}


# -- nodes_100 ----------------------------------------------------------------------------------
def measure_nodes_100(isolation: str = "process") -> dict | None:
    """Start-up, routing convergence and memory per node for 100 radios in lockstep, at the
    scenario format's default routing timers (:func:`bench_clock.measure_radios`)."""
    try:
        import psutil  # noqa: F401
        from bench_clock import measure_radios
    except ImportError:
        return None
    return measure_radios(100, isolation)


# -- main -------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--window", type=float, default=30.0, help="emulated seconds per bandwidth measurement")
    p.add_argument("--no-tc", action="store_true", help="skip the tc tbf comparison")
    p.add_argument("--no-nodes", action="store_true", help="skip the 100-node measurement")
    p.add_argument("--nodes-only", action="store_true", help="only the 100-node measurement")
    p.add_argument("--nodes-isolation", choices=("process", "netns"), default="process")
    p.add_argument("--nodes-starts", type=int, default=3, help="start-ups measured, median (default 3)")
    args = p.parse_args(argv)

    if args.nodes_only:
        nodes = measure_nodes_100(args.nodes_isolation)  # fmt: skip
        if args.json:
            print(json.dumps({"nodes_100": nodes}))
        else:
            _print_nodes(nodes)
        return 0
    out: dict = {}
    fw = broker_vs_raw()
    out["broker_vs_raw"] = fw.pop("broker_vs_raw")
    out["forwarding"] = fw
    bw = [broker_goodput(k, args.window) for k in RATES_KBPS]
    out["bandwidth_error_pct"] = max(r["error_pct"] for r in bw)
    walls = [r["wall_error_pct"] for r in bw if r["wall_error_pct"] is not None]
    out["bandwidth_wall_error_pct"] = max(walls) if walls else None
    out["bandwidth"] = bw
    if not args.no_tc and tc_available():
        try:
            out.update(measure_tc_tbf())
        except (subprocess.SubprocessError, OSError, ValueError) as err:
            out["tc_tbf_error"] = f"{err.__class__.__name__}: {err}"
    if not args.no_nodes:
        try:
            nodes = measure_nodes_100(args.nodes_isolation)  # fmt: skip
        except Exception as err:  # another part's failure must not hide the broker's figures
            nodes = None
            out["nodes_100_unavailable"] = f"{err.__class__.__name__}: {err}"
        if nodes is not None:
            out["nodes_100"] = nodes

    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{'figure':34} {'value':>12}  goal")
    print(f"{'broker_vs_raw':34} {out['broker_vs_raw']:>12}  >= 0.5")
    print(f"{'  broker frames/s':34} {fw['broker_fps']:>12}")
    print(f"{'  raw relay frames/s':34} {fw['raw_fps']:>12}   ({fw['frame_bytes']}-byte frames, best of {len(fw['raw_fps_rounds'])})")
    print(f"{'broker_vs_raw_cpu':34} {fw['broker_vs_raw_cpu']:>12}   (frames per CPU second of each forwarder)")
    print(f"{'bandwidth_error_pct':34} {out['bandwidth_error_pct']:>12}  <= 3")
    print(f"{'bandwidth_wall_error_pct':34} {str(out['bandwidth_wall_error_pct']):>12}")
    for r in bw:
        print(f"{'  broker ' + str(r['kbps']) + ' kbit/s':34} {r['goodput_kbps']:>12}  (wall {r['wall_goodput_kbps']})")
    if "tc_tbf_error_pct" in out:
        print(f"{'tc_tbf_error_pct':34} {out['tc_tbf_error_pct']:>12}")
        for r in out["tc_tbf"]:
            print(f"{'  tc tbf ' + str(r['kbps']) + ' kbit/s':34} {r['goodput_kbps']:>12}")
    elif "tc_tbf_error" in out:
        print(f"{'tc_tbf':34} {'failed':>12}  {out['tc_tbf_error']}")
    if "nodes_100" in out:
        _print_nodes(out["nodes_100"])
    else:
        print(f"{'nodes_100':34} {'n/a':>12}  {out.get('nodes_100_unavailable', '')}")
    return 0


def _print_nodes(nd: dict | None) -> None:
    if nd is None:
        print(f"{'nodes_100':34} {'n/a':>12}")
        return
    print(f"{'nodes_100 start_s':34} {nd['start_s']:>12}  <= 5  ({nd['radios']} radios, {nd['isolation']})")
    print(f"{'nodes_100 convergence (emulated s)':34} {str(nd['convergence_emulated_s']):>12}   (lockstep, default "
          f"routing timers; {nd['wall_per_emulated_s']} wall s per emulated s)")  # fmt: skip
    m = nd["memory"]
    print(f"{'nodes_100 RSS per node MB mean/max':34} {m['rss_mb_mean']:>6}/{m['rss_mb_max']:<5}  <= 40")
    print(f"{'nodes_100 USS per node MB mean/max':34} {m['uss_mb_mean']:>6}/{m['uss_mb_max']:<5}  (own pages only)")
    print(f"{'nodes_100 PSS per node MB mean/max':34} {m['pss_mb_mean']:>6}/{m['pss_mb_max']:<5}  (shared pages split)")
    for role, rm in nd["memory_by_role"].items():
        print(f"{'  ' + role + ' (' + str(rm['nodes']) + ') RSS mean/max MB':34} {rm['rss_mb_mean']:>6}/{rm['rss_mb_max']}")


if __name__ == "__main__":
    sys.exit(main())
