"""Every command has help, and bad usage exits 2 with one line."""

import subprocess
import sys

import pytest

from testbed.cli import COMMANDS, main


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert COMMANDS[command] in capsys.readouterr().out.replace("\n", " ").replace("  ", " ")


def test_unknown_command_exits_2():
    proc = subprocess.run([sys.executable, "-m", "testbed", "fly"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "invalid choice" in proc.stderr
