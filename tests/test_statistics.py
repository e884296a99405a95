"""testbed.report.statistics: summaries a paper can cite, from a batch's rows (pure)."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.report import statistics as stats


def row(scenario, strategy, ml, ts, failed=False, group="g", optimal=True, repeat=1, error=None):
    return {"scenario": scenario, "strategy": strategy, "failed": failed, "repeat": repeat, "group": group,
            "mission_length": None if failed else ml, "total_staleness": None if failed else ts,
            "plan_optimal": optimal, "run_dir": f"out/{scenario}-{strategy}-r{repeat}", "error": error}


values = st.lists(st.integers(min_value=0, max_value=60), min_size=1, max_size=40)


@settings(max_examples=25, deadline=None)
@given(values)
def test_the_interval_lies_within_the_sample_and_is_reproducible(vals):
    d = stats.describe(vals)
    assert d["n"] == len(vals)
    assert d["mean"] == pytest.approx(sum(vals) / len(vals), abs=1e-4)
    assert d["median"] == pytest.approx(float(np.median(vals)), abs=1e-4)
    lo, hi = d["ci95"]
    assert min(vals) - 1e-9 <= lo <= hi <= max(vals) + 1e-9
    assert stats.describe(vals) == d  # seeded: the same rows give the same figures
    if len(set(vals)) == 1:
        assert lo == hi == vals[0]


def test_no_values_no_statistics():
    assert stats.describe([]) is None


def test_the_bootstrap_agrees_with_scipys():
    scipy_stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(3)
    sample = rng.exponential(4.0, size=60)
    lo, hi = stats.bootstrap_ci(sample)
    ref = scipy_stats.bootstrap((sample,), np.mean, method="percentile", n_resamples=20_000,
                                random_state=np.random.default_rng(1)).confidence_interval
    width = ref.high - ref.low
    assert abs(lo - ref.low) < 0.1 * width and abs(hi - ref.high) < 0.1 * width
    assert lo < sample.mean() < hi


def test_the_interval_narrows_with_more_scenarios():
    rng = np.random.default_rng(7)
    few, many = rng.normal(3, 2, 20), rng.normal(3, 2, 500)
    w = lambda v: np.subtract(*stats.bootstrap_ci(v)[::-1])
    assert w(many) < w(few) / 3


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 30), st.integers(0, 30), st.integers(0, 30), st.integers(0, 30)),
                min_size=1, max_size=25))
def test_paired_gains_count_every_scenario_once(cases):
    rows = []
    for i, (aml, ats, uml, uts) in enumerate(cases):
        rows += [row(f"s{i}", "aware", aml, ats), row(f"s{i}", "unaware", uml, uts)]
    (g,) = stats.paired_gains(rows)
    assert g["group"] == "g" and g["baseline"] == "unaware" and g["paired"] == len(cases)
    for k, m in ((0, "mission_length"), (1, "total_staleness")):
        diffs = [c[k + 2] - c[k] for c in cases]
        block = g[m]
        assert block["gain"]["mean"] == pytest.approx(sum(diffs) / len(diffs), abs=1e-4)
        counts = [block[s]["count"] for s in ("better", "equal", "worse")]
        assert counts == [sum(d > 0 for d in diffs), sum(d == 0 for d in diffs), sum(d < 0 for d in diffs)]
        assert sum(block[s]["fraction"] for s in ("better", "equal", "worse")) == pytest.approx(1.0, abs=1e-3)
        assert block["relative_undefined"] == sum(c[k + 2] == 0 for c in cases)
    holds = sum(c[2] >= c[0] and c[3] >= c[1] for c in cases)
    assert g["claim"]["holds"]["count"] == holds
    assert len(g["claim"]["fails"]) == len(cases) - holds


def test_repeats_are_averaged_before_pairing_and_groups_are_kept_apart():
    rows = [row("a", "aware", 10, 2, repeat=1), row("a", "aware", 12, 2, repeat=2), row("a", "unaware", 16, 6),
            row("b", "aware", 8, 0, group="h"), row("b", "unaware", 8, 4, group="h")]
    gains = {g["group"]: g for g in stats.paired_gains(rows)}
    assert set(gains) == {"g", "h", "all"}
    assert gains["g"]["mission_length"]["gain"]["mean"] == 5.0  # 16 - (10 + 12) / 2
    assert gains["g"]["mission_length"]["relative_gain"]["mean"] == pytest.approx(5 / 16, abs=1e-4)
    assert gains["h"]["mission_length"]["equal"]["count"] == 1
    assert gains["all"]["paired"] == 2
    assert gains["all"]["claim"]["strictly"]["count"] == 2  # b: equal length, less staleness


def test_failed_runs_give_no_gain_but_are_counted_and_listed_with_their_reason():
    rows = [row("a", "aware", 10, 2), row("a", "unaware", 0, 0, failed=True, error="broker died"),
            row("b", "aware", 0, 0, failed=True), row("b", "unaware", 9, 1),
            row("c", "aware", 5, 0), row("c", "unaware", 7, 3)]
    s = stats.summarize(rows)
    (g,) = s["gains"]
    assert (g["paired"], g["baseline_failed_only"], g["aware_failed_only"]) == (1, 1, 1)
    assert g["claim"]["scenarios"] == 3 and g["claim"]["holds"]["count"] == 2 and "b" in g["claim"]["fails"]
    reasons = {f["scenario"]: f["reason"] for f in s["failed_runs"]}
    assert reasons["a"] == "broker died" and "max_steps" in reasons["b"]
    unaware = next(x for x in s["strategies"] if x["strategy"] == "unaware")
    assert unaware["failed"] == 1 and unaware["failures"] == [{"reason": "broker died", "runs": 1}]


def test_runs_not_proven_optimal_are_counted_and_shown_apart():
    rows = [row("a", "aware", 10, 2), row("a", "unaware", 14, 6),
            row("b", "aware", 30, 9, optimal=False), row("b", "unaware", 12, 5)]
    s = stats.summarize(rows)
    (g,) = s["gains"]
    assert g["paired"] == 1 and g["mission_length"]["gain"]["mean"] == 4.0  # only a
    apart = g["not_proven_optimal"]
    assert apart["paired"] == 1 and apart["mission_length"]["gain"]["mean"] == -18.0
    aware = next(x for x in s["strategies"] if x["strategy"] == "aware")
    assert aware["not_proven_optimal"] == 1 and aware["mission_length"]["n"] == 1
    assert aware["not_proven_optimal_runs"]["mission_length"]["mean"] == 30.0
    assert s["not_proven_optimal_runs"] == ["out/b-aware-r1"]


def test_the_sign_test_is_the_exact_binomial_tail():
    assert stats.sign_test(0, 0) is None
    assert stats.sign_test(5, 0) == pytest.approx(2 / 32)
    assert stats.sign_test(3, 3) == 1.0
    assert stats.sign_test(9, 1) == pytest.approx(2 * (1 + 10) / 1024)
    assert 0 < stats.sign_test(1500, 500) < 1e-100  # exact integers: no overflow for large sweeps
    scipy_stats = pytest.importorskip("scipy.stats")
    assert stats.sign_test(14, 4) == pytest.approx(scipy_stats.binomtest(14, 18).pvalue)


def test_summary_files_are_written_and_agree(tmp_path):
    rows = [row(f"s{i}", st_, ml, ts, group=f"c{i % 2}") for i in range(6)
            for st_, ml, ts in (("aware", 10 + i, i % 3), ("unaware", 13 + i, 4), ("optimistic", 10 + i, 5))]
    summary = stats.write(rows, tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text()) == json.loads(json.dumps(summary))
    with open(tmp_path / "summary.csv") as fh:
        table = list(csv.DictReader(fh))
    assert tuple(table[0]) == stats.CSV_COLUMNS
    baselines = {r["baseline"] for r in table if r["section"] == "gain"}
    assert baselines == {"unaware", "optimistic"}
    line = next(r for r in table if r["section"] == "gain" and r["group"] == "all" and r["baseline"] == "unaware"
                and r["metric"] == "mission_length" and r["subset"] == "proven")
    assert (float(line["mean"]), int(line["n"]), int(line["better"])) == (3.0, 6, 6)
    assert math.isclose(float(line["sign_test_p"]), 2 / 64)
    metric = [r for r in table if r["section"] == "metric" and r["strategy"] == "aware"]
    assert {r["group"] for r in metric} == {"c0", "c1"}
