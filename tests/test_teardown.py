"""Teardown guarantees of a real run: signals to ``testbed up`` and ``testbed batch``, SIGKILL.

- SIGTERM (``kill PID``) and Ctrl-C (SIGINT to the whole process group, as a terminal sends
  it) tear the run down within 5 s: no process the run recorded in ``resources.json`` is
  still running, no ``tb-<run>-*`` namespace is left.
- SIGKILL of the harness: its children die with it (PDEATHSIG); only kernel objects remain,
  the next ``testbed up`` warns about them, and ``testbed clean`` removes exactly what the
  dead run recorded, leaving an unrelated ``tb-unrelated-*`` namespace and process alone.

Each test uses its own index of live runs (``TESTBED_STATE_DIR``), so it never sees or
cleans other runs on the machine, and signals only the processes it started.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from emulator_helpers import netns_or_skip, wait_for_step, write_paths, write_topology

from testbed import constants
from testbed.emu import kernel
from testbed.run import registry

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent
TEARDOWN_BOUND_S = 5.0


def _isolation(name: str) -> str:
    if name == "netns":
        netns_or_skip()
    return name


def _env(state: Path) -> dict[str, str]:
    return {**os.environ, registry.STATE_ENV: str(state), "PYTHONUNBUFFERED": "1"}


def _record(run_dir: Path) -> dict[str, Any]:
    return json.loads((run_dir / "resources.json").read_text())


def _same(pid: int, create_time: float | None) -> bool:
    now = registry.process_create_time(pid)
    return now is not None and create_time is not None and abs(now - create_time) <= 1.0


def _running(record: dict[str, Any]) -> list[dict[str, Any]]:
    return [p for p in record["pids"] if _same(p["pid"], p["create_time"])]


def _namespaces(run_id: str) -> set[str]:
    return {n for n in kernel.list_namespaces() if n.startswith(f"tb-{run_id}-")}


def _testbed(args: list[str], state: Path, **kw: Any) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "testbed", *args], cwd=REPO, env=_env(state),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True, **kw)


def _up(tmp_path: Path, isolation: str, state: Path, name: str = "run", max_steps: int = 60) -> subprocess.Popen:
    """A long ``testbed up`` (t1 never visited: it would run max_steps x 0.3 s)."""
    topo = write_topology(tmp_path / "chain.yaml", targets=[{"name": "t1", "pos": [2, 2]}], clock={"max_steps": max_steps})
    paths = write_paths(tmp_path / "paths.json", {"u1": [[8, 0]]})
    return _testbed(["up", str(topo), "--isolation", isolation, "--out", str(tmp_path / name), "--paths", str(paths)], state)



def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def _signal_and_time(proc: subprocess.Popen, sig: int, group: bool) -> float:
    """Send ``sig`` (to the whole group, as a terminal's Ctrl-C does); wall seconds until exit."""
    sent = time.monotonic()
    if group:
        os.killpg(proc.pid, sig)  # the group of the session this test started
    else:
        proc.send_signal(sig)
    proc.wait(timeout=30)
    return time.monotonic() - sent


SIGNALS = {"sigterm": (signal.SIGTERM, False), "ctrl-c": (signal.SIGINT, True)}


def _interrupt(proc: subprocess.Popen, how: str) -> str:
    """Signal the running command as ``how`` says; check it exits promptly with status 130
    and no traceback; its stderr."""
    try:
        took = _signal_and_time(proc, *SIGNALS[how])
        _, stderr = proc.communicate()
    finally:
        _stop(proc)
    print(f"teardown {how}: {took:.2f} s")
    assert took < TEARDOWN_BOUND_S, f"teardown took {took:.1f} s"
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    return stderr


@pytest.mark.parametrize("isolation", ["process", "netns"])
@pytest.mark.parametrize("how", sorted(SIGNALS))
def test_signal_to_up_tears_everything_down_within_5s(tmp_path, isolation, how):
    isolation = _isolation(isolation)
    state = tmp_path / "state"
    proc = _up(tmp_path, isolation, state)
    out = tmp_path / "run"
    try:
        wait_for_step(proc, 1)
        record = _record(out)
        assert {p["label"] for p in _running(record)} >= {"@zygote", "@broker", "base", "r1", "u1"}
    except BaseException:
        _stop(proc)
        raise
    stderr = _interrupt(proc, how)
    assert [line for line in stderr.splitlines() if line.startswith("testbed up:")] == ["testbed up: interrupted"]
    record = _record(out)
    assert _running(record) == []
    assert _namespaces(record["run_id"]) == set()
    assert record["closed"] is True and list(state.glob("*.json")) == []  # a clean teardown: no leftovers recorded


def _batch_scenario(tmp_path: Path) -> Path:
    """A mission with agents and long data phases that cannot end early: home is down from
    step 1 to step 25, so no picture reaches it before, and a batch run lasts long enough to
    be interrupted while a phase runs (a mission that could complete did so, on a fast
    machine, before the interrupt came)."""
    return write_topology(tmp_path / "chain.yaml", uavs=[{"name": "u1", "start": [0, 0]}],
                          clock={"step_seconds": 30.0, "max_steps": 30},
                          events=[{"step": 1, "fail": ["base"]}, {"step": 25, "recover": ["base"]}])


def _sigint_ignored() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # as a shell starts a background job


@pytest.mark.parametrize("how, isolation, ignored", [("sigterm", "netns", False), ("ctrl-c", "process", False),
                                                     ("ctrl-c", "process", True)])
def test_signal_to_batch_tears_the_running_mission_down_within_5s(tmp_path, how, isolation, ignored):
    # `ignored`: started with SIGINT ignored, Ctrl-C still stops the batch, as it stops `up`.
    isolation = _isolation(isolation)
    state = tmp_path / "state"
    out = tmp_path / "batch"
    proc = _testbed(["batch", str(_batch_scenario(tmp_path)), "--strategies", "aware", "--isolation", isolation,
                     "--out", str(out)], state, preexec_fn=_sigint_ignored if ignored else None)
    try:
        deadline = time.monotonic() + 60
        record: dict[str, Any] = {}
        while time.monotonic() < deadline:  # until the mission's nodes are up and its steps run
            found = list(out.glob(f"*/nodes/{constants.STEPPER}.jsonl"))
            if found:
                record = _record(found[0].parent.parent)
                if {"@broker", "base", "r1", "u1"} <= {p["label"] for p in _running(record)}:
                    break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.1)
        else:
            raise AssertionError("the batch's mission did not start")
        time.sleep(1.0)
    except BaseException:
        _stop(proc)
        raise
    _interrupt(proc, how)
    run_dir = Path(record["run_dir"])
    after = _record(run_dir)
    assert _running(after) == [] and _running(record) == []
    assert _namespaces(record["run_id"]) == set()
    assert after["closed"] is True and list(state.glob("*.json")) == []
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert len(rows) == 1 and rows[0]["failed"] and rows[0]["error"].startswith("interrupted")


@pytest.mark.parametrize("isolation", ["process", "netns"])
def test_sigkill_of_the_harness_then_clean_removes_exactly_what_it_recorded(tmp_path, isolation):
    isolation = _isolation(isolation)
    state = tmp_path / "state"
    unrelated_ns = f"tb-unrelated-{secrets.token_hex(4)}"
    unrelated_proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    proc = _up(tmp_path, isolation, state)
    out = tmp_path / "run"
    record: dict[str, Any] = {}
    try:
        if isolation == "netns":
            kernel.create_namespace(unrelated_ns)
        wait_for_step(proc, 1)
        record = _record(out)
        recorded_ns = {n["name"] for n in record["namespaces"] if not n["removed"]}
        assert recorded_ns == _namespaces(record["run_id"])
        assert len(recorded_ns) == (4 if isolation == "netns" else 0)  # air, base, r1, u1
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)

        # PDEATHSIG: the zygote dies with the harness, the broker and nodes with the zygote
        deadline = time.monotonic() + 10
        while _running(record) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _running(record) == [], "children outlived a SIGKILLed harness"
        assert _namespaces(record["run_id"]) == recorded_ns  # only kernel objects remain
        (dead,) = registry.leftovers(state)
        assert dead.run_id == record["run_id"]

        # the next run warns about them (and runs: a 2-step mission)
        nxt = _up(tmp_path, "process", state, name="next", max_steps=1)
        _, err = nxt.communicate(timeout=60)
        assert nxt.returncode == 1, err  # t1 is never photographed: mission failed
        assert "warning: 1 crashed run(s) left namespaces or processes; `testbed clean` removes them" in err

        clean = subprocess.run([sys.executable, "-m", "testbed", "clean"], cwd=REPO, env=_env(state),
                               capture_output=True, text=True, timeout=60)
        assert clean.returncode == 0, clean.stderr
        deleted = {line.split()[-1] for line in clean.stdout.splitlines() if line.strip().startswith("delete namespace")}
        assert deleted == recorded_ns
        veths = {line.split()[-1] for line in clean.stdout.splitlines() if line.strip().startswith("delete veth")}
        assert veths <= {v["name"] for v in record["veths"]}
        assert "kill pid" not in clean.stdout  # PDEATHSIG already took every process
        assert "cleaned 1 of 1 crashed run(s)" in clean.stdout
        assert _namespaces(record["run_id"]) == set()
        if isolation == "netns":
            assert unrelated_ns in kernel.list_namespaces()
        assert unrelated_proc.poll() is None
        assert registry.leftovers(state) == []
        assert _record(out)["closed"] is True
    finally:
        _stop(proc)
        for p in _running(record) if record else []:  # only this run's processes, if still them
            os.kill(p["pid"], signal.SIGKILL)
        for ns in _namespaces(record["run_id"]) if record else set():
            kernel.delete_namespace(ns)
        if isolation == "netns":
            kernel.delete_namespace(unrelated_ns)
        unrelated_proc.kill()
        unrelated_proc.wait()


def test_a_stop_signal_whose_interrupt_was_swallowed_still_stops_the_run(tmp_path, monkeypatch, capsys):
    """Python drops an exception raised while it runs a ``__del__`` or a callback ("Exception
    ignored in ..."); a SIGTERM landing there must still end the run, at the next step."""
    from testbed import cli
    from testbed.commands import up
    from testbed.run import mission

    monkeypatch.setenv(registry.STATE_ENV, str(tmp_path / "state"))
    topo = write_topology(tmp_path / "chain.yaml", targets=[{"name": "t1", "pos": [2, 2]}], clock={"max_steps": 30})
    paths = write_paths(tmp_path / "paths.json", {"u1": [[8, 0]]})
    real_run = mission.run
    steps: list[int] = []

    def run(*args, **kwargs):
        on_step = args[6]

        def wrapped(rec, out):
            steps.append(rec.step)
            if rec.step == 1:
                try:  # the handler's KeyboardInterrupt, lost as in a __del__
                    up._terminate(signal.SIGTERM, None)
                except KeyboardInterrupt:
                    pass
            on_step(rec, out)
        return real_run(*args[:6], wrapped, **kwargs)

    monkeypatch.setattr(mission, "run", run)
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    code = cli.main(["up", str(topo), "--isolation", "process", "--out", str(tmp_path / "run"), "--paths", str(paths), "-q"])
    assert code == 130 and "testbed up: interrupted" in capsys.readouterr().err
    assert steps == [0, 1]  # stopped in step 1's own progress callback, not at the end of the mission
    record = _record(tmp_path / "run")
    assert _running(record) == [] and record["closed"] is True
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before  # handlers restored


_IDLE_WORKER = """
import os, signal, time
from concurrent.futures import ProcessPoolExecutor
import multiprocessing
from testbed.run.runs import _worker_init

if __name__ == "__main__":
    pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init)
    pid = pool.submit(os.getpid).result()  # its run is over: the worker waits for the next
    (proc,) = pool._processes.values()
    os.kill(pid, signal.SIGTERM)
    proc.join(10)
    # The pool's own thread may reap the worker first; its status then reaches proc a moment later.
    waited = time.monotonic()
    while proc.exitcode is None and time.monotonic() - waited < 10:
        time.sleep(0.05)
    print("exitcode", proc.exitcode)
    pool.shutdown(wait=False, cancel_futures=True)
"""


@pytest.mark.parametrize("attempt", range(5))  # the race it had needs a few tries to show
def test_a_batch_worker_stopped_between_runs_ends_at_once_and_quietly(tmp_path, attempt):
    # The batch stops its workers with SIGTERM. An idle worker used to raise
    # KeyboardInterrupt inside the pool's loop and print its traceback, or, when the signal
    # came just before its blocking read of the pool's pipe, go on waiting for work.
    script = tmp_path / "idle_worker.py"
    script.write_text(_IDLE_WORKER)
    env = {**os.environ, "PYTHONPATH": str(REPO)}  # this checkout's code, not an installed one
    done = subprocess.run([sys.executable, str(script)], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=60)
    assert f"exitcode {-signal.SIGTERM}" in done.stdout, (done.stdout, done.stderr)
    assert "Traceback" not in done.stderr, done.stderr


def test_a_stop_signal_during_a_runs_teardown_lets_it_finish(monkeypatch):
    # A batch worker's SIGTERM becomes KeyboardInterrupt while its run executes, but not
    # once the run's harness is tearing down: raised there, it cut the teardown short and
    # left the run's namespaces behind.
    from testbed.run import harness, runs

    monkeypatch.setattr(runs, "_worker_pid", os.getpid())
    monkeypatch.setattr(runs, "_stopping", False)
    monkeypatch.setattr(harness, "_closing", 1)
    runs._raise_interrupt(signal.SIGTERM, None)  # no exception: the teardown goes on
    assert runs._stopping  # and this worker starts no further run
    monkeypatch.setattr(runs, "_stopping", False)
    monkeypatch.setattr(harness, "_closing", 0)
    with pytest.raises(KeyboardInterrupt):
        runs._raise_interrupt(signal.SIGTERM, None)


def test_a_harness_says_it_is_closing_while_it_tears_down():
    from contextlib import ExitStack
    from types import SimpleNamespace

    from testbed.run import harness

    seen: list[bool] = []
    stack = ExitStack()
    stack.callback(lambda: seen.append(harness.closing()))
    assert not harness.closing()
    harness.Harness._close(SimpleNamespace(_stack=stack))  # type: ignore[arg-type]
    assert seen == [True] and not harness.closing()
