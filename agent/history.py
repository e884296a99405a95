"""The history H of one agent: what it observed, what it did, and how it explains it.

H is local to each agent (the paper's ``H``): ``obs(F, true|false, S)`` for every
observation, ``hpd(move(U, L), S)`` for the agent's own actions, and the current
explanation, a list of ``hpd(A, S)`` atoms for exogenous actions (and the inferred moves
of unpredictable UAVs), and the plans heard from teammates (agent.teammates).
Explain_Observations replaces the explanation as a whole: every diagnosis explains the
whole history again, so a withdrawn hypothesis simply disappears.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from agent.facts import loc, term
from agent.senses import Observation, Pos
from agent.teammates import HeardPlan
from testbed.model import capacity
from testbed.model.topology import Topology

# Steps a picture may take to reach a node after the model says it is shared (see obs_atoms),
# where a picture crosses a link within a step.
PICTURE_LAG = 2


def picture_lag(topo: Topology) -> int:
    """Steps home's list may lag behind the network model in ``topo``: PICTURE_LAG, and one
    more where a picture spans steps (the capacity model's airtime rule).

    A transfer that spans steps is where the model's estimate is furthest from the
    network: its relays' floods depend on where the radios stand, and a UAV moving along a
    row of relays changes its next hop every step (docs/capacity.md, known limits). A
    picture late because of the capacity it needs is expected there, not a fault. (One
    step per further step of contact was tried too: the same at 64 kbit/s, and at 32 the
    agents then waited so long that fault-free Exp-4 no longer completed.)
    """
    if capacity.model(topo) != "capacity" or capacity.of(topo).units == 1:
        return PICTURE_LAG
    return PICTURE_LAG + 1


def obs_atoms(
    topo: Topology, me: str, o: Observation, home_known: frozenset[str] = frozenset(), lag: int = PICTURE_LAG,
) -> list[str]:
    """The observations of one step as ``obs/3`` atoms, sorted.

    Partial on purpose: contact with every radio (true or false), which UAVs are heard
    directly and where they are, own pictures, own radio working, and home's list only
    when home is reachable. Never whether another radio works.

    A picture a node holds is certain; one it lacks may still be on its way: the network
    carries pictures during the data phases at its own pace, which the network model
    (instant, or capacity's rounded rate) only approximates, and home's published list
    reaches the agent a little later still. So a
    picture missing at home at step S is recorded as missing at S-``lag`` (PICTURE_LAG, more
    on slow links: :func:`picture_lag`), which is certain (a picture once held stays), and
    that much transfer lag contradicts nothing.
    A picture this UAV lacks is not recorded at all: nodes stop offering a picture home
    holds, and a teammate may know that home holds it while this UAV does not (Exp-4 in the
    emulator: u2 never passes t3 to u1, home has it), so lacking it says nothing certain.
    """
    s, m = o.step, term(me)
    # An agent observes only while its own radio works (a UAV whose radio is down is not
    # asked): that much it knows of its own radio.
    atoms = [f"obs(at({m},{loc(o.pos)}),true,{s})", f"obs(down({m}),false,{s})"]
    for r in topo.radios:
        if r != me:
            atoms.append(f"obs(in_contact({m},{term(r)}),{_tv(r in o.reachable)},{s})")
    for v in topo.uav_names:
        if v != me:
            # Heard directly or not: a UAV within range is heard, so silence says something.
            atoms.append(f"obs(linked({m},{term(v)}),{_tv(v in o.uav_positions)},{s})")
    for v, p in o.uav_positions.items():
        if v != me:
            atoms.append(f"obs(at({term(v)},{loc(p)}),true,{s})")
    targets = sorted(topo.target_positions)
    for t in targets:
        if t in o.own_pictures:
            atoms.append(f"obs(has({m},{term(t)}),true,{s})")
    if o.home_received is not None:
        home = term(topo.home.name)
        for t in targets:
            if t in o.home_received:
                atoms.append(f"obs(has({home},{term(t)}),true,{s})")
            elif s >= lag:
                atoms.append(f"obs(has({home},{term(t)}),false,{s - lag})")
    return sorted(atoms)


def _tv(value: bool) -> str:
    return "true" if value else "false"


@dataclass
class History:
    """H for agent ``me``; ``step`` is the last observed step (-1 before any)."""

    topo: Topology
    me: str
    step: int = -1
    observations: list[str] = field(default_factory=list)
    moves: dict[int, Pos] = field(default_factory=dict)  # own moves: step -> waypoint
    explanation: list[str] = field(default_factory=list)
    positions: dict[int, Pos] = field(default_factory=dict)  # own observed positions
    home_known: set[str] = field(default_factory=set)  # pictures home was seen to hold
    heard: list[HeardPlan] = field(default_factory=list)  # plans heard from teammates, in order
    lag: int = field(init=False)  # picture_lag(topo)

    def __post_init__(self) -> None:
        self.lag = picture_lag(self.topo)

    def record_observation(self, o: Observation) -> list[str]:
        if o.step <= self.step:
            raise ValueError(f"{self.me}: observation of step {o.step} after step {self.step}")
        atoms = obs_atoms(self.topo, self.me, o, frozenset(self.home_known), self.lag)
        self.observations.extend(atoms)
        self.home_known |= o.home_received or frozenset()
        pos = (int(o.pos[0]), int(o.pos[1]))
        prev = self.positions.get(o.step - 1)
        # The world may not have executed the chosen move (an override, a lost command):
        # H records what happened, as the own position shows it.
        if prev is not None:
            if pos == prev:
                self.moves.pop(o.step - 1, None)
            else:
                self.moves[o.step - 1] = pos
        self.positions[o.step] = pos
        self.step = o.step
        return atoms

    def record_action(self, move: Pos | None, step: int) -> str | None:
        """Record_Execution: the own move chosen at ``step`` (arriving at step+1)."""
        if move is None:
            self.moves.pop(step, None)
            return None
        self.moves[step] = (int(move[0]), int(move[1]))
        return self.action_atom(step)

    def action_atom(self, step: int) -> str:
        return f"hpd(move({term(self.me)},{loc(self.moves[step])}),{step})"

    @property
    def actions(self) -> list[str]:
        return [self.action_atom(s) for s in sorted(self.moves)]

    def facts(self, with_explanation: bool = True, since: int = 0) -> list[str]:
        """H as ASP facts (atoms without the final dot, as agent.facts.program takes them).

        ``since``: leave out the observations of earlier steps (own moves always stay).
        """
        obs = self.observations if since <= 0 else [a for a in self.observations if _step_of(a) >= since]
        atoms = obs + self.actions + (self.explanation if with_explanation else [])
        return sorted(atoms)


def _step_of(atom: str) -> int:
    return int(atom[atom.rindex(",") + 1 : -1])
