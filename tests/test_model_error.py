"""scripts/model_error.py: the world model replayed on a run's executed tracks, beside what
the emulator delivered (pure: run directories written here, no emulator run)."""

from __future__ import annotations

import copy
import importlib.util
import json
from pathlib import Path

import yaml

from agent.planner import plan_mission
from testbed.model import world
from testbed.model.topology import parse

REPO = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("model_error", REPO / "scripts" / "model_error.py")
script = importlib.util.module_from_spec(spec)
spec.loader.exec_module(script)


def _slow_exp1() -> dict:
    data = yaml.safe_load((REPO / "topologies" / "exp1-static-mule.yaml").read_text())
    data = copy.deepcopy(data)
    data["radio"]["bandwidth_kbps"] = 64  # a picture needs two steps of contact: the capacity model binds
    data["events"] = []
    return data


def _run_dir(path: Path, data: dict, tracks: dict, received: dict[str, int]) -> Path:
    """A run directory as `testbed up` writes it, with home's pictures at ``received``."""
    topo = parse(data)
    modelled = world.replay(topo, tracks, "network")
    targets = {t: {**row, "received_step": received.get(t, row["received_step"])} for t, row in modelled.targets.items()}
    for row in targets.values():
        row["staleness"] = row["received_step"] - row["taken_step"]
    path.mkdir()
    (path / "topology.yaml").write_text(yaml.safe_dump(data))
    (path / "results.json").write_text(json.dumps({
        "tracks": {u: [list(p) for p in t] for u, t in tracks.items()}, "targets": targets,
        "mission_length": max(r["received_step"] for r in targets.values()),
        "total_staleness": sum(r["staleness"] for r in targets.values())}))
    return path


def test_a_picture_the_network_delivered_late_is_reported_late_by_that_many_steps(tmp_path, capsys):
    data = _slow_exp1()
    plan = plan_mission(parse(data), "aware", 20.0)
    modelled = world.replay(parse(data), plan.paths, "network")
    last = max(modelled.targets, key=lambda t: modelled.targets[t]["received_step"])
    as_planned = _run_dir(tmp_path / "as-planned", data, plan.paths, {})
    late = _run_dir(tmp_path / "late", data, plan.paths, {last: modelled.targets[last]["received_step"] + 2})

    assert script.main([str(as_planned), str(late), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    same, slow = doc["runs"][str(as_planned)], doc["runs"][str(late)]
    assert same["agree"] is True and same["executed"] == same["model"] == [plan.mission_length, plan.total_staleness]
    assert all(p["late"] == 0 for p in same["pictures"].values())
    assert slow["agree"] is False  # the mission ends two steps after the model says
    assert slow["pictures"][last]["late"] == 2
    assert all(p["late"] == 0 for t, p in slow["pictures"].items() if t != last)
    n = len(modelled.targets)
    assert doc["summary"] == {"runs": 2, "agree": 1, "pictures": 2 * n, "mean_abs_late": round(2 / (2 * n), 3),
                              "mean_late": round(2 / (2 * n), 3), "unmatched": 0}

    assert script.main([str(late)]) == 0
    text = capsys.readouterr().out
    assert f"{last}:+2" in text and "DIFFER" in text and "0 of 1 runs agree" in text


def test_the_instant_model_is_no_later_than_the_capacity_model_on_the_same_tracks(tmp_path, capsys):
    data = _slow_exp1()
    plan = plan_mission(parse(data), "aware", 20.0)
    run = _run_dir(tmp_path / "run", data, plan.paths, {})
    assert script.main([str(run), "--network", "instant", "--json"]) == 0
    pictures = json.loads(capsys.readouterr().out)["runs"][str(run)]["pictures"]
    # The run delivered what the capacity model says; instant sharing is earlier on slow radios.
    assert all(p["late"] >= 0 for p in pictures.values()) and any(p["late"] > 0 for p in pictures.values())


def test_bad_run_directories_get_one_line_and_status_2(tmp_path, capsys):
    assert script.main([str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("model_error: ") and "results file" in err and err.count("\n") == 1
    data = _slow_exp1()
    run = tmp_path / "flew-nothing"
    run.mkdir()
    (run / "topology.yaml").write_text(yaml.safe_dump(data))
    (run / "results.json").write_text(json.dumps({"targets": {}, "mission_length": None}))
    assert script.main([str(run)]) == 2
    err = capsys.readouterr().err
    assert str(run) in err and "no tracks" in err and err.count("\n") == 1
    foreign = tmp_path / "foreign-tracks"  # tracks of another scenario: they start elsewhere
    foreign.mkdir()
    (foreign / "topology.yaml").write_text(yaml.safe_dump(data))
    (foreign / "results.json").write_text(json.dumps({"tracks": {"u1": [[99, 99]]}, "targets": {}}))
    assert script.main([str(foreign)]) == 2
    err = capsys.readouterr().err
    assert str(foreign) in err and "do not fit topology.yaml" in err and err.count("\n") == 1
