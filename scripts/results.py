#!/usr/bin/env python3
"""Measure, and write what was measured to docs/results.md.

    python scripts/results.py [--only SECTION ...] [--list] [--out FILE]

Each section of docs/results.md is the verbatim output of one script under scripts/, run
here, with the command that reproduces it, the date and the machine. ``--only`` re-measures
some sections and keeps the others as they were. The file is written atomically, once all
asked sections have run; a script that fails leaves its exit status and the tail of its
error output in its section, never an old figure presented as new.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from testbed.files import write_bytes


@dataclass(frozen=True)
class Section:
    title: str
    argv: tuple[str, ...]
    about: str
    timeout_s: float = 1800.0


SECTIONS: dict[str, Section] = {
    "experiments": Section(
        "The paper's four experiments",
        ("scripts/experiments.py", "--workers", "1"),
        "Four experiments x two strategies in the emulator, headless (`testbed batch` underneath). "
        "Executed values are what home received; `planned` is the mission planner's prediction. "
        "Lockstep runs are deterministic: these numbers depend on the scenarios and the code, not on the machine.",
    ),
    "virtual-time": Section(
        "Virtual time: identical under load, batch time, scale, goodput",
        ("scripts/bench_clock.py",),
        "The same missions idle and beside CPU burners (events and results compared), the four "
        "experiments' batch wall time, start-up, convergence, wall seconds per emulated second and "
        "memory per node at 25/100/250 radios, and one picture's goodput against the simulated protocol.",
        3600.0,
    ),
    "plans-hold": Section(
        "Fault-free plans hold on generated scenarios",
        ("scripts/plans_hold.py", "--per-class", "20"),
        "100 random fault-free scenarios from `testbed generate` in five size classes (UAVs launched anywhere, "
        "4 and 8 moves, blocked cells, unusual names), aware, with agents: executed against planned.",
        3600.0,
    ),
    "bandwidth": Section(
        "Planned against executed on slow and fast radios",
        ("scripts/bandwidth_sweep.py", "--fault-free", "--all"),
        "Every shipped scenario, the paper's four experiments and the middleware's two (events dropped), at 32, "
        "64, 128, 512 and 2048 kbit/s, in the emulator "
        "with agents, planned by the capacity network model (the default) and by the paper's instant one: "
        "planned and executed mission length / total staleness, and whether execution stayed within 1 step "
        "and 2 staleness of the plan (docs/capacity.md).",
        7200.0,
    ),
    "planner": Section(
        "The mission planner",
        ("scripts/bench_planner.py", "--time-limit", "10", "--quick"),
        "Seconds to a proven optimum on the paper's scenarios, beside a deliberately naive encoding, "
        "and a scaling table (one thread, deterministic).",
    ),
    "planner-scale": Section(
        "The mission planner at scale",
        ("scripts/bench_planner.py", "--scale"),
        "Generated scenarios (2-8 UAVs, 3-16 targets, 49-225 waypoints, relays, 5 % blocked cells), a wall-clock "
        "budget of 10 s each: the default planner (auto) beside the reference search alone (exact) in the same "
        "run; found, proven, the proven lower bound, gap_pct on mission length, seconds over the budget, whether "
        "the plan is valid. Wall-clock budgets: these figures depend on the machine and its load (printed).",
        1800.0,
    ),
    "agent": Section(
        "The agent's control loop",
        ("scripts/bench_agent.py",),
        "Every reasoning call of a simulated mission with injected faults: wall and CPU milliseconds per call.",
    ),
    "transfer": Section(
        "Picture transfer",
        ("scripts/bench_transfer.py", "--emulator", "--emulator-repeat", "3"),
        "Goodput of one picture over one hop, the protocol alone (simulated link) and through the emulator.",
    ),
    "broker": Section(
        "The air",
        ("scripts/bench_broker.py", "--no-nodes"),
        "Frames per second through the realtime broker beside a bare UDP relay in the same run, "
        "and the rate limiter's goodput error beside `tc tbf`.",
    ),
    "middleware": Section(
        "The mission-aware middleware",
        ("scripts/middleware_experiment.py", "--priority-only"),
        "A mission picture across a saturated 5-hop relay chain: plan-unaware FIFO, class priority alone, "
        "and the plan's window.",
    ),
    "replanning": Section(
        "Replanning modes side by side",
        ("scripts/replanning_evidence.py", "--emulator"),
        "The experiments, the fault scenarios of the tests and the held-out scenarios of "
        "`topologies/heldout/`, each under `--replanning isolated|share|joint`, in the emulator: "
        "length, staleness and wrong diagnoses (explanations naming a fault the scenario did not inject).",
        7200.0,
    ),
    "sweep": Section(
        "The paper's claim on 200 generated scenarios",
        ("scripts/sweep.py", "--per-class", "40", "--workers", "2", "--out", "{tmp}/sweep", "--docs", "docs"),
        "Five size classes of generated scenarios, aware against unaware, paired gains with 95 % "
        "bootstrap intervals and exact sign tests (`testbed/report/statistics.py`).",
        4 * 3600.0,
    ),
    "attack": Section(
        "A hostile node",
        ("scripts/attack.py",),
        "A real mission in which one relay's process runs attacker code with its own keys, uid and namespaces: "
        "forged plans, home status, TCs and transfers, replays, impersonated frames, namespace escapes, signals, "
        "key reads and a flood. Accepted: an attempt no receiver's or broker's counter refused.",
    ),
    "origin": Section(
        "What origin authentication costs",
        ("scripts/bench_origin.py", "--old-rev", "09ad54c", "--repeat", "1", "--emulated-s", "10"),
        "Bytes per sealed message, a seal's and a verification's time, and at 100 radios the frames, bytes per "
        "frame, CPU per frame and memory per node, beside the code before the seals (main at 09ad54c) in one run.",
        3600.0,
    ),
}
_BEGIN = "<!-- section: {} -->"
_END = "<!-- end: {} -->"


def _machine() -> str:
    cpus = os.cpu_count()
    mem_gb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    root = "root" if os.geteuid() == 0 else "not root"
    return f"{cpus} cores, {mem_gb:.0f} GB, Python {platform.python_version()}, {platform.system()} {platform.release()}, {root}"


def measure(name: str, section: Section) -> str:
    """Run one section's script and return its markdown."""
    command = " ".join(("python", *(a.replace("{tmp}/", "") for a in section.argv)))
    print(f"results: {name}: {command}", file=sys.stderr, flush=True)
    load = os.getloadavg()[0]
    started = time.monotonic()
    scratch = tempfile.mkdtemp(prefix="tb-results-")  # for scripts that want an output directory
    argv = [a.replace("{tmp}", scratch) for a in section.argv]
    try:
        done = subprocess.run([sys.executable, *argv], cwd=REPO, capture_output=True, text=True,
                              timeout=section.timeout_s)
        output, status, errors = done.stdout.rstrip(), done.returncode, done.stderr
    except subprocess.TimeoutExpired as err:
        output = (err.stdout or b"").decode(errors="replace") if isinstance(err.stdout, bytes) else (err.stdout or "")
        status, errors = None, f"timed out after {section.timeout_s:.0f} s"
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    took = time.monotonic() - started
    lines = [_BEGIN.format(name), f"## {section.title}", "", section.about, "",
             f"`{command}` — measured {time.strftime('%Y-%m-%d')} on {_machine()}, load average {load:.1f} "
             f"at the start, took {took:.0f} s"
             + ("" if status == 0 else f", **exit status {status}**"), ""]
    if output:
        lines += [output if _is_markdown(output) else f"```\n{output}\n```", ""]
    if status != 0 and (status != 1 or not output or "Traceback" in errors):  # 1 with output: the script's verdict
        tail = "\n".join(errors.strip().splitlines()[-15:])
        lines += ["Error output (last lines):", "", f"```\n{tail}\n```", ""]
    lines.append(_END.format(name))
    return "\n".join(lines)


def _is_markdown(text: str) -> bool:
    return text.lstrip().startswith("|")


def _existing(path: Path) -> dict[str, str]:
    if not path.is_file():
        return {}
    text = path.read_text()
    pattern = re.compile(r"<!-- section: ([\w-]+) -->.*?<!-- end: \1 -->", re.S)
    return {m[1]: m[0] for m in pattern.finditer(text)}


def render(sections: dict[str, str]) -> str:
    head = ["# Measured results", "",
            "Written by `python scripts/results.py` (sections re-measured with `--only NAME`); every figure",
            "below is the output of the command above it. Timings depend on the machine and its load; ratios",
            "in one section were measured side by side in one run. Lockstep mission results do not.", ""]
    body = [sections[name] for name in SECTIONS if name in sections]
    return "\n".join(head) + "\n" + "\n\n".join(body) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", metavar="SECTION", help="sections to re-measure (default: all)")
    ap.add_argument("--list", action="store_true", help="list the sections and their commands")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "results.md")
    args = ap.parse_args(argv)
    if args.list:
        for name, s in SECTIONS.items():
            print(f"{name:14} python {' '.join(s.argv)}")
        return 0
    wanted = args.only or list(SECTIONS)
    unknown = [n for n in wanted if n not in SECTIONS]
    if unknown:
        print(f"results: unknown section {unknown[0]!r} (known: {', '.join(SECTIONS)})", file=sys.stderr)
        return 2
    sections = _existing(args.out)
    for name in wanted:
        sections[name] = measure(name, SECTIONS[name])
    write_bytes(args.out, render(sections).encode())
    print(f"results: wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
