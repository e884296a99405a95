"""Were the agents' diagnoses right? Held against the faults the scenario injected (pure).

A *wrong diagnosis* is an exogenous action in a logged explanation that names a fault the
scenario did not inject: ``break(R)`` of a radio that never fails, ``repair(R)`` of one that
never recovers (a restarted UAV's radio may be explained by both), ``aborted(U)`` of a UAV that never aborts, ``unpredictable(U)`` of a UAV
that neither aborts, is diverted, loses its radio nor ever replans (a UAV that replanned
did leave the plan its teammates had of it: "unpredictable" is then the truth, if a vague
one). Steps are not compared: a diagnosis may date a fault later than it happened, when
nothing was observed in between. Counted once per agent and action (``u1: aborted(u2)``),
however many diagnoses repeat it.

An *unpredictable-while-followed* is worse: ``unpredictable(U)`` at step S by an agent that
had heard a plan from U made at or before S, which U then flew through S+1.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import clingo

from testbed.model.topology import Topology


@dataclass(frozen=True)
class Audit:
    wrong: tuple[str, ...]  # "agent: action" of each wrong diagnosis, sorted
    unpredictable_followed: tuple[str, ...]  # "agent: unpredictable(U) at S", sorted
    diagnoses: int  # diagnosis events logged


def injected(topo: Topology) -> dict[str, set[str]]:
    """Per fault kind (fail, recover, abort, divert, restart), the names it concerns."""
    out: dict[str, set[str]] = {"fail": set(), "recover": set(), "abort": set(), "divert": set(), "restart": set()}
    for ev in topo.events:
        for kind in ("fail", "recover"):
            out[kind] |= set(getattr(ev, kind, ()) or ())
        for kind in ("abort", "divert", "restart"):
            name = getattr(ev, kind, None)
            if name:
                out[kind].add(name)
    return out


def _name(sym: clingo.Symbol) -> str:
    return sym.string if sym.type == clingo.SymbolType.String else sym.name


def audit(
    topo: Topology, logs: Mapping[str, Sequence[Mapping[str, Any]]], paths: Mapping[str, Sequence[Sequence[int]]],
) -> Audit:
    """``logs``: each UAV's events (``step``, ``event`` and the event's fields); ``paths``: each
    UAV's executed position at steps 0, 1, ..."""
    faults = injected(topo)
    replanned = {u for u, log in logs.items() if any(e["event"] == "plan" and e.get("plan") for e in log)}
    left = faults["abort"] | faults["divert"] | (faults["fail"] & set(topo.uav_names)) | replanned
    wrong: set[str] = set()
    followed: set[str] = set()
    count = 0
    for agent, log in logs.items():
        heard: list[tuple[int, str, int, list[tuple[int, int]]]] = []  # (step heard, from, start, path)
        for e in log:
            if e["event"] == "plan_heard":
                heard.append((e["step"], e["from"], e["plan_step"], [tuple(p) for p in e.get("path", [])]))
            if e["event"] != "diagnosis" or not e.get("explanation"):
                continue
            count += 1
            for atom in e["explanation"]:
                sym = clingo.parse_term(atom)
                action, step = sym.arguments[0], sym.arguments[1].number
                kind, who = action.name, _name(action.arguments[0])
                # A restarted UAV is silent while its routes form again: a break and a repair.
                ok = {"break": who in faults["fail"] | faults["restart"],
                      "repair": who in faults["recover"] | faults["restart"],
                      "aborted": who in faults["abort"], "unpredictable": who in left}.get(kind, True)
                if not ok:
                    wrong.add(f"{agent}: {kind}({who})")
                if kind == "unpredictable" and _followed(heard, who, step, e["step"], paths.get(who, ())):
                    followed.add(f"{agent}: unpredictable({who}) at {step}")
    return Audit(tuple(sorted(wrong)), tuple(sorted(followed)), count)


def _followed(heard, who: str, step: int, now: int, path: Sequence[Sequence[int]]) -> bool:
    """Had the agent, by ``now``, heard a plan of ``who`` made at or before ``step`` that
    ``who`` flew through ``step + 1``?"""
    for when, sender, start, planned in heard:
        if sender != who or when > now or start > step or not planned:
            continue
        ok = True
        for s in range(start, step + 2):
            want = planned[min(s - start, len(planned) - 1)]
            if s >= len(path) or tuple(path[s]) != tuple(want):
                ok = False
                break
        if ok:
            return True
    return False
