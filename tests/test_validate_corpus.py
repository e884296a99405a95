"""`testbed validate` on the malformed corpus (tests/data/bad) and on valid files (tests/data/good).

Each bad file must make the command exit 2 with exactly one stderr line, the one recorded in
tests/data/bad/expected.yaml.

Every bad file is validated in a process of its own that runs ``python -m testbed validate
FILE`` (the ``testbed`` package as ``__main__``, argv, exit status, stdout and stderr of its
own). A fresh interpreter per file costs ~0.3 s of imports, so the processes are forked from
one interpreter that has imported the package once (see ``_FORK_DRIVER``); a sample of files
also goes through a real ``python -m testbed`` interpreter, to show the two agree.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
BAD = ROOT / "tests" / "data" / "bad"
GOOD = ROOT / "tests" / "data" / "good"
EXPECTED: dict[str, str] = yaml.safe_load((BAD / "expected.yaml").read_text(encoding="utf-8"))
BAD_FILES = sorted(p.name for p in BAD.glob("*.yaml") if p.name != "expected.yaml")
GOOD_FILES = sorted(p.name for p in GOOD.glob("*.yaml"))


def _validate(cwd: Path, *files: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [sys.executable, "-m", "testbed", "validate", *files],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        encoding="utf-8",
        errors="replace",
        timeout=60,
    )


# Runs in a fresh interpreter: imports the CLI once, then forks one child per command line;
# each child runs the package as ``python -m testbed validate FILE...`` would, with stdout and
# stderr going to files of its own, and exits with the command's status. Reads a JSON list of
# file lists on stdin; prints a JSON list of [status, stdout, stderr].
_FORK_DRIVER = r"""
import json, os, runpy, sys, tempfile, traceback
from testbed import cli
cli.build_parser()  # import every command module before forking
results = []
for files in json.load(sys.stdin):
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        sys.stdout.flush(); sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            os.dup2(out.fileno(), 1); os.dup2(err.fileno(), 2)
            sys.argv = ["testbed", "validate", *files]
            code = 0
            try:
                runpy.run_module("testbed", run_name="__main__", alter_sys=True)
            except SystemExit as stop:
                code = stop.code if isinstance(stop.code, int) else 1
            except BaseException:
                traceback.print_exc(); code = 1
            sys.stdout.flush(); sys.stderr.flush()
            os._exit(code)
        _, status = os.waitpid(pid, 0)
        out.seek(0); err.seek(0)
        results.append([os.waitstatus_to_exitcode(status), out.read().decode("utf-8", "replace"),
                        err.read().decode("utf-8", "replace")])
print(json.dumps(results))
"""


MIXED = [str(GOOD / "minimal.yaml"), "moves-six.yaml"]
MISSING = ["no-such-file.yaml"]
ALL_GOOD = [str(GOOD / name) for name in GOOD_FILES]


@pytest.fixture(scope="session")
def results() -> dict[tuple[str, ...], subprocess.CompletedProcess[str]]:
    """Every command line of this file, run once (from tests/data/bad), keyed by its files."""
    runs = [[name] for name in BAD_FILES] + [MIXED, MISSING, ALL_GOOD]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    driver = subprocess.run(
        [sys.executable, "-c", _FORK_DRIVER], input=json.dumps(runs),
        cwd=BAD, env=env, capture_output=True, text=True, timeout=300,
    )
    assert driver.returncode == 0, driver.stderr[-2000:]
    return {
        tuple(files): subprocess.CompletedProcess(["testbed", "validate", *files], code, out, err)
        for files, (code, out, err) in zip(runs, json.loads(driver.stdout))
    }


@pytest.fixture(scope="session")
def bad_results(results) -> dict[str, subprocess.CompletedProcess[str]]:
    return {name: results[(name,)] for name in BAD_FILES}


def test_corpus_is_complete():
    assert len(BAD_FILES) >= 30
    assert sorted(EXPECTED) == BAD_FILES, "every bad file needs its message, and every message its file"


@pytest.mark.parametrize("name", BAD_FILES)
def test_bad_file_gives_its_one_line_message(name, bad_results):
    proc = bad_results[name]
    assert "Traceback" not in proc.stderr
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    assert proc.stderr.endswith("\n")
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0] == EXPECTED[name]


@pytest.mark.parametrize("name", BAD_FILES)
def test_expected_message_names_file_key_value_and_expectation(name):
    # The shape of the contract: "testbed validate: FILE: [KEY: ]got VALUE, expected WHAT".
    message = EXPECTED[name]
    assert message.startswith(f"testbed validate: {name}: ")
    assert ": got " in message and ", expected " in message
    assert message.split(", expected ", 1)[1].strip()


# One file of each kind, through a real `python -m testbed` interpreter.
REAL_SAMPLE = ["unknown-relay-key.yaml", "yaml-python-object.yaml", "non-utf8.yaml"]


@pytest.mark.parametrize("name", REAL_SAMPLE)
def test_real_interpreter_agrees(name, bad_results):
    proc = _validate(BAD, name)
    assert (proc.returncode, proc.stdout, proc.stderr) == (2, "", EXPECTED[name] + "\n")
    forked = bad_results[name]
    assert (forked.returncode, forked.stdout, forked.stderr) == (proc.returncode, proc.stdout, proc.stderr)


def test_good_files_validate(results):
    assert len(GOOD_FILES) >= 3
    proc = _validate(GOOD, *GOOD_FILES)  # a real interpreter
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    lines = proc.stdout.splitlines()
    assert [line.split(": ok: ")[0] for line in lines] == GOOD_FILES
    for line in lines:  # counted in words: "1 relay", "2 UAVs"
        counts = line.split(": ok: ")[1].split(": ", 1)[1].split(", ")
        assert all((n == "1") != noun.endswith("s") for n, noun in (c.split(" ") for c in counts)), line
    forked = results[tuple(ALL_GOOD)]
    assert (forked.returncode, forked.stderr, forked.stdout.count(": ok: ")) == (0, "", len(GOOD_FILES))


def test_one_bad_file_among_good_ones_still_exits_2(results):
    proc = results[tuple(MIXED)]
    assert proc.returncode == 2
    assert proc.stdout.count(": ok: ") == 1
    assert proc.stderr.splitlines() == [EXPECTED["moves-six.yaml"]]


def test_missing_file_is_one_line(results):
    proc = results[tuple(MISSING)]
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        "testbed validate: no-such-file.yaml: got 'no-such-file.yaml', expected an existing topology file"
    ]
