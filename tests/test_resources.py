"""The registry of a run's resources: files, index of live runs, leftovers, pid-reuse safety."""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from testbed.errors import RunError
from testbed.run import registry


@pytest.fixture
def state(tmp_path, monkeypatch) -> Path:
    path = tmp_path / "state"
    monkeypatch.setenv(registry.STATE_ENV, str(path))
    return path


def _sleeper() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])


def _dead_harness_record(tmp_path: Path, state: Path, body: str = "") -> str:
    """A child process creates a registry, records what ``body`` says, and dies without closing."""
    run_id = secrets.token_hex(3)
    code = textwrap.dedent(f"""
        import os, sys
        from testbed.run import registry
        reg = registry.Registry(sys.argv[1], sys.argv[2])
        {body}
        os._exit(0)
    """)
    env = {**os.environ, registry.STATE_ENV: str(state)}
    subprocess.run([sys.executable, "-c", code, str(tmp_path / f"run-{run_id}"), run_id], check=True, env=env,
                   cwd=Path(__file__).resolve().parent.parent)
    return run_id


def test_state_dir_is_overridable(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv(registry.STATE_ENV, str(tmp_path / "x"))
    assert registry.state_dir() == tmp_path / "x"
    monkeypatch.delenv(registry.STATE_ENV)
    expected = Path("/run/uav-testbed") if os.geteuid() == 0 else None
    if expected is not None:
        assert registry.state_dir() == expected


def test_registry_writes_both_files_and_close_drops_the_index_entry(tmp_path, state) -> None:
    run_id = secrets.token_hex(3)
    reg = registry.Registry(tmp_path / "run", run_id)
    reg.add_namespace(f"tb-{run_id}-air")
    reg.add_namespace(f"tb-{run_id}-air")  # recorded once
    reg.add_veth(f"tb{run_id}a0", f"tb-{run_id}-air")
    reg.add_pid(os.getpid(), "me")
    reg.add_pid(os.getpid(), "again")
    on_disk = json.loads((tmp_path / "run" / "resources.json").read_text())
    assert on_disk == json.loads((state / f"{run_id}.json").read_text())
    assert [n["name"] for n in on_disk["namespaces"]] == [f"tb-{run_id}-air"]
    assert on_disk["veths"] == [{"name": f"tb{run_id}a0", "namespace": f"tb-{run_id}-air", "removed": False}]
    assert len(on_disk["pids"]) == 1 and on_disk["pids"][0]["label"] == "again" and on_disk["pids"][0]["create_time"] == registry.process_create_time(os.getpid())
    assert on_disk["harness"]["pid"] == os.getpid()
    reg.remove_namespace(f"tb-{run_id}-air")
    assert json.loads(reg.path.read_text())["namespaces"][0]["removed"] is True
    assert [r.run_id for r in registry.records()] == [run_id]
    assert registry.leftovers() == []  # our own harness is alive
    reg.close()
    assert not (state / f"{run_id}.json").exists()
    assert json.loads(reg.path.read_text())["closed"] is True
    assert not [p for p in (tmp_path / "run").iterdir() if p.name.startswith(".")]  # no temp files left


def test_planned_and_batch_removals_take_one_write_each(tmp_path, state) -> None:
    run_id = secrets.token_hex(3)
    with registry.Registry(tmp_path / "run", run_id) as reg:
        reg.add_planned([f"tb-{run_id}-air", f"tb-{run_id}-a"], [(f"tb{run_id}a0", f"tb-{run_id}-air")])
        (record,) = registry.records()
        assert [n.name for n in record.namespaces] == [f"tb-{run_id}-air", f"tb-{run_id}-a"]
        reg.remove_many(namespaces=[f"tb-{run_id}-a"], veths=[f"tb{run_id}a0"])
        (record,) = registry.records()
        namespaces, veths, pids = record.live()
        assert [n.name for n in namespaces] == [f"tb-{run_id}-air"] and veths == [] and pids == []
        with pytest.raises(ValueError):
            reg.add_planned(["../escape"])


def test_a_run_id_cannot_be_claimed_twice(tmp_path, state) -> None:
    run_id = secrets.token_hex(3)
    with registry.Registry(tmp_path / "a", run_id):
        with pytest.raises(RunError):
            registry.Registry(tmp_path / "b", run_id)
    with pytest.raises(RunError):
        registry.Registry(tmp_path / "c", "NOT-HEX")


def test_a_dead_harness_is_a_leftover(tmp_path, state) -> None:
    run_id = _dead_harness_record(tmp_path, state, "reg.add_namespace('tb-%s-air' % sys.argv[2])")
    (found,) = registry.leftovers()
    assert found.run_id == run_id and not found.harness_alive()
    assert [n.name for n in found.namespaces] == [f"tb-{run_id}-air"]


def test_clean_kills_recorded_pids_only_while_pid_and_start_time_match(tmp_path, state) -> None:
    ours, reused, unrelated = _sleeper(), _sleeper(), _sleeper()
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    try:
        true_time = registry.process_create_time(ours.pid)
        body = (f"reg.add_pid({ours.pid}, 'ours'); "
                f"reg.add_pid({reused.pid}, 'recycled', create_time={registry.process_create_time(reused.pid) - 100}); "
                f"reg.add_pid({gone.pid}, 'gone', create_time={true_time})")
        _dead_harness_record(tmp_path, state, body)
        (record,) = registry.leftovers()
        dry = registry.clean(record, dry_run=True)
        assert [p.pid for p in dry.killed] == [ours.pid] and ours.poll() is None
        report = registry.clean(record, term_timeout=5)
        assert [p.pid for p in report.killed] == [ours.pid]
        assert [p.pid for p in report.reused_pids] == [reused.pid]
        assert [p.pid for p in report.gone_pids] == [gone.pid]
        assert ours.wait(timeout=5) == -15  # SIGTERM was enough
        assert reused.poll() is None and unrelated.poll() is None  # a recycled pid is never killed
        assert registry.leftovers() == []  # the index entry is gone
        assert any("left alone" in line for line in report.lines())
    finally:
        for proc in (ours, reused, unrelated):
            proc.kill()
            proc.wait()


def test_clean_uses_sigkill_when_sigterm_is_ignored(tmp_path, state) -> None:
    stubborn = subprocess.Popen([sys.executable, "-c", "import signal, time, sys\n"
                                 "signal.signal(signal.SIGTERM, signal.SIG_IGN)\nprint('ready', flush=True)\n"
                                 "time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert stubborn.stdout.readline().strip() == "ready"
        _dead_harness_record(tmp_path, state, f"reg.add_pid({stubborn.pid}, 'stubborn')")
        (record,) = registry.leftovers()
        registry.clean(record, term_timeout=0.3)
        assert stubborn.wait(timeout=5) == -9
    finally:
        stubborn.kill()
        stubborn.wait()


def test_clean_refuses_a_live_run(tmp_path, state) -> None:
    with registry.Registry(tmp_path / "run", secrets.token_hex(3)):
        (record,) = registry.records()
        with pytest.raises(RunError, match="still running"):
            registry.clean(record)


def test_unreadable_index_entries_are_skipped(tmp_path, state) -> None:
    state.mkdir(parents=True)
    (state / "abcdef.json").write_text("{not json")
    (state / "123456.json").write_text(json.dumps({"version": 1, "run_id": "123456"}))
    (state / "654321.json").write_text("")
    assert registry.records() == []


@pytest.mark.parametrize("bad", [
    [], {"version": 2}, {"version": 1, "run_id": "../../x"},
    {"version": 1, "run_id": "abcdef", "run_dir": "/x", "harness": {"pid": True, "create_time": None},
     "created_at": 0, "namespaces": [], "veths": [], "pids": []},
    {"version": 1, "run_id": "abcdef", "run_dir": "/x", "harness": {"pid": 5, "create_time": None},
     "created_at": 0, "namespaces": [{"name": "../etc", "removed": False}], "veths": [], "pids": []},
])
def test_malformed_records_raise_value_error(bad) -> None:
    with pytest.raises(ValueError):
        registry.RunRecord.from_json(bad)
