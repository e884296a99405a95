"""agent.solver: the one wrapper over clingo's API (statuses, optimisation, statistics)."""

from __future__ import annotations

from agent.solver import Solver

CHOICE = "{ a; b; c }. :- not a, not b. #minimize { 1,X : X = 1, a; 2,X : X = 2, b; 1,X : X = 3, c }."


def _solver(tmp_path, text: str) -> Solver:
    enc = tmp_path / "p.lp"
    enc.write_text(text)
    return Solver([enc], deterministic=True)


def test_optimum_is_proven_and_statistics_are_filled_by_default(tmp_path) -> None:
    out = _solver(tmp_path, CHOICE).solve()
    assert out.status == "optimal" and out.cost == (1,)
    assert {str(s) for s in out.symbols} == {"a"}
    assert out.stats["rules"] > 0 and out.stats["atoms"] > 0


def test_statistics_can_be_left_out_and_the_answer_is_the_same(tmp_path) -> None:
    out = _solver(tmp_path, CHOICE).solve(statistics=False)
    assert out.stats == {}
    assert out.status == "optimal" and {str(s) for s in out.symbols} == {"a"}


def test_unsatisfiable(tmp_path) -> None:
    out = _solver(tmp_path, "a. :- a.").solve()
    assert out.status == "unsat" and not out.has_model
