"""Bad input to ``testbed up`` (plan files given to ``--paths``, command-line values) and run
directories given to ``logs`` / ``render`` that other tests do not cover: each is one line on
stderr, exit 2, and nothing written (the ``--out`` directory not created, or left untouched).

The malformed-topology corpus is ``test_validate_corpus.py``; the run-directory corpora are in
``test_logs.py`` and ``test_render.py``; ``test_batch.py`` covers batch options. No test here
starts a mission: each input is refused before anything runs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from emulator_helpers import write_topology

from testbed import cli
from testbed.run import registry


@pytest.fixture(autouse=True)
def state(tmp_path, monkeypatch) -> Path:
    path = tmp_path / "state"
    monkeypatch.setenv(registry.STATE_ENV, str(path))
    return path


def snapshot(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root`` with its content (None for directories and special files)."""
    return {str(p.relative_to(root)): p.read_bytes() if p.is_file() and not p.is_symlink() else None
            for p in sorted(root.rglob("*"))}


def one_error(capsys, argv: list[str], command: str) -> str:
    try:
        code = cli.main(argv)
    except SystemExit as exc:  # argparse refuses the value itself
        code = exc.code
    captured = capsys.readouterr()
    errors = [line for line in captured.err.splitlines() if line.strip()]
    assert code == 2, (code, captured.err)
    assert len(errors) == 1, captured.err
    assert "Traceback" not in captured.err
    assert errors[0].startswith((f"testbed {command}: ", "testbed: error:")), errors[0]
    return errors[0]


# -- --paths files ---------------------------------------------------------------------------
# chain: base (0,0), r1 (4,0), u1 starts at (8,0); map 8 x 2, spacing 2 (waypoints x 0..8, y 0..2)
PATHS = {
    "not-json": ("{", "not a readable paths file (JSONDecodeError)"),
    "empty-file": ("", "not a readable paths file (JSONDecodeError)"),
    "truncated": ('{"paths": {"u1": [[8, 0], [6, ', "not a readable paths file (JSONDecodeError)"),
    "binary": (b"\x89PNG\r\n\x1a\n\xff\xfe", "not a readable paths file (UnicodeDecodeError)"),
    "deeply-nested": ("[" * 100_000, "not a readable paths file"),
    "a-list": ("[[8, 0], [6, 0]]", "expected an object {uav: [[x, y], ...]} or a plan with 'paths'"),
    "paths-a-list": ('{"paths": [[8, 0]]}', "expected an object"),
    "paths-a-string": ('{"paths": "u1"}', "expected an object"),
    "points-a-string": ('{"paths": {"u1": "8,0"}}', "paths.u1: expected a list of [x, y] integer points"),
    "point-of-one": ('{"paths": {"u1": [[8]]}}', "paths.u1: expected a list of [x, y] integer points"),
    "point-of-three": ('{"paths": {"u1": [[8, 0, 0]]}}', "paths.u1: expected a list of [x, y] integer points"),
    "float-point": ('{"paths": {"u1": [[8.0, 0]]}}', "paths.u1: expected a list of [x, y] integer points"),
    "bool-point": ('{"paths": {"u1": [[true, 0]]}}', "paths.u1: expected a list of [x, y] integer points"),
    "null-points": ('{"paths": {"u1": null}}', "paths.u1: expected a list of [x, y] integer points"),
    "unknown-uav": ('{"paths": {"u1": [[8, 0]], "u9": [[0, 0]]}}', "paths.u9: not a UAV of scenario chain"),
    "a-relay": ('{"paths": {"r1": [[4, 0]]}}', "paths.r1: not a UAV of scenario chain"),
    "wrong-start": ('{"paths": {"u1": [[0, 0], [2, 0]]}}', "paths.u1[0]: [0, 0] is not its start [8, 0]"),
    "off-the-map": ('{"paths": {"u1": [[8, 0], [10, 0]]}}', "paths.u1[1]: [10, 0] is not a free waypoint of the map"),
    "off-the-lattice": ('{"paths": {"u1": [[8, 0], [7, 0]]}}', "paths.u1[1]: [7, 0] is not a free waypoint of the map"),
    "a-jump": ('{"paths": {"u1": [[8, 0], [8, 2], [2, 2]]}}', "paths.u1[2]: [8, 2] -> [2, 2] is not one move"),
    "huge-number": ('{"paths": {"u1": [[8, 0], [99999999999999999999, 0]]}}', "paths.u1[1]"),
    "plan-with-bad-paths": ('{"mission_length": 3, "targets": {}, "paths": {"u1": [[0, 0]]}}', "is not its start"),
}


@pytest.mark.parametrize("case", sorted(PATHS))
def test_bad_paths_file_is_one_line_exit_2_and_no_run_dir(case, tmp_path, capsys):
    content, expected = PATHS[case]
    topo = write_topology(tmp_path / "chain.yaml")
    paths = tmp_path / "paths.json"
    if isinstance(content, bytes):
        paths.write_bytes(content)
    else:
        paths.write_text(content)
    out = tmp_path / "run"
    message = one_error(capsys, ["up", str(topo), "--isolation", "process", "--out", str(out), "--paths", str(paths)], "up")
    assert message.startswith(f"testbed up: {paths}: "), message
    assert expected in message
    assert not out.exists()


@pytest.mark.parametrize("case", ["missing", "a-directory", "a-fifo", "a-device"])
def test_paths_that_is_not_a_file_is_refused_without_blocking(case, tmp_path, capsys):
    topo = write_topology(tmp_path / "chain.yaml")
    paths = {
        "missing": tmp_path / "nope.json",
        "a-directory": tmp_path,
        "a-fifo": tmp_path / "fifo.json",
        "a-device": Path("/dev/zero"),  # read whole, it would fill the memory
    }[case]
    if case == "a-fifo":
        os.mkfifo(paths)  # opened blocking, it would wait for a writer forever
    out = tmp_path / "run"
    message = one_error(capsys, ["up", str(topo), "--isolation", "process", "--out", str(out), "--paths", str(paths)], "up")
    assert ("no paths file here" if case == "missing" else "not a regular file") in message
    assert not out.exists()


# -- command-line values ---------------------------------------------------------------------
@pytest.mark.parametrize(
    "extra, expected",
    [
        (["--strategy", "clever"], "argument --strategy: invalid choice: 'clever'"),
        (["--strategy", ""], "argument --strategy: invalid choice: ''"),
        (["--isolation", "vm"], "argument --isolation: invalid choice: 'vm'"),
        (["--isolation"], "argument --isolation: expected one argument"),
        (["--frobnicate"], "unrecognized arguments: --frobnicate"),
    ],
)
def test_bad_option_values_exit_2_before_anything_is_written(extra, expected, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    topo = write_topology(tmp_path / "chain.yaml")
    before = snapshot(tmp_path)
    message = one_error(capsys, ["up", str(topo), "--out", str(tmp_path / "run"), *extra], "up")
    assert expected in message
    assert snapshot(tmp_path) == before  # no run directory, not even a default runs/


def test_missing_topology_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    message = one_error(capsys, ["up", str(tmp_path / "nope.yaml"), "--isolation", "process"], "up")
    assert "nope.yaml" in message
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kind", ["non-empty-dir", "a-file", "an-earlier-run"])
def test_existing_out_is_never_overwritten(kind, tmp_path, capsys):
    topo = write_topology(tmp_path / "chain.yaml")
    paths = tmp_path / "paths.json"
    paths.write_text('{"paths": {"u1": [[8, 0]]}}')
    out = tmp_path / "out"
    if kind == "a-file":
        out.write_text("someone's notes\n")
    else:
        (out / "nodes").mkdir(parents=True)
        (out / "notes.txt").write_text("keep me\n")
        if kind == "an-earlier-run":
            (out / "results.json").write_text(json.dumps({"scenario": "chain", "failed": False}))
            (out / "nodes" / "base.jsonl").write_text('{"t": 0, "step": 0, "node": "base", "event": "start"}\n')
    before = snapshot(tmp_path)
    message = one_error(capsys, ["up", str(topo), "--isolation", "process", "--out", str(out), "--paths", str(paths)], "up")
    assert f"--out {out}: exists and is not an empty directory" in message
    assert snapshot(tmp_path) == before
    assert list((tmp_path / "state").glob("*.json")) == []  # no run was ever recorded


def test_out_below_a_file_cannot_be_created(tmp_path, capsys):
    topo = write_topology(tmp_path / "chain.yaml")
    (tmp_path / "file").write_text("x")
    message = one_error(capsys, ["up", str(topo), "--isolation", "process", "--out", str(tmp_path / "file" / "run")], "up")
    assert "cannot create it" in message
    assert (tmp_path / "file").read_text() == "x"


# -- run directories: another program's files in nodes/ ----------------------------------------
def test_logs_of_a_dir_holding_another_programs_files(tmp_path, capsys):
    run = tmp_path / "run"
    (run / "nodes").mkdir(parents=True)
    (run / "nodes" / "syslog.log").write_text("Dec 14 kernel: hello\n")
    (run / "nodes" / "data.csv").write_text("x,y\n1,2\n")
    (run / "nodes" / "u1.jsonl").mkdir()  # a directory with a log's name
    os.mkfifo(run / "nodes" / "r1.jsonl")  # a FIFO with a log's name: never opened
    (run / "nodes" / "base.jsonl").symlink_to("/dev/zero")  # a device: never read
    before = snapshot(tmp_path)
    message = one_error(capsys, ["logs", str(run)], "logs")
    assert message == f"testbed logs: {run}: empty run (no node logs in nodes/)"
    assert snapshot(tmp_path) == before


def test_logs_of_another_programs_jsonl(tmp_path, capsys):
    run = tmp_path / "run"
    (run / "nodes").mkdir(parents=True)
    (run / "nodes" / "u1.jsonl").write_text('{"ts": "2026-12-14T19:00:00", "level": "info", "msg": "GET /"}\n')
    message = one_error(capsys, ["logs", str(run)], "logs")
    assert message.startswith(f"testbed logs: {run / 'nodes' / 'u1.jsonl'}:1: not a testbed event")


@pytest.mark.parametrize("which", ["results.json", "topology.yaml"])
def test_render_of_a_run_dir_whose_files_are_devices(which, tmp_path, capsys):
    run = tmp_path / "run"
    (run / "nodes").mkdir(parents=True)
    write_topology(run / "topology.yaml")
    (run / "results.json").write_text(json.dumps({"scenario": "chain", "steps_run": 1, "tracks": {"u1": [[8, 0]]}}))
    (run / which).unlink()
    (run / which).symlink_to("/dev/zero")
    before = snapshot(tmp_path)
    message = one_error(capsys, ["render", str(run)], "render")
    assert "not a run directory" in message
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("special", ["/dev/zero", "/dev/null", "DIR", "FIFO"])
def test_topology_that_is_not_a_regular_file_is_refused_at_once(tmp_path, special):
    if special == "DIR":
        special = str(tmp_path)
    elif special == "FIFO":
        special = str(tmp_path / "fifo")
        os.mkfifo(special)
    proc = subprocess.run([sys.executable, "-m", "testbed", "validate", special], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"testbed validate: {special}: got ")
    assert lines[0].endswith("expected a regular file (not a FIFO, device or directory)")
