"""testbed batch: planning, rows, failures, exit codes, refusal of bad input, interruption.

Missions are replaced by fake runners defined here (module-level, so that the worker
processes, started with ``spawn``, can import them by name).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from testbed import cli, files
from testbed.errors import InputError, RunError
from testbed.model import topology
from testbed.report import summary
from testbed.run import batch, rundir

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent

SCENARIO = """\
name: {name}
seed: {seed}
map: {{width: 4, height: 4}}
radio: {{range: 3}}
home: {{name: base, pos: [0, 0]}}
uavs:
  - {{name: u1}}
targets:
  - {{name: t1, pos: [4, 4]}}
"""

LENGTH = {"aware": 6, "unaware": 9, "optimistic": 7}
STALENESS = {"aware": 0, "unaware": 5, "optimistic": 2}


def fake_runner(topology_file: str, strategy: str, isolation: str, out: str) -> dict:
    """Writes a run directory as mission.run does; figures depend on strategy and seed.
    Scenario "broken" raises RunError after writing partial results; scenario "starved"
    fails its mission under the unaware strategy."""
    topo = topology.load(topology_file)
    d = rundir.create(out)
    shutil.copyfile(topology_file, d / "topology.yaml")
    planned_ml, planned_ts = LENGTH[strategy] + topo.seed, STALENESS[strategy]
    results = {
        "scenario": topo.name, "strategy": strategy, "isolation": "process", "seed": topo.seed,
        "mode": "lockstep", "failed": False, "error": None,
        "mission_length": planned_ml, "total_staleness": planned_ts,
        "planned_mission_length": planned_ml, "planned_total_staleness": planned_ts,
        "steps_run": planned_ml + 1, "tracks": {}, "wall_seconds": 0.25,
    }
    if topo.name == "broken":
        results.update(failed=True, error="the broker died", mission_length=None, total_staleness=None)
        files.write_json(d / "results.json", results)
        raise RunError(f"the broker died during the data phase (partial results in {d / 'results.json'})")
    if topo.name == "starved" and strategy == "unaware":
        results.update(failed=True, mission_length=None, total_staleness=None)
    files.write_json(d / "results.json", results)
    return results


def slow_runner(topology_file: str, strategy: str, isolation: str, out: str) -> dict:
    """A mission that takes a minute, and tears down (marker file) when interrupted."""
    d = rundir.create(out)
    (d / "pid").write_text(str(os.getpid()))
    try:
        time.sleep(60)
    finally:
        (d / "torn-down").write_text("yes")
    return {}


def scenario(tmp_path: Path, name: str, seed: int = 1) -> str:
    path = tmp_path / f"{name}.yaml"
    path.write_text(SCENARIO.format(name=name, seed=seed))
    return str(path)


def cli_main(monkeypatch, argv, runner=fake_runner):
    """The real cli.main with only this command registered, and missions faked."""
    monkeypatch.setattr(cli, "COMMANDS", {"batch": cli.COMMANDS["batch"]})
    monkeypatch.setattr(batch, "DEFAULT_RUNNER", runner)
    try:
        return cli.main(["batch", *argv])
    except SystemExit as exc:  # argparse refusing a value
        return exc.code


def without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_seconds"} for r in rows]


# -- rows, files -------------------------------------------------------------------------------------
def test_rows_in_json_and_csv(tmp_path):
    a, b = scenario(tmp_path, "alpha", seed=1), scenario(tmp_path, "beta", seed=4)
    out = tmp_path / "out"
    result = batch.run_batch([a, b], "aware,unaware", repeat=2, workers=0, out=out, runner=fake_runner)
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert rows == result.rows
    assert [(r["scenario"], r["strategy"], r["repeat"]) for r in rows] == [
        (s, st, k) for s in ("alpha", "beta") for st in ("aware", "unaware") for k in (1, 2)
    ]
    for r in rows:
        seed = 1 if r["scenario"] == "alpha" else 4
        assert r["seed"] == seed
        assert r["failed"] is False and r["error"] is None
        assert r["mission_length"] == LENGTH[r["strategy"]] + seed
        assert r["total_staleness"] == STALENESS[r["strategy"]]
        assert r["planned_mission_length"] == r["mission_length"]
        assert r["run_dir"] == str(out / f"{r['scenario']}-{r['strategy']}-r{r['repeat']}")
        assert (Path(r["run_dir"]) / "results.json").is_file()
        assert list(r) == list(batch.COLUMNS)
    with open(out / "results.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert list(table[0]) == list(batch.COLUMNS)
    assert len(table) == 8
    assert table[0]["failed"] == "false" and table[0]["mission_length"] == "7" and table[0]["error"] == ""
    assert (out / "performance.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "mission_length.png").is_file() and (out / "total_staleness.png").is_file()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_worker_processes_give_the_same_rows(tmp_path):
    a, b = scenario(tmp_path, "alpha", seed=1), scenario(tmp_path, "starved", seed=2)
    serial = batch.run_batch([a, b], ["aware", "unaware"], 2, workers=0, out=tmp_path / "s", runner=fake_runner, plots=False)
    pooled = batch.run_batch([a, b], ["aware", "unaware"], 2, workers=3, out=tmp_path / "p", runner=fake_runner, plots=False)
    strip = lambda rows: [{**r, "run_dir": Path(r["run_dir"]).name} for r in without_wall(rows)]  # noqa: E731
    assert strip(serial.rows) == strip(pooled.rows)
    assert pooled.failed == 2


def test_run_error_is_a_failed_row_and_the_batch_goes_on(tmp_path):
    good, bad = scenario(tmp_path, "alpha"), scenario(tmp_path, "broken")
    result = batch.run_batch([bad, good], "aware", 1, workers=0, out=tmp_path / "o", runner=fake_runner)
    broken, ok = result.rows
    assert broken["failed"] is True and "the broker died" in broken["error"]
    assert broken["mission_length"] is None and broken["total_staleness"] is None
    assert broken["planned_mission_length"] == 7  # read back from the partial results.json
    assert ok["failed"] is False and ok["mission_length"] == 7
    assert result.failed == 1
    with open(tmp_path / "o" / "results.csv", newline="") as fh:
        assert [r["failed"] for r in csv.DictReader(fh)] == ["true", "false"]


def test_mission_failure_without_error_is_failed(tmp_path):
    s = scenario(tmp_path, "starved")
    result = batch.run_batch([s], "aware,unaware", 1, workers=0, out=tmp_path / "o", runner=fake_runner)
    assert [r["failed"] for r in result.rows] == [False, True]
    assert result.rows[1]["error"] is None and result.rows[1]["mission_length"] is None


def test_a_crashing_runner_is_recorded(tmp_path):
    def crash(*args):
        raise ZeroDivisionError("oops")

    result = batch.run_batch([scenario(tmp_path, "alpha")], "aware", 1, workers=0, out=tmp_path / "o", runner=crash)
    assert result.rows[0]["failed"] and "ZeroDivisionError: oops" in result.rows[0]["error"]


def test_summarize():
    rows = [
        {"scenario": "x", "strategy": "aware", "failed": False, "mission_length": 4, "total_staleness": 0,
         "planned_mission_length": 4, "planned_total_staleness": 0, "wall_seconds": 1.0, "error": None},
        {"scenario": "x", "strategy": "aware", "failed": False, "mission_length": 6, "total_staleness": 2,
         "planned_mission_length": 4, "planned_total_staleness": 0, "wall_seconds": 3.0, "error": None},
        {"scenario": "x", "strategy": "unaware", "failed": True, "mission_length": None, "total_staleness": None,
         "planned_mission_length": None, "planned_total_staleness": None, "wall_seconds": 2.0, "error": "boom"},
    ]
    aware, unaware = summary.summarize(rows)
    assert aware["runs"] == 2 and aware["failed"] == 0
    assert aware["mission_length"] == summary.Stat(5.0, 4, 6)
    assert aware["total_staleness"] == summary.Stat(1.0, 0, 2)
    assert aware["identical"] is False
    assert unaware["mission_length"] is None and unaware["failed"] == 1 and unaware["errors"] == ["boom"]
    assert unaware["identical"] is True


def test_strategies_agree_with_mission():
    mission = pytest.importorskip("testbed.run.mission", exc_type=ImportError)
    assert batch.STRATEGIES == mission.STRATEGIES and batch.ISOLATIONS == mission.ISOLATIONS


# -- the command ------------------------------------------------------------------------------------
def test_cli_exit_0_when_every_run_completes(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    a = scenario(tmp_path, "alpha")
    code = cli_main(monkeypatch, [a, "--strategies", "aware,unaware", "--repeat", "2", "--workers", "2", "--out", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "alpha" in text and "unaware" in text
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == [
        "alpha-aware-r1", "alpha-aware-r2", "alpha-unaware-r1", "alpha-unaware-r2"]
    assert len(json.loads((out / "results.json").read_text())["runs"]) == 4


def test_cli_exit_1_when_a_run_fails(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    code = cli_main(monkeypatch, [scenario(tmp_path, "alpha"), scenario(tmp_path, "broken"), "--strategies", "aware",
                                  "--out", str(out)])
    assert code == 1
    runs = json.loads((out / "results.json").read_text())["runs"]
    assert [r["failed"] for r in runs] == [False, True]
    assert "1 of 2 runs failed" in capsys.readouterr().err


def test_cli_refuses_an_existing_non_empty_dir(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    code = cli_main(monkeypatch, [scenario(tmp_path, "alpha"), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "is not an empty directory" in err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_cli_accepts_an_existing_empty_dir(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    assert cli_main(monkeypatch, [scenario(tmp_path, "alpha"), "--strategies", "aware", "--out", str(out)]) == 0


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--strategies", "aware,clever"], "unknown strategy 'clever'"),
        (["--strategies", "aware,aware"], "'aware' given twice"),
        (["--strategies", "aware,"], "comma-separated list"),
        (["--repeat", "0"], "expected a whole number >= 1"),
        (["--workers", "two"], "expected a whole number >= 1"),
        (["--isolation", "vm"], "invalid choice"),
    ],
)
def test_cli_bad_options_exit_2_before_anything_runs(argv, expected, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    code = cli_main(monkeypatch, [scenario(tmp_path, "alpha"), *argv, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and expected in err
    assert not out.exists()


def test_cli_bad_topology_exit_2_names_the_file(tmp_path, monkeypatch, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nmap: {width: 4}\n")
    out = tmp_path / "out"
    code = cli_main(monkeypatch, [scenario(tmp_path, "alpha"), str(bad), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "bad.yaml" in err
    assert not out.exists()  # the good topology did not run either


def test_cli_same_scenario_twice_exit_2(tmp_path, monkeypatch, capsys):
    a = scenario(tmp_path, "alpha")
    other = tmp_path / "copy"
    other.mkdir()
    b = scenario(other, "alpha")
    code = cli_main(monkeypatch, [a, b, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and "scenario 'alpha' is also the scenario of" in err


def test_plan_runs_names_and_seeds(tmp_path):
    specs = batch.plan_runs([scenario(tmp_path, "alpha", seed=9)], "unaware", 3, tmp_path / "o")
    assert [(s.run_dir, s.seed, s.repeat) for s in specs] == [
        (str(tmp_path / "o" / f"alpha-unaware-r{k}"), 9, k) for k in (1, 2, 3)]
    with pytest.raises(InputError):
        batch.plan_runs([], "aware", 1, tmp_path / "o")


# -- interruption ------------------------------------------------------------------------------------
def test_sigterm_stops_the_workers_and_returns_promptly(tmp_path):
    out = tmp_path / "out"
    a, b = scenario(tmp_path, "alpha"), scenario(tmp_path, "beta")
    code = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(TESTS)!r})
        import test_batch
        from testbed.run import batch
        from testbed import cli
        batch.DEFAULT_RUNNER = test_batch.slow_runner
        cli.COMMANDS = {{"batch": cli.COMMANDS["batch"]}}
        sys.exit(cli.main(["batch", {a!r}, {b!r}, "--strategies", "aware,unaware", "--workers", "2", "--out", {str(out)!r}]))
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 30
        while len(list(out.glob("*/pid"))) < 2:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "workers did not start"
            time.sleep(0.1)
        pids = [int(p.read_text()) for p in out.glob("*/pid")]
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=10)
        took = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
    _, err = proc.communicate()
    assert rc == 130, err
    assert took < 6.0
    assert "interrupted" in err.decode()
    assert len(list(out.glob("*/torn-down"))) == 2  # each worker's run unwound its finally
    for pid in pids:
        assert not _alive(pid)
    data = json.loads((out / "results.json").read_text())
    assert data["interrupted"] is True and len(data["runs"]) == 4 and all(r["failed"] for r in data["runs"])


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead too
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except OSError:
        return False
