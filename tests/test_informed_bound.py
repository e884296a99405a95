"""scripts/informed_bound.py: no team of agents does better than a team told of the fault at once."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import yaml
from corridor import THREE_TARGETS

from agent.simulator import simulate

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bound():
    spec = importlib.util.spec_from_file_location("informed_bound", ROOT / "scripts" / "informed_bound.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write(tmp_path: Path, *events: dict) -> Path:
    """tests/corridor.py's scenario as a file, with ``events``."""
    path = tmp_path / "corridor.yaml"
    path.write_text(yaml.safe_dump({
        "name": "corridor", "map": {"width": 12, "height": 4, "spacing": 2}, "radio": {"range": 4.0},
        "home": {"name": "base", "pos": [0, 0]},
        "relays": [{"name": "r1", "pos": [4, 0]}, {"name": "r2", "pos": [8, 0]}],
        "uavs": [{"name": "u1"}, {"name": "u2"}],
        "targets": [{"name": n, "pos": [x, y]} for n, x, y in THREE_TARGETS],
        "clock": {"max_steps": 20}, "events": list(events)}, sort_keys=False))
    return path


def test_the_agents_do_no_better_than_the_informed_team(bound, tmp_path, capsys):
    path = _write(tmp_path, {"step": 4, "fail": ["r2"]})
    assert bound.main([str(path), "--json", "--extra", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fault_step"] == 4 and out["state"]["down"] == ["r2"]
    best = {r["mission_length"]: r["total_staleness"] for r in out["best"]}
    lengths = sorted(best)
    assert lengths == list(range(lengths[0], lengths[0] + len(lengths)))
    assert all(best[a] >= best[b] for a, b in zip(lengths, lengths[1:]))  # a longer mission never costs more
    from testbed.model.topology import load

    r = simulate(load(path), replanning="joint")
    assert not r.failed and r.mission_length >= lengths[0]
    if r.mission_length in best:
        assert r.total_staleness >= best[r.mission_length]


def test_faults_at_several_steps_are_refused(bound, tmp_path, capsys):
    path = _write(tmp_path, {"step": 4, "fail": ["r2"]}, {"step": 6, "recover": ["r2"]})
    assert bound.main([str(path)]) == 2
    assert "one step" in capsys.readouterr().err
