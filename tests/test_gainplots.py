"""Sweep figures: paired-gain boxes per size class, aware against unaware staleness."""

from __future__ import annotations

from PIL import Image

from testbed.report import gainplots


def row(scenario, strategy, ml, ts, group, failed=False, optimal=True):
    return {"scenario": scenario, "strategy": strategy, "failed": failed, "group": group, "plan_optimal": optimal,
            "mission_length": None if failed else ml, "total_staleness": None if failed else ts}


ROWS = [
    row("a", "aware", 10, 1, "small"), row("a", "unaware", 14, 6, "small"),
    row("b", "aware", 9, 0, "small"), row("b", "unaware", 9, 3, "small"),
    row("c", "aware", 20, 5, "large"), row("c", "unaware", 18, 9, "large"),
    row("d", "aware", 30, 8, "large", optimal=False), row("d", "unaware", 25, 12, "large"),
    row("e", "aware", 0, 0, "large", failed=True), row("e", "unaware", 25, 12, "large"),
]


def png_size(path):
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        return im.size


def test_boxes_hold_the_proven_gains_per_class_and_the_others_apart(tmp_path):
    drawn = gainplots.gain_boxes(ROWS, tmp_path / "g.png")
    assert png_size(tmp_path / "g.png") == drawn["size"]
    boxes = {(b["metric"], b["group"]): b["values"] for b in drawn["boxes"]}
    assert boxes == {("mission_length", "small"): [4, 0], ("total_staleness", "small"): [5, 3],
                     ("mission_length", "large"): [-2], ("total_staleness", "large"): [4]}
    apart = {(b["metric"], b["group"]): b["values"] for b in drawn["apart"]}
    assert apart == {("mission_length", "large"): [-5], ("total_staleness", "large"): [4]}  # d; e failed: none


def test_the_scatter_has_one_point_per_paired_scenario(tmp_path):
    drawn = gainplots.staleness_scatter(ROWS, tmp_path / "s.png")
    assert png_size(tmp_path / "s.png") == drawn["size"]
    points = {p["scenario"]: (p["x"], p["y"], p["proven"]) for p in drawn["points"]}
    assert points == {"a": (6, 1, True), "b": (3, 0, True), "c": (9, 5, True), "d": (12, 8, False)}


def test_one_pair_of_figures_per_baseline_and_none_without_aware(tmp_path):
    rows = ROWS + [row("a", "optimistic", 10, 2, "small")]
    drawn = gainplots.write(rows, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "gains-optimistic.png", "gains-unaware.png", "staleness-aware-optimistic.png", "staleness-aware-unaware.png"]
    assert len(drawn) == 4
    assert gainplots.write([r for r in ROWS if r["strategy"] != "aware"], tmp_path / "none") == []
