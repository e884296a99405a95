"""scripts/bench_transfer.py runs, says what it measures, and meets the goals."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench_transfer.py"


def test_bench_transfer_json_meets_the_goals():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--json", "--seeds", "3"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert "SIMULATED" in result["what"]
    rows = {(r["bandwidth_kbps"], r["loss"]): r for r in result["rows"]}
    assert rows[(512, 0.0)]["goodput_mean"] >= 0.90
    assert rows[(512, 0.05)]["goodput_mean"] >= 0.80
    assert result["all_goals_met"]


def test_bench_transfer_table_states_it_is_a_simulation():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--seeds", "1", "--size-kb", "8"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "simulated link, not the emulator" in proc.stdout
