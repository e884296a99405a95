"""Statistics a paper can cite, from the rows of a batch: ``summary.json`` and ``summary.csv``.

Per scenario group (the generator's size class, :func:`testbed.model.generate.class_of`; a
hand-made scenario is its own group) and strategy: runs, failures with their reasons, and
for each metric n, mean, median and a 95 % bootstrap confidence interval of the mean
(percentile method, :data:`RESAMPLES` resamples, seeded: the same rows give the same file).
Then the paired gains of ``aware`` over each other strategy: per scenario, ``other - aware``
(steps saved; positive means aware is better) and the relative gain ``(other - aware) /
other``; aggregated per group and over all groups with the same statistics, and the
fraction of scenarios where aware is strictly better, equal, worse. "The claim holds" for a
scenario when aware is no worse on both metrics; "strictly" when it is also better on one.

Runs whose plan was not proven optimal (``plan_optimal`` false) are kept apart: the main
figures use only scenarios whose runs all had proven plans, the others are counted and
summarised under ``not_proven_optimal``. Repeats of a scenario (which agree in lockstep)
are averaged before pairing. A pair with a failed run gives no gain: it is counted by who
failed, and every failed run is listed with its reason.
"""

from __future__ import annotations

import csv
import io
import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from testbed import files

METRICS = ("mission_length", "total_staleness")
REFERENCE = "aware"
RESAMPLES = 10_000
SEED = 16
CONFIDENCE = 0.95
ALL = "all"  # the group of every scenario together


@dataclass(frozen=True)
class Pair:
    """One scenario under aware and under a baseline strategy (means over repeats)."""

    group: str
    scenario: str
    baseline: str
    aware: dict[str, float] | None  # None: every aware run of it failed
    other: dict[str, float] | None
    proven: bool  # every run of both had a plan proven optimal

    @property
    def complete(self) -> bool:
        return self.aware is not None and self.other is not None

    def gain(self, metric: str) -> float:
        assert self.aware is not None and self.other is not None
        return self.other[metric] - self.aware[metric]

    def relative(self, metric: str) -> float | None:
        assert self.aware is not None and self.other is not None
        base = self.other[metric]
        return None if base == 0 else (base - self.aware[metric]) / base


def describe(values: Iterable[float], seed: int = SEED) -> dict[str, Any] | None:
    """n, mean, median and the bootstrap CI of the mean; None for no values."""
    vals = np.asarray([float(v) for v in values], dtype=float)
    if vals.size == 0:
        return None
    lo, hi = bootstrap_ci(vals, seed)
    return {"n": int(vals.size), "mean": _r(float(vals.mean())), "median": _r(float(np.median(vals))),
            "ci95": [_r(lo), _r(hi)]}


def bootstrap_ci(values: np.ndarray, seed: int = SEED, resamples: int = RESAMPLES,
                 confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean, from a generator seeded with ``seed``."""
    if values.size == 1:
        return float(values[0]), float(values[0])
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, values.size, size=(resamples, values.size))].mean(axis=1)
    tail = (1.0 - confidence) / 2 * 100
    lo, hi = np.percentile(means, [tail, 100 - tail])
    return float(lo), float(hi)


def _r(v: float) -> float:
    return round(v, 4)


def _reason(row: dict[str, Any]) -> str:
    return row.get("error") or "mission incomplete at max_steps (a picture never reached home)"


def _group(row: dict[str, Any]) -> str:
    return row.get("group") or row["scenario"]


# -- per group and strategy ------------------------------------------------------------------
def by_strategy(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    cells: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        cells.setdefault((_group(row), row["strategy"]), []).append(row)
    out = []
    for (group, strategy), rs in cells.items():
        ok = [r for r in rs if not r["failed"]]
        proven = [r for r in ok if r.get("plan_optimal") is not False]
        unproven = [r for r in ok if r.get("plan_optimal") is False]
        entry: dict[str, Any] = {
            "group": group, "strategy": strategy, "runs": len(rs), "completed": len(ok),
            "failed": len(rs) - len(ok),
            "failures": [{"reason": k, "runs": n} for k, n in sorted(Counter(_reason(r) for r in rs if r["failed"]).items())],
            "not_proven_optimal": sum(1 for r in rs if r.get("plan_optimal") is False),
        }
        for m in METRICS:
            entry[m] = describe(r[m] for r in proven)
        entry["not_proven_optimal_runs"] = {m: describe(r[m] for r in unproven) for m in METRICS}
        out.append(entry)
    return out


# -- pairs and gains ---------------------------------------------------------------------------
def pairs(rows: Sequence[dict[str, Any]], baseline: str) -> list[Pair]:
    """One Pair per scenario that has runs of both aware and ``baseline``, in row order."""
    runs: dict[tuple[str, str], list[dict[str, Any]]] = {}
    groups: dict[str, str] = {}
    for row in rows:
        if row["strategy"] in (REFERENCE, baseline):
            runs.setdefault((row["scenario"], row["strategy"]), []).append(row)
            groups.setdefault(row["scenario"], _group(row))
    out = []
    for scenario, group in groups.items():
        mine, theirs = runs.get((scenario, REFERENCE)), runs.get((scenario, baseline))
        if not mine or not theirs:
            continue
        proven = all(r.get("plan_optimal") is not False for r in mine + theirs)
        out.append(Pair(group, scenario, baseline, _means(mine), _means(theirs), proven))
    return out


def _means(rs: list[dict[str, Any]]) -> dict[str, float] | None:
    ok = [r for r in rs if not r["failed"]]
    if not ok:
        return None
    return {m: math.fsum(r[m] for r in ok) / len(ok) for m in METRICS}


def gains(ps: Sequence[Pair]) -> dict[str, Any]:
    """Aggregated paired gains of a set of pairs (one group, one baseline)."""
    done = [p for p in ps if p.complete]
    out: dict[str, Any] = {
        "scenarios": len(ps), "paired": len(done),
        "aware_failed_only": sum(1 for p in ps if p.aware is None and p.other is not None),
        "baseline_failed_only": sum(1 for p in ps if p.other is None and p.aware is not None),
        "both_failed": sum(1 for p in ps if p.aware is None and p.other is None),
    }
    for m in METRICS:
        g = [p.gain(m) for p in done]
        rel = [x for x in (p.relative(m) for p in done) if x is not None]
        out[m] = {
            "gain": describe(g), "relative_gain": describe(rel), "relative_undefined": len(done) - len(rel),
            "better": _share(sum(1 for x in g if x > 0), len(g)),
            "equal": _share(sum(1 for x in g if x == 0), len(g)),
            "worse": _share(sum(1 for x in g if x < 0), len(g)),
            "sign_test_p": sign_test(sum(1 for x in g if x > 0), sum(1 for x in g if x < 0)),
        }
    holds = [p for p in done if all(p.gain(m) >= 0 for m in METRICS)]
    strict = [p for p in holds if any(p.gain(m) > 0 for m in METRICS)]
    # a scenario where only the baseline failed is one where aware is superior too
    n_claim = len(done) + out["aware_failed_only"] + out["baseline_failed_only"]
    out["claim"] = {
        "scenarios": n_claim,
        "holds": _share(len(holds) + out["baseline_failed_only"], n_claim),
        "strictly": _share(len(strict) + out["baseline_failed_only"], n_claim),
        "fails": [p.scenario for p in done if p not in holds] + [p.scenario for p in ps if p.aware is None and p.other is not None],
    }
    return out


def sign_test(better: int, worse: int) -> float | None:
    """Two-sided exact sign test (ties dropped): the chance of a split at least this uneven
    between better and worse if either were equally likely. None without a non-tie."""
    n = better + worse
    if n == 0:
        return None
    tail = sum(math.comb(n, i) for i in range(min(better, worse) + 1)) / (1 << n)  # exact ints: any n
    return float(min(1.0, 2.0 * tail))


def _share(k: int, n: int) -> dict[str, Any]:
    return {"count": k, "fraction": _r(k / n) if n else None}


def paired_gains(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per baseline and group (and ``all``): gains over the proven pairs, and apart, the others."""
    baselines = [s for s in dict.fromkeys(r["strategy"] for r in rows) if s != REFERENCE]
    out = []
    for baseline in baselines:
        ps = pairs(rows, baseline)
        groups = list(dict.fromkeys(p.group for p in ps))
        for group in [*groups, ALL] if len(groups) > 1 else groups:
            mine = [p for p in ps if group == ALL or p.group == group]
            entry = {"group": group, "baseline": baseline, **gains([p for p in mine if p.proven])}
            entry["not_proven_optimal"] = gains([p for p in mine if not p.proven])
            out.append(entry)
    return out


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    return {
        "bootstrap": {"resamples": RESAMPLES, "seed": SEED, "confidence": CONFIDENCE, "statistic": "mean"},
        "reference": REFERENCE,
        "strategies": by_strategy(rows),
        "gains": paired_gains(rows),
        "failed_runs": [{"run_dir": r["run_dir"], "scenario": r["scenario"], "strategy": r["strategy"],
                         "reason": _reason(r)} for r in rows if r["failed"]],
        "not_proven_optimal_runs": [r["run_dir"] for r in rows if r.get("plan_optimal") is False],
    }


# -- files -------------------------------------------------------------------------------------
CSV_COLUMNS = ("section", "group", "strategy", "baseline", "subset", "metric", "n", "mean", "median",
               "ci95_low", "ci95_high", "better", "equal", "worse", "sign_test_p", "runs", "failed", "not_proven_optimal")


def csv_rows(summary: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for s in summary["strategies"]:
        for m in METRICS:
            out.append({"section": "metric", "group": s["group"], "strategy": s["strategy"], "subset": "proven",
                        "metric": m, **_flat(s[m]), "runs": s["runs"], "failed": s["failed"],
                        "not_proven_optimal": s["not_proven_optimal"]})
    for g in summary["gains"]:
        for subset, block in (("proven", g), ("not_proven_optimal", g["not_proven_optimal"])):
            for m in METRICS:
                for section in ("gain", "relative_gain"):
                    out.append({"section": section, "group": g["group"], "strategy": REFERENCE, "baseline": g["baseline"],
                                "subset": subset, "metric": m, **_flat(block[m][section]),
                                **{k: block[m][k]["count"] for k in ("better", "equal", "worse")},
                                "sign_test_p": block[m]["sign_test_p"],
                                "runs": block["scenarios"]})
    return out


def _flat(stat: dict[str, Any] | None) -> dict[str, Any]:
    if stat is None:
        return {"n": 0}
    return {"n": stat["n"], "mean": stat["mean"], "median": stat["median"],
            "ci95_low": stat["ci95"][0], "ci95_high": stat["ci95"][1]}


def write(rows: Sequence[dict[str, Any]], out: str | Path) -> dict[str, Any]:
    """``summary.json`` and ``summary.csv`` in ``out``, each atomically; returns the summary."""
    out = Path(out)
    summary = summarize(rows)
    files.write_json(out / "summary.json", summary)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in csv_rows(summary):
        writer.writerow({k: "" if row.get(k) is None else row.get(k) for k in CSV_COLUMNS})
    files.write_bytes(out / "summary.csv", buf.getvalue().encode())
    return summary
