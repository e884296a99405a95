"""testbed batch --cluster: a real Dask scheduler and two workers, started here on loopback.

The cluster batch must give the local batch's rows and the same node event logs (lockstep
runs are a function of scenario, strategy and seed), a worker killed mid-batch must lose no
run, and a damaged archive is fetched again. Every process started here is stopped, also
on failure (:func:`dask_cluster`).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import pytest
import yaml

pytest.importorskip("distributed", reason="the cluster tests need Dask's distributed (pip install '.[test]')")

import cluster_runners  # noqa: E402
from emulator_helpers import netns_or_skip  # noqa: E402

from testbed.emu.eventlog import comparable, read  # noqa: E402
from testbed.errors import InputError  # noqa: E402
from testbed.model import generate  # noqa: E402
from testbed.run import batch, cluster, remote  # noqa: E402

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
START_TIMEOUT_S = 90.0
STOP_GRACE_S = 10.0


class DaskCluster:
    def __init__(self, root: Path, code: Path = REPO) -> None:
        """``code``: the checkout the scheduler and workers import this package from."""
        self.root = root
        self.procs: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []
        self.address = ""
        self.env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(code), str(TESTS), os.environ.get("PYTHONPATH", "")]),
                    "TESTBED_STATE_DIR": str(root / "state"), "PIDS_DIR": str(root / "pids"),
                    "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "5"}
        (root / "pids").mkdir(parents=True)

    def _start(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.root / f"{name}.log", "wb")
        proc = subprocess.Popen(argv, env=self.env, stdout=log, stderr=log, stdin=subprocess.DEVNULL,
                                start_new_session=True, cwd=self.root)  # its own group: killed whole
        log.close()
        self.procs.append(proc)
        return proc

    def start(self, workers: int = 2, unprivileged: int = 0) -> None:
        """The scheduler and ``workers`` workers named w0, w1, ...; the last ``unprivileged``
        of them in a new user namespace, where they are not root (no netns: process isolation)."""
        sched = self.root / "scheduler.json"
        self._start("scheduler", [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                  "--port", "0", "--no-dashboard", "--scheduler-file", str(sched)])
        for i in range(workers):
            prefix = ["unshare", "--user"] if i >= workers - unprivileged else []
            self.workers.append(self._start(f"worker{i}", [
                *prefix, sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(sched),
                "--host", "127.0.0.1", "--nthreads", "1", "--no-dashboard", "--name", f"w{i}",
                "--local-directory", str(self.root / f"w{i}")]))
        deadline = time.monotonic() + START_TIMEOUT_S
        while not sched.is_file() or not json.loads(sched.read_text() or "{}").get("address"):
            assert all(p.poll() is None for p in self.procs), self.logs()
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.2)
        self.address = json.loads(sched.read_text())["address"]
        assert self.address.startswith("tcp://127.0.0.1:")
        if workers:
            from distributed import Client

            with Client(self.address, timeout=START_TIMEOUT_S, set_as_default=False) as client:
                client.wait_for_workers(workers, timeout=START_TIMEOUT_S)

    def kill_group(self, proc: subprocess.Popen, sig: int = signal.SIGKILL) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, sig)

    def stop(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                self.kill_group(p, signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for p in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(max(0.1, deadline - time.monotonic()))
        for p in self.procs:
            self.kill_group(p)  # the group: also a run's process the worker left
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(5)

    def logs(self) -> str:
        return "\n".join(f"== {f.name}\n{f.read_text(errors='replace')[-2000:]}" for f in sorted(self.root.glob("*.log")))


@contextlib.contextmanager
def _started(root: Path, workers: int, unprivileged: int = 0, code: Path = REPO) -> Iterator[DaskCluster]:
    c = DaskCluster(root, code)
    try:
        c.start(workers, unprivileged)
        yield c
    finally:
        c.stop()
        _clean_leftovers(root / "state")


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[DaskCluster]:
    with _started(tmp_path / "dask", 2) as c:
        yield c


def _clean_leftovers(state: Path) -> None:
    """What a killed worker's run recorded and could not remove (namespaces, processes)."""
    if not state.is_dir():
        return
    from testbed.run import registry

    old = os.environ.get(registry.STATE_ENV)
    os.environ[registry.STATE_ENV] = str(state)
    try:
        for record in registry.leftovers():
            registry.clean(record)
    finally:
        if old is None:
            os.environ.pop(registry.STATE_ENV, None)
        else:
            os.environ[registry.STATE_ENV] = old


def _scenarios(tmp_path: Path) -> list[str]:
    """Two small scenarios: the generator's smallest class with a fault, and a one-UAV one."""
    params = generate.Params(uavs=2, targets=2, relays=1, width=6, height=6, range=3.0, faults=1)
    (data,), _ = generate.generate(params, 1, seed=5)
    a = tmp_path / "gen.yaml"
    a.write_text(yaml.safe_dump(data, sort_keys=False))
    b = tmp_path / "solo.yaml"
    b.write_text(yaml.safe_dump({
        "name": "solo", "seed": 2, "map": {"width": 4, "height": 4}, "radio": {"range": 3},
        "home": {"name": "base", "pos": [0, 0]}, "uavs": [{"name": "u1"}], "targets": [{"name": "t1", "pos": [4, 4]}],
    }, sort_keys=False))
    return [str(a), str(b)]


def _rows(rows: list[dict]) -> list[dict]:
    return [{**r, "run_dir": Path(r["run_dir"]).name, "wall_seconds": None} for r in rows]


def _logs(out: Path) -> dict[str, dict[str, list[dict]]]:
    return {run.name: {p.stem: [comparable(e) for e in read(p)] for p in sorted((run / "nodes").glob("*.jsonl"))}
            for run in sorted(out.iterdir()) if run.is_dir()}


def _results(out: Path) -> dict[str, dict]:
    keep = ("failed", "mission_length", "total_staleness", "targets", "tracks", "planned_mission_length",
            "planned_total_staleness", "crashed", "briefed", "isolation")
    return {run.name: {k: json.loads((run / "results.json").read_text()).get(k) for k in keep}
            for run in sorted(out.iterdir()) if run.is_dir()}


# -- the tests ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_cluster_batch_equals_the_local_batch(tmp_path):
    """Real missions on a root worker (netns) and an unprivileged one (process isolation)."""
    netns_or_skip()
    files = _scenarios(tmp_path)
    local = batch.run_batch(files, "aware,unaware", 1, workers=2, out=tmp_path / "local", plots=False)
    seen: list[tuple[int, int, int]] = []
    with _started(tmp_path / "dask", 2, unprivileged=1) as dask_cluster:
        remote_ = batch.run_batch(files, "aware,unaware", 1, out=tmp_path / "cluster", cluster=dask_cluster.address,
                                  on_state=lambda *s: seen.append(s))
        names = _workers(dask_cluster.address)
    assert not local.failed, local.rows
    assert {r["isolation"] for r in local.rows} == {"netns"}
    drop = lambda rows: [{k: v for k, v in r.items() if k != "isolation"} for r in _rows(rows)]
    assert drop(remote_.rows) == drop(local.rows)
    record = json.loads((tmp_path / "cluster" / "cluster.json").read_text())
    ran_on = {r["run_dir"]: names[r["worker"]] for r in record["runs"]}  # every worker is one of ours
    expected = {"w0": "netns", "w1": "process"}  # w1 is not root: namespaces are not allowed there
    assert {Path(r["run_dir"]).name: r["isolation"] for r in remote_.rows} == {k: expected[w] for k, w in ran_on.items()}
    assert set(ran_on.values()) == {"w0", "w1"}, ran_on  # four runs, two idle workers: both took some
    no_iso = lambda res: {k: {f: v for f, v in r.items() if f != "isolation"} for k, r in res.items()}
    assert no_iso(_results(tmp_path / "cluster")) == no_iso(_results(tmp_path / "local"))
    logs = _logs(tmp_path / "cluster")
    assert logs == _logs(tmp_path / "local")  # the same events in every node, in either isolation
    nodes = {"solo": {"base", "u1"}, "g5-0000-u2t2r1-6x6-f1": {"base", "u1", "u2", "r1"}}
    for run, logged in logs.items():
        scenario = run.rsplit("-", 2)[0]
        assert nodes[scenario] <= set(logged) and all(logged[n] for n in nodes[scenario]), (run, sorted(logged))
    assert all(r["attempts"] == 1 and len(r["sha256"]) == 64 and r["bytes"] > 0 for r in record["runs"])
    assert seen[-1] == (4, 0, 0) and max(s[1] for s in seen) >= 1  # done, running, failed
    for name in ("summary.json", "summary.csv", "gains-unaware.png", "staleness-aware-unaware.png"):
        assert (tmp_path / "cluster" / name).is_file()
    assert not [p for p in (tmp_path / "cluster").iterdir() if p.name.startswith(".")]  # no partial unpack left


def _workers(address: str) -> dict[str, str]:
    """Every worker's address -> its name."""
    from distributed import Client

    with Client(address, set_as_default=False) as client:
        return {a: w["name"] for a, w in client.scheduler_info()["workers"].items()}


def _solo(tmp_path: Path, n: int) -> list[str]:
    paths = []
    for i in range(n):
        p = tmp_path / f"s{i}.yaml"
        p.write_text(yaml.safe_dump({
            "name": f"s{i}", "seed": i, "map": {"width": 4, "height": 4}, "radio": {"range": 3},
            "home": {"name": "base", "pos": [0, 0]}, "uavs": [{"name": "u1"}], "targets": [{"name": "t1", "pos": [4, 4]}],
        }))
        paths.append(str(p))
    return paths


def test_a_worker_killed_mid_batch_loses_no_run(tmp_path, dask_cluster):
    files = _solo(tmp_path, 4)
    pids = tmp_path / "dask" / "pids"
    killed: list[int] = []

    def kill_one(done: int, running: int, failed: int) -> None:
        if killed or running < 2:  # both workers busy: kill the one running the earliest started run
            return
        for f in sorted(pids.iterdir(), key=lambda p: p.stat().st_mtime):
            try:
                group = os.getpgid(int(f.read_text()))
            except (ProcessLookupError, ValueError):
                continue  # that run has finished
            victim = next((w for w in dask_cluster.workers if w.pid == group), None)
            if victim is not None:
                dask_cluster.kill_group(victim)
                killed.append(victim.pid)
                return

    result = batch.run_batch(files, "aware,unaware", 1, out=tmp_path / "cluster", cluster=dask_cluster.address,
                             runner=cluster_runners.slow_runner, on_state=kill_one, plots=False)
    assert killed, "no worker was killed: the test did not test anything"
    local = batch.run_batch(files, "aware,unaware", 1, workers=0, out=tmp_path / "local",
                            runner=cluster_runners.slow_runner, plots=False)
    assert not result.failed, [r["error"] for r in result.rows]
    assert _rows(result.rows) == _rows(local.rows)
    assert _logs(tmp_path / "cluster") == _logs(tmp_path / "local")
    record = json.loads((tmp_path / "cluster" / "cluster.json").read_text())
    retried = [r for r in record["runs"] if len(r["started_on"]) > 1]
    assert retried and all(r["worker"] != r["started_on"][0] for r in retried)  # finished elsewhere


def test_a_damaged_archive_is_fetched_again(tmp_path, dask_cluster, monkeypatch):
    real, calls = remote.sha256, []

    def damaged_once(data: bytes) -> str:  # the submitter's check sees the first archive as damaged
        calls.append(1)
        return "0" * 64 if len(calls) == 1 else real(data)

    monkeypatch.setattr(cluster.remote, "sha256", damaged_once)
    result = batch.run_batch(_solo(tmp_path, 1), "aware", 1, out=tmp_path / "o", cluster=dask_cluster.address,
                             runner=cluster_runners.slow_runner, plots=False)
    assert not result.failed
    (run,) = json.loads((tmp_path / "o" / "cluster.json").read_text())["runs"]
    assert run["attempts"] == 2
    assert (tmp_path / "o" / "s0-aware-r1" / "results.json").is_file()


def test_no_scheduler_is_bad_input_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(InputError, match="no Dask scheduler answers"):
        batch.run_batch(_solo(tmp_path, 1), "aware", 1, out=tmp_path / "o", cluster="tcp://127.0.0.1:9",
                        runner=cluster_runners.slow_runner)
    assert not (tmp_path / "o").exists()


def test_an_archive_is_unpacked_whole_or_not_at_all(tmp_path):
    run = tmp_path / "src" / "alpha-aware-r1"
    (run / "nodes").mkdir(parents=True)
    (run / "nodes" / "base.jsonl").write_text("{}\n")
    out = tmp_path / "out"
    out.mkdir()
    cluster.unpack(remote.pack(run), out / "alpha-aware-r1", out)
    assert (out / "alpha-aware-r1" / "nodes" / "base.jsonl").read_text() == "{}\n"
    with pytest.raises(Exception, match="not this run directory"):
        cluster.unpack(remote.pack(run), out / "beta-aware-r1", out)
    assert sorted(p.name for p in out.iterdir()) == ["alpha-aware-r1"]  # nothing half-written


@pytest.mark.parametrize("address, says", [
    ("tcp://127.0.0.1:9", "no Dask scheduler answers there (Connection refused)"),
    ("127.0.0.1", "not a scheduler address"),
    ("tcp://127.0.0.1:port", "not a scheduler address"),
    ("bogus://127.0.0.1:8786", "unknown protocol 'bogus'"),
])
def test_a_bad_cluster_address_is_one_line_and_exit_2(tmp_path, address, says):
    (topo,) = _solo(tmp_path, 1)
    proc = subprocess.run([sys.executable, "-m", "testbed", "batch", topo, "--out", str(tmp_path / "o"),
                           "--cluster", address], capture_output=True, text=True, cwd=REPO, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("testbed batch:")]
    assert len(lines) == 1 and says in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists()


def test_a_scheduler_without_workers_is_bad_input(tmp_path, monkeypatch):
    monkeypatch.setattr(cluster, "WORKER_WAIT_S", 1.0)
    with _started(tmp_path / "dask", 0) as c:
        with pytest.raises(InputError, match="no worker joined that scheduler"):
            batch.run_batch(_solo(tmp_path, 1), "aware", 1, out=tmp_path / "o", cluster=c.address,
                            runner=cluster_runners.slow_runner)
    assert not (tmp_path / "o").exists()


def _copy_of_the_code(dest: Path, change: str | None = None) -> Path:
    """This checkout's packages under ``dest``; ``change``: one of their files, edited there."""
    import shutil

    for name in remote.PACKAGES:
        shutil.copytree(REPO / name, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
    if change is not None:
        with open(dest / change, "a") as f:
            f.write("\n% a line the submitter does not have\n")
    return dest


@pytest.mark.parametrize("change, says", [
    (None, None),  # the same code elsewhere on disk: accepted
    ("asp/planner.lp", "runs other code than this machine"),
])
def test_workers_are_checked_for_this_code_before_the_batch(tmp_path, change, says):
    code = _copy_of_the_code(tmp_path / "code", change)
    with _started(tmp_path / "dask", 1, code=code) as c:
        specs = _solo(tmp_path, 1)
        if says is None:
            result = batch.run_batch(specs, "aware", 1, out=tmp_path / "o", cluster=c.address,
                                     runner=cluster_runners.slow_runner, plots=False)
            assert not result.failed
            return
        with pytest.raises(InputError, match=says) as err:
            batch.run_batch(specs, "aware", 1, out=tmp_path / "o", cluster=c.address,
                            runner=cluster_runners.slow_runner, plots=False)
    assert "worker tcp://127.0.0.1:" in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "o").exists()  # nothing submitted, nothing written


def test_a_worker_without_the_package_is_named_before_the_batch(tmp_path):
    shadow = tmp_path / "shadow" / "testbed"  # first on the workers' path: this package cannot be imported
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("raise ImportError('testbed is not installed on this worker')\n")
    with _started(tmp_path / "dask", 1, code=shadow.parent) as c:
        with pytest.raises(InputError, match="cannot run this package") as err:
            batch.run_batch(_solo(tmp_path, 1), "aware", 1, out=tmp_path / "o", cluster=c.address,
                            runner=cluster_runners.slow_runner, plots=False)
    assert "pip install" in str(err.value)
    assert not (tmp_path / "o").exists()


def test_worker_problems_name_each_worker_that_differs():
    good = {"fingerprint": "a" * 64, "package": "/x"}
    assert cluster.worker_problems({"tcp://h:1": good}, "a" * 64) == []
    problems = cluster.worker_problems({"tcp://h:1": good, "tcp://h:2": {"fingerprint": "b" * 64, "package": "/y"},
                                        "tcp://h:3": ModuleNotFoundError("No module named\n'testbed'")}, "a" * 64)
    assert len(problems) == 2
    assert problems[0].startswith("worker tcp://h:2 runs other code") and "bbbbbbbbbbbb at /y" in problems[0]
    assert problems[1].startswith("worker tcp://h:3 cannot run this package") and "No module named 'testbed'" in problems[1]


def test_a_task_on_other_code_refuses_to_run(monkeypatch):
    monkeypatch.setattr(remote, "code_fingerprint", lambda: "b" * 64)

    class Worker:
        address = "tcp://h:1"
    import distributed

    monkeypatch.setattr(distributed, "get_worker", lambda: Worker())
    with pytest.raises(remote.TaskError, match="runs other code than the submitter"):
        remote.run_task(None, b"", None, "batch", 1, fingerprint="a" * 64)


def test_the_code_fingerprint_follows_every_source_file(tmp_path, monkeypatch):
    code = _copy_of_the_code(tmp_path / "code")
    first = remote.code_fingerprint()
    monkeypatch.syspath_prepend(str(code))
    for name in list(sys.modules):
        if name.split(".")[0] in remote.PACKAGES:
            monkeypatch.delitem(sys.modules, name)
    import importlib

    fresh = importlib.import_module("testbed.run.remote")
    assert fresh.code_fingerprint() == first  # the same sources elsewhere on disk
    (code / "asp" / "domain.lp").write_text((code / "asp" / "domain.lp").read_text() + "% changed\n")
    assert fresh.code_fingerprint() != first


def test_the_sweep_runs_on_the_cluster(tmp_path, dask_cluster, monkeypatch, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("sweep", REPO / "scripts" / "sweep.py")
    sweep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sweep)
    monkeypatch.setattr(batch, "DEFAULT_RUNNER", cluster_runners.slow_runner)  # the figures are not the point here
    rc = sweep.main(["--per-class", "1", "--cluster", dask_cluster.address, "--out", str(tmp_path / "sw"), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    fig = out["figures"]
    assert (fig["scenarios"], fig["runs"], fig["failed_runs"], fig["cluster"]) == (5, 10, 0, dask_cluster.address)
    groups = {g["group"] for g in out["summary"]["gains"]}
    assert groups == {c.label() for c in sweep.CLASSES} | {"all"}
    record = json.loads((tmp_path / "sw" / "batch" / "cluster.json").read_text())
    assert len(record["runs"]) == 10 and {r["worker"] for r in record["runs"]} <= set(_workers(dask_cluster.address))
    assert "| all | 5 | 5 |" in sweep.markdown(out["summary"])
    table = (tmp_path / "sw" / "table.md").read_text()
    assert "| all | 5 | 5 |" in table and "10 runs" in table
    assert json.loads((tmp_path / "sw" / "sweep.json").read_text())["figures"] == fig
    (tmp_path / "sw" / "table.md").unlink()
    assert sweep.main(["--summarize", str(tmp_path / "sw")]) == 0  # the statistics again, nothing run
    assert (tmp_path / "sw" / "table.md").read_text() == table
    assert sweep.main(["--summarize", str(tmp_path / "nothing")]) == 2
    docs = tmp_path / "docs"  # the documentation's copy: the table, summaries and figures as sweep-*
    assert sweep.main(["--summarize", str(tmp_path / "sw"), "--docs", str(docs)]) == 0
    assert sorted(p.name for p in docs.iterdir()) == sorted(sweep.DOCS_FILES.values())
    assert (docs / "sweep-table.md").read_text() == table
    assert (docs / "sweep-summary.json").read_bytes() == (tmp_path / "sw" / "batch" / "summary.json").read_bytes()


@pytest.mark.slow
def test_the_cli_runs_a_batch_on_the_cluster(tmp_path, dask_cluster):
    (topo,) = _solo(tmp_path, 1)
    out = tmp_path / "o"
    proc = subprocess.run([sys.executable, "-m", "testbed", "batch", topo, "--out", str(out), "--cluster",
                           dask_cluster.address], capture_output=True, text=True, cwd=REPO, timeout=600,
                          env={**os.environ, "PYTHONPATH": str(REPO), "COLUMNS": "200"})
    assert proc.returncode == 0, proc.stderr
    assert "2/2" in proc.stderr and "running 0, failed 0" in proc.stderr, proc.stderr  # done, running, failed
    rows = batch.read_results(out / "results.json")
    assert [(r["strategy"], r["failed"]) for r in rows] == [("aware", False), ("unaware", False)]
    for r in rows:
        assert json.loads((Path(r["run_dir"]) / "results.json").read_text())["mission_length"] == r["mission_length"]
    assert {r["run_dir"] for r in json.loads((out / "cluster.json").read_text())["runs"]} == {
        "s0-aware-r1", "s0-unaware-r1"}


def test_an_interrupted_cluster_batch_stops_its_runs_on_the_workers(tmp_path, dask_cluster):
    files = _solo(tmp_path, 3)
    pids = tmp_path / "dask" / "pids"
    code = ("import sys, cluster_runners; from testbed.run import batch\n"
            "try:\n"
            f"    batch.run_batch({files!r}, 'aware', 1, out={str(tmp_path / 'o')!r}, cluster={dask_cluster.address!r},"
            " runner=cluster_runners.long_runner, plots=False)\n"
            "except KeyboardInterrupt:\n    sys.exit(130)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], env=dask_cluster.env, cwd=REPO, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while len(list(pids.glob("long.*"))) < 2:  # both workers are running one
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[0]
            time.sleep(0.2)
        runs = [int(f.read_text()) for f in pids.glob("long.*")]
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, out
    data = json.loads((tmp_path / "o" / "results.json").read_text())
    assert data["interrupted"] is True and all(r["failed"] for r in data["runs"])
    deadline = time.monotonic() + 60
    while any(_alive(pid) for pid in runs) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [pid for pid in runs if _alive(pid)]  # the runs on the workers were told to stop
    assert all(p.poll() is None for p in dask_cluster.workers)  # and the workers live on


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True
