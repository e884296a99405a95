"""The performance comparison figure: a PNG of fixed size, bars and failure marks as drawn."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from testbed.report import plots


def row(scenario, strategy, ml, ts, failed=False):
    return {"scenario": scenario, "strategy": strategy, "failed": failed,
            "mission_length": None if failed else ml, "total_staleness": None if failed else ts,
            "planned_mission_length": ml, "planned_total_staleness": ts, "wall_seconds": 1.0, "error": None}


ROWS = [
    row("exp1", "aware", 10, 0), row("exp1", "aware", 12, 2), row("exp1", "unaware", 14, 9),
    row("exp2", "aware", 18, 3), row("exp2", "unaware", 22, 12), row("exp2", "unaware", 0, 0, failed=True),
]


def image(path):
    with open(path, "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        return im.size, np.asarray(im.convert("RGB"))


def test_png_of_the_expected_size_with_means_and_whiskers(tmp_path):
    drawn = plots.performance(ROWS, tmp_path / "p.png")
    size, _ = image(tmp_path / "p.png")
    assert size == drawn["size"] == (1000, 450)
    bars = {(b["metric"], b["scenario"], b["strategy"]): b for b in drawn["bars"]}
    assert len(bars) == 8
    b = bars["mission_length", "exp1", "aware"]
    assert (b["mean"], b["min"], b["max"], b["runs"]) == (11.0, 10, 12, 2)
    assert bars["total_staleness", "exp2", "unaware"]["mean"] == 12  # the failed repeat is left out of the mean
    assert {(f["metric"], f["failed_runs"]) for f in drawn["failed"]} == {("mission_length", 1), ("total_staleness", 1)}


def test_one_metric_is_one_panel(tmp_path):
    drawn = plots.performance(ROWS, tmp_path / "m.png", metrics=("mission_length",))
    assert image(tmp_path / "m.png")[0] == (500, 450)
    assert {b["metric"] for b in drawn["bars"]} == {"mission_length"}
    with pytest.raises(ValueError):
        plots.performance(ROWS, tmp_path / "x.png", metrics=("speed",))


def test_all_failed_runs_still_give_a_figure_with_marks(tmp_path):
    rows = [row("exp4", "aware", 0, 0, failed=True), row("exp4", "unaware", 0, 0, failed=True)]
    drawn = plots.performance(rows, tmp_path / "f.png")
    size, px = image(tmp_path / "f.png")
    assert size == (1000, 450)
    assert drawn["bars"] == []
    assert len(drawn["failed"]) == 4
    red = (px[:, :, 0] > 200) & (px[:, :, 1] < 60) & (px[:, :, 2] < 60)
    assert red.sum() > 50  # the red crosses are there


def test_bars_change_the_pixels(tmp_path):
    plots.performance(ROWS, tmp_path / "a.png")
    plots.performance([{**r, "mission_length": (r["mission_length"] or 0) * 2 if not r["failed"] else None} for r in ROWS],
                      tmp_path / "b.png")
    plots.performance(ROWS, tmp_path / "c.png")
    a, b, c = (image(tmp_path / f"{n}.png")[1] for n in "abc")
    assert (a != b).any() and (a == c).all()
