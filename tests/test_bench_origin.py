"""scripts/bench_origin.py runs and says what a seal costs; bad input is one line, exit 2."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench_origin.py"


def test_the_crypto_figures_come_out_as_json() -> None:
    proc = subprocess.run([sys.executable, str(SCRIPT), "--only", "crypto", "--json"], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    c = json.loads(proc.stdout)["crypto"]
    assert c["bytes_per_tc"] == 76 and c["bytes_per_packet"] == 28
    assert c["packet_open_us"] > 0 and c["packet_tag_us"] > 0
    assert c["seal_us"] > 0 and c["verify_us"] > 0 and c["seals_per_s_one_core"] > 0
    assert c["flood_copy_us"] < c["verify_us"]  # a flood's copy is not verified again


def test_the_side_by_side_run_needs_an_old_tree(tmp_path) -> None:
    proc = subprocess.run([sys.executable, str(SCRIPT), "--only", "scale", "--old", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "--old" in proc.stderr
