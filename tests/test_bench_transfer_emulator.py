"""scripts/bench_transfer.py --emulator: one picture over one real hop of the emulator."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench_transfer.py"


def test_emulator_rows_beside_the_simulated_ones():
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--json", "--seeds", "1", "--emulator", "--emulator-repeat", "1",
         "--emulator-bandwidths", "512", "--isolation", "process"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert "SIMULATED" in result["what"] and "REAL HOP" in result["emulator"]["what"]
    rows = {(r["bandwidth_kbps"], r["loss"]): r for r in result["emulator"]["rows"]}
    assert set(rows) == {(512, 0.0), (512, 0.05)}
    for row in rows.values():
        assert row["delivered"] == 1 and row["isolation"] == "process"
        assert 0.0 < row["goodput_median"] <= 1.0
    # Loose bound: a loaded machine lags the event loops (the goal, 90 %, is in the README).
    assert rows[(512, 0.0)]["goodput_median"] >= 0.7
