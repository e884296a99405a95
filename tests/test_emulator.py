"""The emulator end to end, UAVs moved along given paths (no reasoning): routing, pictures, faults.

Each test runs real broker and node processes; in netns mode every node is in its own
network namespace. Assertions are on emulated time and on what the nodes logged.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from emulator_helpers import events, namespaces_left, netns_or_skip, write_paths, write_topology

from testbed.errors import InputError
from testbed.run import mission

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent


def _run(tmp_path, isolation, topo_overrides=None, paths=None):
    topo = write_topology(tmp_path / "chain.yaml", **(topo_overrides or {}))
    paths_file = write_paths(tmp_path / "paths.json", paths or {"u1": [[8, 0]]})
    out = tmp_path / "run"
    results = mission.run(topo, isolation=isolation, out=out, paths_file=paths_file)
    return results, out


@pytest.mark.parametrize("isolation", ["process", "netns"])
def test_chain_routes_through_the_middle_and_delivers_the_picture(tmp_path, isolation):
    if isolation == "netns":
        netns_or_skip()
    results, out = _run(tmp_path, isolation)
    assert results["isolation"] == isolation
    # base and u1 are 8 apart with range 4.5: only through r1.
    routes = [e["routes"] for e in events(out, "base", "route_change")]
    assert {"r1": "r1", "u1": "r1"} in routes
    assert all(r.get("u1") in (None, "r1") for r in routes)
    # The picture taken at step 0 crosses two hops within step 0's data phase.
    t1 = results["targets"]["t1"]
    assert (t1["taken_step"], t1["received_step"], t1["taken_by"]) == (0, 0, "u1")
    assert not results["failed"] and results["mission_length"] == 0 and results["total_staleness"] == 0
    picture = (out / t1["file"]).read_bytes()
    assert picture.startswith(b"\x89PNG") and 12_000 < len(picture) < 20_000
    assert results["broker"]["radios"]["r1"]["tx_frames"] > 0
    assert namespaces_left(out) == set()  # teardown removed every namespace it created


def test_out_of_range_nodes_hear_nothing(tmp_path):
    # Range 3: base, r1 and u1 are pairwise out of range; nothing may be delivered.
    results, out = _run(tmp_path, "process", {"radio": {"range": 3.0}, "clock": {"max_steps": 1}})
    assert results["failed"]
    for node in ("base", "r1", "u1"):
        assert events(out, node, "link_up") == []
    assert all(r["delivered_frames"] == 0 for r in results["broker"]["radios"].values())


def test_failed_relay_routes_vanish_within_hold_time_and_return_after_recover(tmp_path):
    overrides = {
        "targets": [{"name": "t1", "pos": [2, 2]}],  # never visited: the mission runs to max_steps
        "events": [{"step": 2, "fail": ["r1"]}, {"step": 4, "recover": ["r1"]}],
        "clock": {"max_steps": 5},
    }
    results, out = _run(tmp_path, "process", overrides)
    step_s = 3.0
    fail_t, recover_t = 2 * step_s, 4 * step_s
    hold = 3 * 0.4 + 0.2  # hold_factor * tc_interval, plus one hello interval of slack
    changes = [(e["t"], e["routes"]) for e in events(out, "base", "route_change")]
    had_u1_before_fail = [t for t, r in changes if t < fail_t and "u1" in r]
    assert had_u1_before_fail, "base never learnt its route to u1 before the failure"
    lost = [t for t, r in changes if t >= fail_t and "u1" not in r]
    assert lost, "the route through the failed relay never vanished"
    assert fail_t < lost[0] <= fail_t + hold + 0.5
    back = [t for t, r in changes if t >= recover_t and r.get("u1") == "r1"]
    assert back and back[0] <= recover_t + step_s, "the route did not come back after recover"
    faults = events(out, "r1", "fault")
    assert [f["kind"] for f in faults] == ["fail", "recover"]
    # The step clock's own records of them name the radio, and the whole run's logs read back.
    from testbed.report import logreader

    merged = logreader.open_run(out).read_all()
    clock = [(r["node"], r["radio"], r["kind"]) for r in merged if r["event"] == "fault" and r["node"] == "@clock"]
    assert clock == [("@clock", "r1", "fail"), ("@clock", "r1", "recover")]


def test_a_run_started_inside_another_checkout_runs_this_code_in_every_node(tmp_path):
    # `python -m` puts the current directory first on sys.path: a folder holding another
    # `testbed` (an older checkout, say) must not be what the nodes import.
    import subprocess
    import sys

    other = tmp_path / "other-checkout"
    (other / "testbed" / "emu").mkdir(parents=True)
    (other / "testbed" / "__init__.py").write_text("raise ImportError('the other checkout was imported')\n")
    (other / "testbed" / "emu" / "__init__.py").write_text("")
    topo = write_topology(tmp_path / "chain.yaml")
    paths = write_paths(tmp_path / "paths.json", {"u1": [[8, 0]]})
    proc = subprocess.run([sys.executable, "-P", "-m", "testbed", "up", "-q", str(topo), "--isolation", "process",
                           "--paths", str(paths), "--out", str(tmp_path / "run")],
                          cwd=other, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "other checkout" not in (tmp_path / "run" / "nodes" / "@zygote.stderr").read_text()


def test_paths_file_errors_are_input_errors(tmp_path):
    topo = write_topology(tmp_path / "chain.yaml")
    bad = tmp_path / "bad.json"
    for content, needle in [
        ("{", "paths file"),
        ('{"paths": {"zz": [[8, 0]]}}', "not a UAV"),
        ('{"paths": {"u1": [[0, 0]]}}', "is not its start"),
        ('{"paths": {"u1": [["a", 0]]}}', "integer points"),
    ]:
        bad.write_text(content)
        with pytest.raises(InputError, match=needle):
            mission.run(topo, isolation="process", out=tmp_path / "never", paths_file=bad)
    assert not (tmp_path / "never").exists()


def test_a_uav_that_moves_sends_one_hello_per_instant(tmp_path):
    # A UAV that moved sends a HELLO as the step begins; the step's start is also an instant
    # of the HELLO grid, and a second HELLO there would say the same again (and delay the
    # picture taken at that instant). So u1, moving every step, sends as many HELLOs as r1,
    # which never moves and runs the same grid.
    results, out = _run(tmp_path, "process", {"uavs": [{"name": "u1", "start": [0, 0]}],
                                              "clock": {"max_steps": 5}},
                        paths={"u1": [[0, 0], [2, 0], [4, 0], [6, 0], [8, 0]]})
    assert [e["step"] for e in events(out, "u1", "position")] == [0, 1, 2, 3, 4]
    sent = {n: results["nodes"][n]["node_counters"]["hello_sent"] for n in ("u1", "r1")}
    assert sent["u1"] == sent["r1"] > 0, sent


def test_airtime_says_where_each_radio_s_bytes_went(tmp_path, capsys):
    # A relay's airtime is its own floods and HELLOs plus what it forwards: the accounting
    # covers every byte its radio sent, and scripts/airtime.py reads it back per node.
    import importlib.util
    import json

    results, out = _run(tmp_path, "process")
    for node, report in results["nodes"].items():
        table = report["airtime"]
        assert sum(v["bytes"] for v in table.values()) == report["radio"]["bytes_sent"], node
        assert sum(v["frames"] for v in table.values()) == report["radio"]["frames_sent"], node
        assert table["hello"]["frames"] > 0
        by_step = report["airtime_steps"]  # the same bytes, by the step they left in
        assert {what: sum(row) for what, row in by_step.items()} == {w: v["bytes"] for w, v in table.items()}, node
        assert max(len(row) for row in by_step.values()) <= results["steps_run"]
    relay, uav, home = (results["nodes"][n]["airtime"] for n in ("r1", "u1", "base"))
    assert relay["sharing_chunk_relayed"]["bytes"] >= 16_000  # the 16 kB picture crossed r1
    assert "sharing_chunk" not in relay and uav["sharing_chunk"]["bytes"] >= 16_000
    assert "sharing_chunk" not in home and home["sharing_ack"]["frames"] > 0  # home only answers
    assert relay["tc"]["frames"] > 0  # r1 is the MPR of both ends: it floods TCs

    spec = importlib.util.spec_from_file_location("airtime", REPO / "scripts" / "airtime.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert script.main([str(out), "r1", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)["nodes"]
    assert list(shown) == ["r1"] and shown["r1"]["bytes"] == results["nodes"]["r1"]["radio"]["bytes_sent"]
    assert abs(sum(r["share"] for r in shown["r1"]["traffic"].values()) - 1.0) < 1e-9
    assert script.main([str(out), "nobody"]) == 2
    assert "no airtime figures for nobody" in capsys.readouterr().err
    chunks = results["nodes"]["r1"]["airtime_steps"]["sharing_chunk_relayed"]
    busy = max(range(len(chunks)), key=chunks.__getitem__)  # the step r1 forwarded most of the picture in
    assert script.main([str(out), "r1", "--steps", f"{busy}-{busy}", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["over_steps"] == [busy, busy]
    assert doc["nodes"]["r1"]["traffic"]["sharing_chunk_relayed"]["bytes"] == chunks[busy]
    assert doc["nodes"]["r1"]["traffic"]["sharing_chunk_relayed"]["kbps"] == 8 * chunks[busy] / 1000 / doc["step_seconds"]
    assert script.main([str(out), "r1", "--by-step", "--json"]) == 0
    per_step = json.loads(capsys.readouterr().out)["steps"]
    assert sum(t["r1"]["bytes"] for t in per_step.values() if "r1" in t) == shown["r1"]["bytes"]
    assert script.main([str(out), "--steps", "3-1"]) == 2
    assert "--steps wants A-B" in capsys.readouterr().err
