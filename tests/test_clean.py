"""``testbed clean`` after a SIGKILLed harness: removes exactly what it recorded, nothing else."""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from testbed import cli
from testbed.emu import kernel
from testbed.run import registry

REPO = Path(__file__).resolve().parent.parent

# A stand-in for a harness: builds a run's network, starts a sleeping child in a node
# namespace and one outside any namespace, reports their pids, then waits to be killed.
HARNESS = textwrap.dedent("""
    import subprocess, sys, time
    from testbed.emu import kernel
    from testbed.run import registry
    run_dir, run_id = sys.argv[1], sys.argv[2]
    reg = registry.Registry(run_dir, run_id)
    net = kernel.RunNetwork(run_id, ["home", "r1", "u1"], reg).__enter__()
    inside = net.spawn(net.namespace("r1"), [sys.executable, "-c", "import time; time.sleep(120)"])
    outside = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    reg.add_pid(outside.pid, "outside")
    print(inside.pid, outside.pid, flush=True)
    time.sleep(120)
""")


@pytest.fixture
def state(tmp_path, monkeypatch) -> Path:
    path = tmp_path / "state"
    monkeypatch.setenv(registry.STATE_ENV, str(path))
    return path


def test_clean_with_nothing_recorded(state, capsys) -> None:
    assert cli.main(["clean"]) == 0
    assert "nothing to clean" in capsys.readouterr().out
    assert cli.main(["clean", "--dry-run"]) == 0


def _alive(pid: int) -> bool:
    return registry.process_create_time(pid) is not None


@pytest.mark.netns
def test_clean_after_sigkill_removes_exactly_what_the_run_recorded(tmp_path, state, capsys) -> None:
    if os.geteuid() != 0:
        pytest.skip("needs root for network namespaces")
    ok, why = kernel.netns_available()
    if not ok:
        pytest.skip(f"network namespaces unavailable: {why}")
    run_id = secrets.token_hex(3)
    ours = {f"tb-{run_id}-{n}" for n in (kernel.AIR, "home", "r1", "u1")}
    unrelated_ns = f"tb-unrelated-{secrets.token_hex(4)}"
    unrelated_proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    harness = subprocess.Popen([sys.executable, "-c", HARNESS, str(tmp_path / "run"), run_id], cwd=REPO,
                               stdout=subprocess.PIPE, text=True, env={**os.environ, registry.STATE_ENV: str(state)})
    pids: list[int] = []
    started: dict[int, float | None] = {}
    try:
        kernel.create_namespace(unrelated_ns)
        line = harness.stdout.readline()
        assert line, "the harness stand-in did not start"
        pids = [int(p) for p in line.split()]
        started = {pid: registry.process_create_time(pid) for pid in pids}
        harness.send_signal(signal.SIGKILL)
        harness.wait(timeout=10)

        # the SIGKILL left everything behind, and the records say so
        assert ours <= set(kernel.list_namespaces())
        assert all(_alive(pid) for pid in pids)
        (record,) = registry.leftovers()
        assert record.run_id == run_id
        assert {n.name for n in record.namespaces} == ours
        assert {p.pid for p in record.pids} == set(pids)

        assert cli.main(["clean", "--dry-run"]) == 0
        assert ours <= set(kernel.list_namespaces())  # a dry run removes nothing
        assert f"would delete namespace tb-{run_id}-{kernel.AIR}" in capsys.readouterr().out

        assert cli.main(["clean"]) == 0
        out = capsys.readouterr().out
        for ns in ours:
            assert f"delete namespace {ns}" in out
        for pid in pids:
            assert f"kill pid {pid}" in out
        assert not ours & set(kernel.list_namespaces())
        assert not any(_alive(pid) for pid in pids)
        assert unrelated_ns in kernel.list_namespaces()  # nothing else was touched
        assert unrelated_proc.poll() is None
        assert registry.leftovers() == []
        assert cli.main(["clean"]) == 0 and "nothing to clean" in capsys.readouterr().out
    finally:
        if harness.poll() is None:
            harness.kill()
            harness.wait()
        for pid, created in started.items():  # only the stand-in's children, if still them
            if created is not None and registry.process_create_time(pid) == created:
                os.kill(pid, signal.SIGKILL)
        for ns in ours | {unrelated_ns}:
            kernel.delete_namespace(ns)
        unrelated_proc.kill()
        unrelated_proc.wait()
