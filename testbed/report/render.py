"""Drawings of a run, like the paper's instance figures: the scenario at a step.

    load_run(run_dir) -> Run            read and check topology.yaml, results.json, nodes/*.jsonl
    scene(run, step) -> Scene           what holds at that step, as a list of plain elements
    render_step / render_strip / render_gif   draw scenes as PNG (one step, all steps) or GIF

A scene is computed only from the run directory: positions from ``results.json`` tracks
(falling back to the UAVs' ``position`` events, then to their starts), radio states from the
``fault`` events of ``nodes/@clock.jsonl`` up to the step, links with the link model over those
positions and states, pictures held from ``picture_taken`` / ``picture_stored`` /
``picture_received`` events up to the step (and the per-target figures of results.json).

Elements (dicts, ``kind`` first): ``lattice`` (points), ``blocked`` (points), ``home``,
``relay`` and ``uav`` (name, pos, up; UAVs also state ok|aborted|diverted), ``link`` (a, b),
``track`` (name, points so far), ``target`` (name, pos, taken, received) and ``holding``
(node, targets). The drawing is made from these elements and nothing else, so tests can
assert on a scene as well as on the pixels.

Every problem with the run directory is an :class:`InputError` (or a TopologyError for its
topology.yaml) of one line that names the file, and the line for JSON files.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from testbed import constants, files
from testbed.emu import eventlog
from testbed.errors import InputError
from testbed.model import topology
from testbed.model.links import LinkParams, link_graph

PICTURE_EVENTS = ("picture_taken", "picture_stored", "picture_received")
UAV_COLOURS = ("#1f77b4", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f")


@dataclass
class Run:
    path: Path
    topo: topology.Topology
    results: dict[str, Any]
    events: dict[str, list[dict[str, Any]]]  # node (or the step clock, "@clock") -> its events, in log order

    @property
    def steps_run(self) -> int:
        return int(self.results["steps_run"])


@dataclass
class Scene:
    step: int
    elements: list[dict[str, Any]] = field(default_factory=list)

    def of(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.elements if e["kind"] == kind]

    def get(self, kind: str, name: str) -> dict[str, Any]:
        for e in self.elements:
            if e["kind"] == kind and e.get("name") == name:
                return e
        raise KeyError(f"no {kind} {name!r} in the scene of step {self.step}")


# -- reading a run directory -------------------------------------------------------------------
def load_run(path: str | Path) -> Run:
    """Read a run directory; InputError (one line, naming the file) for anything wrong."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such run directory")
    if not path.is_dir():
        raise InputError(f"{path}: not a directory (expected a run directory)")
    for name in ("topology.yaml", "results.json"):
        if not (path / name).is_file():
            raise InputError(f"{path}: not a run directory (no {name})")
    topo = topology.load(path / "topology.yaml")
    results = _read_results(path / "results.json", topo)
    events: dict[str, list[dict[str, Any]]] = {}
    for node in (constants.STEPPER, *topo.radios):
        file = path / "nodes" / f"{node}.jsonl"
        if file.is_file():
            events[node] = _read_log(file, node, topo)
    return Run(path, topo, results, events)


def _read_results(file: Path, topo: topology.Topology) -> dict[str, Any]:
    try:
        text = file.read_bytes().decode("utf-8")
    except OSError as err:
        raise InputError(f"{file}: cannot read it ({err.strerror})") from None
    except UnicodeDecodeError as err:
        raise InputError(f"{file}: not UTF-8 text (byte 0x{err.object[err.start]:02x} at offset {err.start}): not testbed results") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(f"{file}:{err.lineno}: not valid JSON ({err.msg}): truncated or corrupt results") from None
    if not isinstance(data, dict):
        raise InputError(f"{file}: not testbed results (a JSON {type(data).__name__}, expected an object)")
    for key in ("scenario", "steps_run", "tracks"):
        if key not in data:
            raise InputError(f"{file}: not testbed results (no {key!r})")
    if data["scenario"] != topo.name:
        raise InputError(f"{file}: scenario {data['scenario']!r} is not the scenario of topology.yaml ({topo.name!r})")
    steps = data["steps_run"]
    if not _is_int(steps) or steps < 0:
        raise InputError(f"{file}: steps_run: got {steps!r}, expected a whole number >= 0")
    tracks = data["tracks"]
    if not isinstance(tracks, dict):
        raise InputError(f"{file}: tracks: expected an object {{uav: [[x, y], ...]}}")
    for uav, points in tracks.items():
        if uav not in topo.uav_names:
            raise InputError(f"{file}: tracks.{uav}: not a UAV of scenario {topo.name}")
        if not isinstance(points, list) or not all(_is_pos(p) for p in points):
            raise InputError(f"{file}: tracks.{uav}: expected a list of [x, y] integer points")
        if len(points) != steps:
            raise InputError(f"{file}: tracks.{uav}: {len(points)} points for steps_run={steps}")
    targets = data.get("targets") or {}
    if not isinstance(targets, dict):
        raise InputError(f"{file}: targets: expected an object")
    for name, row in targets.items():
        if not isinstance(row, dict):
            raise InputError(f"{file}: targets.{name}: expected an object")
        for key in ("taken_step", "received_step"):
            if row.get(key) is not None and not _is_int(row[key]):
                raise InputError(f"{file}: targets.{name}.{key}: got {row[key]!r}, expected a step or null")
    data["targets"] = targets
    return data


def _read_log(file: Path, node: str, topo: topology.Topology) -> list[dict[str, Any]]:
    try:
        raw = file.read_bytes()
    except OSError as err:
        raise InputError(f"{file}: cannot read it ({err.strerror})") from None
    lines = [n for n, text in enumerate(raw.split(b"\n"), 1) if text.strip()]  # eventlog.read yields one per line
    out: list[dict[str, Any]] = []
    try:
        for i, rec in enumerate(eventlog.read(file)):
            problem = _check_event(rec, topo)
            if problem:
                raise InputError(f"{file}:{lines[i]}: {problem}")
            out.append(rec)
    except ValueError as err:  # eventlog names the file and the line
        raise InputError(f"{err}") from None
    except OSError as err:
        raise InputError(f"{file}: cannot read it ({err.strerror})") from None
    return out


def _check_event(rec: dict[str, Any], topo: topology.Topology) -> str | None:
    if not _is_int(rec["step"]) or rec["step"] < 0:
        return f"step: got {rec['step']!r}, expected a whole number >= 0"
    event = rec["event"]
    if event == "fault":
        if rec.get("kind") not in ("fail", "recover", "abort", "divert", "restart"):
            return f"fault: kind {rec.get('kind')!r}, expected fail, recover, abort, divert or restart"
        radio = _fault_radio(rec)
        if radio not in topo.radios:
            return f"fault: radio {radio!r} is not a radio of scenario {topo.name}"
    elif event in PICTURE_EVENTS:
        if not isinstance(rec.get("target"), str):
            return f"{event}: target {rec.get('target')!r}, expected a target name"
        if event == "picture_received" and rec.get("received_step") is not None and not _is_int(rec["received_step"]):
            return f"{event}: received_step {rec['received_step']!r}, expected a step"
    elif event == "position":
        if not _is_pos(rec.get("pos")):
            return f"position: pos {rec.get('pos')!r}, expected [x, y] integers"
    return None


def _fault_radio(rec: dict[str, Any]) -> Any:
    """The radio a fault record is about: the step clock's names it in ``radio`` (in runs
    recorded before that field, in ``node``); a node's own record is about the node."""
    return rec.get("radio", rec.get("node"))


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_pos(p: object) -> bool:
    return isinstance(p, list) and len(p) == 2 and all(_is_int(c) for c in p)


def check_step(run: Run, step: int) -> None:
    last = run.steps_run - 1
    if last < 0:
        raise InputError(f"{run.path}: the run recorded no step (steps_run=0): nothing to draw")
    if not 0 <= step <= last:
        raise InputError(f"--step {step}: beyond this run, whose steps are 0..{last}")


# -- what holds at a step ----------------------------------------------------------------------------
def scene(run: Run, step: int) -> Scene:
    """The elements of the drawing at ``step`` (0 <= step <= steps_run - 1)."""
    check_step(run, step)
    topo = run.topo
    sc = Scene(step)
    m = topo.map
    blocked = sorted(tuple(p) for p in m.blocked)
    lattice = [(x, y) for x in range(0, m.width + 1, m.spacing) for y in range(0, m.height + 1, m.spacing)
               if (x, y) not in set(blocked)]
    sc.elements.append({"kind": "lattice", "points": lattice})
    sc.elements.append({"kind": "blocked", "points": blocked})

    up = {name: True for name in topo.radios}
    uav_state = {u: "ok" for u in topo.uav_names}
    for rec in run.events.get(constants.STEPPER, []):
        if rec["event"] != "fault" or rec["step"] > step:
            continue
        kind, node = rec["kind"], _fault_radio(rec)
        if kind in ("fail", "recover"):
            up[node] = kind == "recover"
        elif node in uav_state:
            uav_state[node] = "aborted" if kind == "abort" else "diverted"

    positions = _positions(run, step)
    graph = link_graph(positions, up, LinkParams.from_spec(topo.radio))
    holders = _holders(run, step)

    sc.elements.append({"kind": "home", "name": topo.home.name, "pos": list(topo.home.pos), "up": up[topo.home.name]})
    for r in topo.relays:
        sc.elements.append({"kind": "relay", "name": r.name, "pos": list(r.pos), "up": up[r.name]})
    for a, b in sorted(tuple(sorted(e)) for e in graph.edges):
        sc.elements.append({"kind": "link", "a": a, "b": b, "pos": [list(positions[a]), list(positions[b])]})
    tracks = run.results["tracks"]
    for u in topo.uav_names:
        points = [list(p) for p in tracks.get(u, [])[: step + 1]] or [list(positions[u])]
        sc.elements.append({"kind": "track", "name": u, "points": points})
    for u in topo.uav_names:
        sc.elements.append({"kind": "uav", "name": u, "pos": list(positions[u]), "up": up[u], "state": uav_state[u]})
    home = topo.home.name
    for t in topo.targets:
        held = holders.get(t.name, set())
        sc.elements.append({"kind": "target", "name": t.name, "pos": list(t.pos), "taken": bool(held),
                            "received": home in held})
    by_node: dict[str, list[str]] = {}
    for target, nodes in holders.items():
        for n in nodes:
            by_node.setdefault(n, []).append(target)
    for n in topo.radios:
        if n in by_node:
            sc.elements.append({"kind": "holding", "node": n, "targets": sorted(by_node[n])})
    return sc


def _positions(run: Run, step: int) -> dict[str, tuple[int, int]]:
    topo = run.topo
    positions: dict[str, tuple[int, int]] = {n: tuple(p) for n, p in topo.fixed_positions.items()}  # type: ignore[misc]
    tracks = run.results["tracks"]
    for u in topo.uav_names:
        track = tracks.get(u) or []
        if step < len(track):
            positions[u] = tuple(track[step])  # type: ignore[assignment]
            continue
        pos = tuple(topo.uav_starts[u])
        for rec in run.events.get(u, []):
            if rec["event"] == "position" and rec["step"] <= step:
                pos = tuple(rec["pos"])
        positions[u] = pos  # type: ignore[assignment]
    return positions


def _holders(run: Run, step: int) -> dict[str, set[str]]:
    """target -> the radio nodes that hold its picture at the end of ``step``."""
    topo = run.topo
    targets = set(topo.target_positions)
    holders: dict[str, set[str]] = {}
    for node, records in run.events.items():
        if node == constants.STEPPER:
            continue
        for rec in records:
            if rec["event"] not in PICTURE_EVENTS or rec["target"] not in targets:
                continue
            when = rec["step"]
            if rec["event"] == "picture_received" and rec.get("received_step") is not None:
                when = rec["received_step"]
            if when <= step:
                holders.setdefault(rec["target"], set()).add(node)
    for name, row in run.results.get("targets", {}).items():
        if name not in targets:
            continue
        if row.get("taken_step") is not None and row["taken_step"] <= step and row.get("taken_by") in topo.radios:
            holders.setdefault(name, set()).add(row["taken_by"])
        if row.get("received_step") is not None and row["received_step"] <= step:
            holders.setdefault(name, set()).add(topo.home.name)
    return holders


# -- drawing ---------------------------------------------------------------------------------------------
def _draw(ax: Any, sc: Scene, run: Run, compact: bool) -> None:
    topo = run.topo
    m = topo.map
    fs = 6 if compact else 9
    colour = {u: UAV_COLOURS[i % len(UAV_COLOURS)] for i, u in enumerate(topo.uav_names)}
    pos_of: dict[str, list[int]] = {}
    above: dict[tuple[int, int], int] = {}  # labels already above a point: a UAV over a relay stacks, not overlaps
    for e in sc.elements:
        kind = e["kind"]
        if kind == "lattice" and e["points"]:
            xs, ys = zip(*e["points"])
            ax.scatter(xs, ys, s=2 if compact else 5, c="#c8c8c8", zorder=1, linewidths=0)
        elif kind == "blocked" and e["points"]:
            xs, ys = zip(*e["points"])
            ax.scatter(xs, ys, s=25 if compact else 70, c="black", marker="s", zorder=2)
        elif kind == "link":
            (x1, y1), (x2, y2) = e["pos"]
            ax.plot([x1, x2], [y1, y2], color="#2ca02c", lw=0.8 if compact else 1.4, alpha=0.8, zorder=3)
        elif kind == "track":
            pts = e["points"]
            if len(pts) > 1:
                xs, ys = zip(*pts)
                ax.plot(xs, ys, color=colour[e["name"]], lw=1 if compact else 2, ls="--", alpha=0.7, zorder=4)
        elif kind == "target":
            face = "#2ca02c" if e["received"] else ("#ffd92f" if e["taken"] else "white")
            ax.scatter([e["pos"][0]], [e["pos"][1]], s=60 if compact else 220, marker="*", c=face,
                       edgecolors="#d62728", linewidths=0.8, zorder=5)
            _label(ax, e["pos"], e["name"] + (" \u2713" if e["received"] else ""), fs, dy=-1, colour="#d62728")
        elif kind in ("home", "relay"):
            marker, size, face = ("s", 90 if compact else 260, "#1f3b73") if kind == "home" else ("^", 45 if compact else 150, "#555555")
            if not e["up"]:
                face = "#f2b8b8"
            ax.scatter([e["pos"][0]], [e["pos"][1]], s=size, marker=marker, c=face, edgecolors="black", linewidths=0.6, zorder=6)
            if not e["up"]:  # failed: a red cross over the radio
                ax.scatter([e["pos"][0]], [e["pos"][1]], s=size * 1.3, marker="x", c="red", linewidths=2, zorder=7)
            _label(ax, e["pos"], e["name"], fs, dy=1 + _stack(above, e["pos"]))
            pos_of[e["name"]] = e["pos"]
        elif kind == "uav":
            ax.scatter([e["pos"][0]], [e["pos"][1]], s=50 if compact else 170, marker="o", c=colour[e["name"]],
                       edgecolors="black", linewidths=0.8, zorder=8)
            if not e["up"] or e["state"] != "ok":
                ax.scatter([e["pos"][0]], [e["pos"][1]], s=70 if compact else 240, marker="x", c="red", linewidths=1.5, zorder=9)
            label = e["name"] if e["state"] == "ok" else f"{e['name']} ({e['state']})"
            _label(ax, e["pos"], label, fs, dy=1 + _stack(above, e["pos"]), colour=colour[e["name"]])
            pos_of[e["name"]] = e["pos"]
        elif kind == "holding":
            p = pos_of.get(e["node"])
            if p is not None:
                ax.annotate("[" + " ".join(e["targets"]) + "]", (p[0], p[1]), xytext=(0, -(fs + 6)), textcoords="offset points",
                            ha="center", va="top", fontsize=fs - 1, color="#006d2c", zorder=10)
    pad = max(m.spacing, 1) * 0.8
    ax.set_xlim(-pad, m.width + pad)
    ax.set_ylim(-pad, m.height + pad)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=fs - 1)
    home_got = sum(1 for e in sc.of("target") if e["received"])
    total = len(sc.of("target"))
    if compact:
        ax.set_title(f"step {sc.step}  ({home_got}/{total} home)", fontsize=fs + 1)
        ax.set_xticks([])
        ax.set_yticks([])
    else:
        strategy = run.results.get("strategy", "?")
        ax.set_title(f"{topo.name} ({strategy}) step {sc.step}: {home_got}/{total} pictures home", fontsize=11)


def _stack(above: dict[tuple[int, int], int], pos: list[int]) -> int:
    """How many labels are above ``pos`` already (then one more)."""
    key = (int(pos[0]), int(pos[1]))
    n = above.get(key, 0)
    above[key] = n + 1
    return n


def _label(ax: Any, pos: list[int], text: str, fs: int, dy: int, colour: str = "black") -> None:
    ax.annotate(text, (pos[0], pos[1]), xytext=(0, dy * (fs + 2)), textcoords="offset points", ha="center",
                va="bottom" if dy > 0 else "top", fontsize=fs, color=colour, zorder=10)


def _legend(fig: Figure, fs: int) -> None:
    h = [
        Line2D([], [], ls="", marker="s", color="#1f3b73", label="home", markersize=8),
        Line2D([], [], ls="", marker="^", color="#555555", label="relay", markersize=8),
        Line2D([], [], ls="", marker="x", color="red", mew=2, label="failed", markersize=8),
        Line2D([], [], ls="", marker="o", color=UAV_COLOURS[0], label="UAV", markersize=8),
        Line2D([], [], ls="--", color=UAV_COLOURS[0], label="track"),
        Line2D([], [], color="#2ca02c", label="link"),
        Line2D([], [], ls="", marker="*", color="white", markeredgecolor="#d62728", label="target", markersize=11),
        Line2D([], [], ls="", marker="*", color="#ffd92f", markeredgecolor="#d62728", label="taken", markersize=11),
        Line2D([], [], ls="", marker="*", color="#2ca02c", markeredgecolor="#d62728", label="at home", markersize=11),
        Line2D([], [], ls="", marker="$[t]$", color="#006d2c", label="pictures held", markersize=12),
        Line2D([], [], ls="", marker="s", color="black", label="blocked", markersize=6),
    ]
    fig.legend(handles=h, loc="lower center", ncol=6, fontsize=fs, frameon=False)


def _save_png(fig: Figure, out: Path, dpi: int) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    files.write_bytes(out, buf.getvalue())


def _step_figure(run: Run, sc: Scene) -> Figure:
    m = run.topo.map
    pad = max(m.spacing, 1) * 0.8
    aspect = (m.height + 2 * pad) / (m.width + 2 * pad)
    w = 7.5
    axes_w = 0.86 * w
    axes_h = min(max(axes_w * aspect, 2.5), 11.0)
    top_in, bottom_in = 0.45, 1.15  # title; legend and tick labels
    h = axes_h + top_in + bottom_in
    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.09, bottom_in / h, 0.86, axes_h / h))
    _draw(ax, sc, run, compact=False)
    _legend(fig, 8)
    return fig


def render_step(run: Run, step: int, out: str | Path, dpi: int = 100) -> Scene:
    """One PNG of the scenario at ``step``; returns the scene drawn."""
    sc = scene(run, step)
    _save_png(_step_figure(run, sc), Path(out), dpi)
    return sc


def render_strip(run: Run, out: str | Path, dpi: int = 80, max_cols: int = 6) -> list[Scene]:
    """Every step as a grid of small panels in one PNG; returns the scenes drawn."""
    check_step(run, 0)
    n = run.steps_run
    cols = min(n, max_cols)
    rows = math.ceil(n / cols)
    m = run.topo.map
    panel_w = 2.6
    panel_h = panel_w * min(max((m.height + 2) / (m.width + 2), 0.5), 2.0) + 0.3
    legend_h = 0.8
    fig = Figure(figsize=(panel_w * cols, panel_h * rows + legend_h + 0.5))
    FigureCanvasAgg(fig)
    total_h = fig.get_figheight()
    fig.subplots_adjust(left=0.02, right=0.98, top=1 - 0.5 / total_h, bottom=legend_h / total_h, wspace=0.05, hspace=0.25)
    scenes = []
    for s in range(n):
        ax = fig.add_subplot(rows, cols, s + 1)
        sc = scene(run, s)
        _draw(ax, sc, run, compact=True)
        scenes.append(sc)
    fig.suptitle(f"{run.topo.name} ({run.results.get('strategy', '?')}): steps 0..{n - 1}", fontsize=11)
    _legend(fig, 7)
    _save_png(fig, Path(out), dpi)
    return scenes


def render_gif(run: Run, out: str | Path, dpi: int = 60, frame_ms: int = 600) -> int:
    """An animated GIF, one frame per step; returns the number of frames."""
    from PIL import Image

    check_step(run, 0)
    frames = []
    for s in range(run.steps_run):
        buf = io.BytesIO()
        _step_figure(run, scene(run, s)).savefig(buf, format="png", dpi=dpi)
        buf.seek(0)
        frames.append(Image.open(buf).convert("RGB").quantize(colors=64))
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=frame_ms, loop=0)
    files.write_bytes(Path(out), buf.getvalue())
    return len(frames)


def render(run_dir: str | Path, step: int | None = None, out: str | Path | None = None, gif: bool = False) -> dict[str, Any]:
    """What ``testbed render`` does: returns {"png", "gif", "scenes"}."""
    run = load_run(run_dir)
    if out is not None:
        out = Path(out)
        if out.suffix.lower() != ".png":
            raise InputError(f"--out {out}: expected a file name ending in .png")
        if out.is_dir():
            raise InputError(f"--out {out}: is a directory, expected a .png file name")
    if step is not None:
        if gif:
            raise InputError("--gif animates every step: leave out --step")
        check_step(run, step)
        png = Path(out) if out is not None else run.path / f"render-step{step}.png"
        return {"png": png, "gif": None, "scenes": [render_step(run, step, png)]}
    check_step(run, 0)
    png = Path(out) if out is not None else run.path / "render-strip.png"
    gif_path = None
    if gif:
        gif_path = png.with_suffix(".gif") if out is not None else run.path / "render.gif"
    scenes = render_strip(run, png)
    if gif_path is not None:
        render_gif(run, gif_path)
    return {"png": png, "gif": gif_path, "scenes": scenes}
