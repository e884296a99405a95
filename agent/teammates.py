"""What an agent expects of its teammates: the mission plan M, replaced by the plans it heard.

A UAV in contact with another sends it its current plan (the steps from the step it was
made at) with the explanation it rests on (:class:`HeardPlan`). For the receiver that plan is
an observation: the sender stood at the plan's first waypoint at the step it was made, and
from then on the sender is expected to fly it, as it was expected to fly M before. So the
model of a teammate is M up to its first heard plan, then each heard plan until the next.

In ASP (asp/behaviour.lp, asp/diagnosis.lp): ``planned(move(U,L),S)`` per segment,
``plan_from(U,S)`` where a heard plan starts (a UAV explained as off its plan before S
follows the heard one from S on), and ``obs(at(U,L),true,S)`` for where it stood.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from agent.senses import Pos

# agent.facts (and clingo with it) is imported where the ASP text is made: relays and the
# plan exchange service of a UAV node decode plans without it.

Paths = tuple[tuple[str, tuple[Pos, ...]], ...]  # as agent.diagnosis.Paths


@dataclass(frozen=True)
class HeardPlan:
    """``sender``'s plan made at step ``start``: its waypoint at start, start+1, ..."""

    sender: str
    start: int
    path: tuple[Pos, ...]
    explanation: tuple[str, ...] = ()
    joint: tuple[tuple[str, tuple[Pos, ...]], ...] = ()  # a joint plan: each member's path from start

    def position(self, step: int) -> Pos:
        """Where the plan puts its UAV at ``step`` (>= start): it stays once the path ends."""
        return self.path[min(step - self.start, len(self.path) - 1)]

    def moves(self) -> int:
        return sum(a != b for a, b in zip(self.path, self.path[1:]))

    def atoms(self) -> list[str]:
        from agent import facts as F

        u = F.term(self.sender)
        return [f"o(move({u},{F.loc(self.path[i + 1])}),{self.start + i})"
                for i in range(len(self.path) - 1) if self.path[i + 1] != self.path[i]]

    def to_json(self) -> dict:
        out = {"from": self.sender, "plan_step": self.start, "path": [list(p) for p in self.path],
               "explanation": list(self.explanation)}
        if self.joint:
            out["joint"] = {u: [list(p) for p in path] for u, path in self.joint}
        return out

    @classmethod
    def from_json(cls, data: Mapping) -> "HeardPlan":
        """Raises ValueError on anything that is not a plan."""
        try:
            sender, start = data["from"], data["plan_step"]
            path = tuple((int(p[0]), int(p[1])) for p in data["path"])
            explanation = tuple(str(a) for a in data.get("explanation", ()))
            joint = tuple(sorted((str(u), tuple((int(p[0]), int(p[1])) for p in ps))
                                 for u, ps in dict(data.get("joint", {})).items()))
        except (KeyError, TypeError, IndexError, ValueError, AttributeError) as err:
            raise ValueError(f"not a plan: {err}") from None
        if not isinstance(sender, str) or not isinstance(start, int) or start < 0 or not path:
            raise ValueError("not a plan: bad sender, step or path")
        if any(not ps for _, ps in joint):
            raise ValueError("not a plan: a joint plan with an empty path")
        return cls(sender, start, path, explanation, joint)


Heard = tuple[HeardPlan, ...]  # every plan an agent heard, in the order heard (hashable)


def latest(heard: Iterable[HeardPlan]) -> dict[str, list[HeardPlan]]:
    """Per sender, its heard plans by start step; of two with the same start, the later heard."""
    by: dict[str, dict[int, HeardPlan]] = {}
    for p in heard:
        by.setdefault(p.sender, {})[p.start] = p
    return {u: [ps[s] for s in sorted(ps)] for u, ps in by.items()}


def planned_facts(me: str, paths: Paths, heard: Heard) -> list[str]:
    """planned/2, plan_from/2 and the heard positions of every other UAV, in absolute time."""
    from agent import facts as F

    plans = latest(heard)
    out: list[str] = []
    for u, path in paths:
        if u == me:
            continue
        mine = plans.get(u, [])
        ends = [p.start for p in mine] + [None]
        t = F.term(u)
        # M until the first heard plan, each heard plan until the next one.
        segments: list[tuple[int, int | None, tuple[Pos, ...]]] = [(0, ends[0], path)]
        segments += [(p.start, ends[i + 1], p.path) for i, p in enumerate(mine)]
        for start, end, seg in segments:
            for i in range(len(seg) - 1):
                s = start + i
                if end is not None and s >= end:
                    break
                if seg[i + 1] != seg[i]:
                    out.append(f"planned(move({t},{F.loc(seg[i + 1])}),{s})")
        for p in mine:
            out += [f"plan_from({t},{p.start})", f"obs(at({t},{F.loc(p.path[0])}),true,{p.start})"]
    return sorted(out)


def told_down(heard: Heard) -> frozenset[str]:
    """The radios the teammates' latest explanations say are down (broken, not repaired since)."""
    import re

    down: set[str] = set()
    for plans in latest(heard).values():
        last: dict[str, tuple[int, str]] = {}
        for atom in plans[-1].explanation:
            m = re.fullmatch(r'hpd\((break|repair)\((?:"([^"]*)"|([a-z][a-z0-9_]*))\),(\d+)\)', atom)
            if m:
                radio, step = m.group(2) or m.group(3), int(m.group(4))
                if radio not in last or last[radio][0] <= step:
                    last[radio] = (step, m.group(1))
        down |= {r for r, (_, kind) in last.items() if kind == "break"}
    return frozenset(down)


def believed_paths(paths: Paths, heard: Heard, me: str | None = None) -> Paths:
    """Each UAV's path as this agent expects it: M, overwritten from each heard plan's start.

    Absolute positions per step (replan.py shifts them to its own time origin); a jump where a
    heard plan starts lies in the past of any replan that uses it.
    """
    plans = latest(heard)
    out = []
    for u, path in paths:
        if u == me or u not in plans:
            out.append((u, path))
            continue
        full = list(path)
        for p in plans[u]:
            del full[p.start:]
            while len(full) < p.start:
                full.append(full[-1])
            full.extend(p.path)
        out.append((u, tuple(full)))
    return tuple(out)
