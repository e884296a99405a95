"""testbed render: scenes and drawings of a synthetic run directory, and bad run directories."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from testbed import cli
from testbed.emu.eventlog import EventLog
from testbed.report import render

TOPOLOGY = """\
name: tiny
seed: 3
map: {width: 8, height: 4, spacing: 2}
radio: {range: 3.0}
home: {name: base, pos: [0, 0]}
relays:
  - {name: r1, pos: [2, 0]}
  - {name: r2, pos: [4, 0]}
uavs:
  - {name: u1}
targets:
  - {name: t1, pos: [6, 2]}
events:
  - {step: 2, fail: [r2]}
clock: {max_steps: 10}
"""

TRACK = [[0, 0], [2, 2], [4, 2], [6, 2], [4, 2]]


def make_run(path: Path, track=TRACK, events=True) -> Path:
    """A run directory as mission.run writes it: u1 flies to t1 (step 3), r2 fails at step 2,
    the picture reaches home through r1 at step 4."""
    (path / "nodes").mkdir(parents=True)
    (path / "topology.yaml").write_text(TOPOLOGY)
    results = {
        "scenario": "tiny", "strategy": "aware", "isolation": "process", "seed": 3, "mode": "lockstep",
        "failed": False, "error": None, "mission_length": 4, "total_staleness": 1,
        "planned_mission_length": 4, "planned_total_staleness": 1, "plan_optimal": True,
        "targets": {"t1": {"taken_step": 3, "taken_by": "u1", "received_step": 4, "staleness": 1,
                           "sha256": "00", "file": "images/base/t1.png"}},
        "planned_targets": None, "steps_run": len(track), "tracks": {"u1": track}, "crashed": [],
        "broker": {}, "transfer": {}, "solver": {}, "nodes": {}, "wall_seconds": 1.0,
    }
    (path / "results.json").write_text(json.dumps(results))
    if events:
        with EventLog(path / "nodes" / "@clock.jsonl", "@clock") as log:
            log.emit("fault", t=10.0, step=2, kind="fail", radio="r2")
        with EventLog(path / "nodes" / "u1.jsonl", "u1") as log:
            for s, p in enumerate(track):
                log.emit("position", t=5.0 * s, step=s, pos=p)
            log.emit("picture_taken", t=15.0, step=3, target="t1", sha256="00", bytes=10)
        with EventLog(path / "nodes" / "r1.jsonl", "r1") as log:
            log.emit("picture_stored", t=21.0, step=4, target="t1", peer="u1")
        with EventLog(path / "nodes" / "base.jsonl", "base") as log:
            log.emit("picture_stored", t=22.0, step=4, target="t1", peer="r1")
            log.emit("picture_received", t=22.0, step=4, target="t1", received_step=4)
    return path


@pytest.fixture
def run_dir(tmp_path):
    return make_run(tmp_path / "run")


def cli_main(monkeypatch, argv):
    """The real cli.main, with only this command registered (others may be half-built)."""
    monkeypatch.setattr(cli, "COMMANDS", {"render": cli.COMMANDS["render"]})
    return cli.main(["render", *argv])


def pixels(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        assert im.format == "PNG"
        return np.asarray(im.convert("RGB"))


# -- scenes --------------------------------------------------------------------------------------
def test_failed_relay_is_marked_from_its_step_on(run_dir):
    run = render.load_run(run_dir)
    before, after = render.scene(run, 1), render.scene(run, 2)
    assert before.get("relay", "r2")["up"] is True
    assert after.get("relay", "r2")["up"] is False
    assert after.get("relay", "r1")["up"] is True
    assert {(l["a"], l["b"]) for l in before.of("link")} >= {("r1", "r2")}
    assert not [l for l in after.of("link") if "r2" in (l["a"], l["b"])]


def test_links_follow_the_positions_of_the_step(run_dir):
    run = render.load_run(run_dir)
    links = {s: {(l["a"], l["b"]) for l in render.scene(run, s).of("link")} for s in range(5)}
    assert ("base", "u1") in links[0] and ("r1", "u1") in links[0]
    assert not any("u1" in link for link in links[3])  # at [6, 2]: nothing within range 3
    assert ("r1", "u1") in links[4] and ("r2", "u1") not in links[4]  # r2 has failed
    assert ("base", "r1") in links[4]


def test_tracks_grow_with_the_step(run_dir):
    run = render.load_run(run_dir)
    for s in range(5):
        sc = render.scene(run, s)
        assert sc.get("track", "u1")["points"] == TRACK[: s + 1]
        assert sc.get("uav", "u1")["pos"] == TRACK[s]


def test_who_holds_which_picture(run_dir):
    run = render.load_run(run_dir)
    assert render.scene(run, 2).of("holding") == []
    s3 = render.scene(run, 3)
    assert s3.of("holding") == [{"kind": "holding", "node": "u1", "targets": ["t1"]}]
    assert s3.get("target", "t1")["taken"] and not s3.get("target", "t1")["received"]
    s4 = render.scene(run, 4)
    assert {h["node"] for h in s4.of("holding")} == {"base", "r1", "u1"}
    assert s4.get("target", "t1")["received"]


def test_results_alone_are_enough_without_logs(tmp_path):
    run = render.load_run(make_run(tmp_path / "r", events=False))
    sc = render.scene(run, 4)
    assert sc.get("target", "t1")["received"]
    assert {h["node"] for h in sc.of("holding")} == {"base", "u1"}
    assert sc.get("relay", "r2")["up"] is True  # no clock log: no fault known


def test_a_cut_last_log_line_is_tolerated(run_dir):
    with open(run_dir / "nodes" / "base.jsonl", "ab") as fh:
        fh.write(b'{"t": 23.0, "step": 4, "node": "ba')
    assert render.scene(render.load_run(run_dir), 4).get("target", "t1")["received"]


# -- drawings ----------------------------------------------------------------------------------------
def test_pixels_differ_between_steps_where_the_uav_moved(run_dir, tmp_path):
    run = render.load_run(run_dir)
    render.render_step(run, 1, tmp_path / "a.png")
    render.render_step(run, 3, tmp_path / "b.png")
    render.render_step(run, 1, tmp_path / "c.png")
    a, b, c = pixels(tmp_path / "a.png"), pixels(tmp_path / "b.png"), pixels(tmp_path / "c.png")
    assert a.shape == b.shape
    assert (a != b).any(axis=2).sum() > 100
    assert (a == c).all()  # deterministic


def test_failed_relay_changes_the_drawing(run_dir, tmp_path):
    """The same positions with and without the fault draw differently (the red cross)."""
    still = [[4, 2]] * 5
    faulty = render.load_run(make_run(tmp_path / "f", track=still))
    healthy = render.load_run(make_run(tmp_path / "h", track=still, events=False))
    render.render_step(faulty, 2, tmp_path / "f.png")
    render.render_step(healthy, 2, tmp_path / "h.png")
    render.render_step(faulty, 1, tmp_path / "f1.png")
    render.render_step(healthy, 1, tmp_path / "h1.png")
    assert (pixels(tmp_path / "f.png") != pixels(tmp_path / "h.png")).any()
    assert (pixels(tmp_path / "f1.png") == pixels(tmp_path / "h1.png")).all()  # before the fault


def test_cli_step_default_output(run_dir, monkeypatch, capsys):
    assert cli_main(monkeypatch, [str(run_dir), "--step", "2"]) == 0
    out = run_dir / "render-step2.png"
    assert capsys.readouterr().out.strip() == str(out)
    assert pixels(out).shape[0] > 300


def test_cli_strip_and_gif(run_dir, monkeypatch, tmp_path, capsys):
    target = tmp_path / "pics" / "strip.png"
    assert cli_main(monkeypatch, [str(run_dir), "--out", str(target), "--gif"]) == 0
    lines = capsys.readouterr().out.split()
    assert lines == [str(target), str(target.with_suffix(".gif"))]
    strip = pixels(target)
    assert strip.shape[1] > strip.shape[0]  # 5 panels in a row
    with Image.open(target.with_suffix(".gif")) as gif:
        assert gif.format == "GIF" and gif.n_frames == 5


def test_cli_strip_default_output(run_dir, monkeypatch, capsys):
    assert cli_main(monkeypatch, [str(run_dir)]) == 0
    assert (run_dir / "render-strip.png").is_file()
    assert not (run_dir / "render.gif").exists()


# -- bad input ------------------------------------------------------------------------------------------
def _corrupt_log(d: Path) -> None:
    with open(d / "nodes" / "u1.jsonl", "r+b") as fh:
        lines = fh.read().split(b"\n")
        lines[1] = lines[1][:20]
        fh.seek(0)
        fh.truncate()
        fh.write(b"\n".join(lines))


def _set_results(d: Path, **changes) -> None:
    data = json.loads((d / "results.json").read_text())
    data.update(changes)
    (d / "results.json").write_text(json.dumps(data))


def _bad_event(d: Path) -> None:
    with open(d / "nodes" / "@clock.jsonl", "a") as fh:
        fh.write(json.dumps({"t": 1, "step": 3, "node": "@clock", "event": "fault", "kind": "fail", "radio": "r9"}) + "\n")


BAD = {
    "missing": (lambda d: None, ["nothere"], "no such run directory"),
    "a-file": (lambda d: (d / "f").write_text("x"), ["f"], "not a directory"),
    "empty-dir": (lambda d: (d / "e").mkdir(), ["e"], "not a run directory (no topology.yaml)"),
    "no-results": (lambda d: (make_run(d / "run") / "results.json").unlink(), ["run"], "no results.json"),
    "truncated-results": (
        lambda d: (make_run(d / "run") / "results.json").write_text('{\n  "scenario": "tiny",\n  "steps_run": '),
        ["run"], "results.json:3: not valid JSON"),
    "binary-results": (lambda d: (make_run(d / "run") / "results.json").write_bytes(b"\x89PNG\r\n\x1a\n\xff"),
                       ["run"], "results.json: not UTF-8"),
    "corrupt-log-line": (lambda d: _corrupt_log(make_run(d / "run")), ["run"], "u1.jsonl:2: not a JSON object"),
    "bad-event-field": (lambda d: _bad_event(make_run(d / "run")), ["run"], "clock.jsonl:2: fault: radio 'r9' is not a radio"),
    "other-programs-results": (lambda d: (make_run(d / "run") / "results.json").write_text('{"name": "left-pad", "version": "1.0"}'),
                               ["run"], "not testbed results (no 'scenario')"),
    "results-a-list": (lambda d: (make_run(d / "run") / "results.json").write_text("[1, 2]"), ["run"], "a JSON list"),
    "other-programs-topology": (
        lambda d: (make_run(d / "run") / "topology.yaml").write_text("version: '3'\nservices:\n  web: {image: nginx}\n"),
        ["run"], "topology.yaml"),
    "other-scenario": (lambda d: _set_results(make_run(d / "run"), scenario="other"), ["run"], "is not the scenario of topology.yaml"),
    "short-track": (lambda d: _set_results(make_run(d / "run"), steps_run=7), ["run"], "tracks.u1: 5 points for steps_run=7"),
    "other-programs-log": (lambda d: (make_run(d / "run") / "nodes" / "r1.jsonl").write_text('{"level": "info", "msg": "hi"}\n'),
                           ["run"], "r1.jsonl:1: not a testbed event"),
    "step-beyond": (lambda d: make_run(d / "run"), ["run", "--step", "5"], "--step 5: beyond this run, whose steps are 0..4"),
    "no-steps": (lambda d: _set_results(make_run(d / "run"), steps_run=0, tracks={}), ["run"], "recorded no step"),
    "gif-with-step": (lambda d: make_run(d / "run"), ["run", "--step", "1", "--gif"], "--gif animates every step"),
    "out-not-png": (lambda d: make_run(d / "run"), ["run", "--out", "x.jpg"], "expected a file name ending in .png"),
    "negative-step": (lambda d: make_run(d / "run"), ["run", "--step", "-1"], "expected a step number >= 0"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_run_dirs_exit_2_with_one_line(case, tmp_path, monkeypatch, capsys):
    prepare, argv, expected = BAD[case]
    prepare(tmp_path)
    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    try:
        code = cli_main(monkeypatch, argv)
    except SystemExit as exc:  # argparse refuses the value itself
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert expected in err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # nothing written



def test_a_uav_over_a_relay_has_its_label_above_the_relay_s_not_on_it(tmp_path):
    run = render.load_run(make_run(tmp_path / "run", track=[[0, 0], [2, 0], [2, 0], [2, 0], [2, 0]]))
    sc = render.scene(run, 1)  # u1 hovers at r1's point
    fig = render._step_figure(run, sc)
    labels = {t.get_text(): t for t in fig.axes[0].texts}
    (relay_x, relay_y), (uav_x, uav_y) = (labels[n].xyann for n in ("r1", "u1"))
    assert labels["r1"].xy == labels["u1"].xy == (2, 0)
    assert relay_x == uav_x and uav_y > relay_y  # stacked: one line higher
