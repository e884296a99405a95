% ==========================================================================================
% behaviour.lp -- what the agent assumes about everyone's actions, unless told otherwise.
%
% Its own recorded actions happened; every other UAV normally performs the mission plan M,
% and when its part of M is done it has no more moves, so it stays where it is (inertia).
% A UAV that aborted or became unpredictable at S0 no longer follows M from S0 on; an
% aborted one then makes no move at all, so it stays where it was; nor does one whose radio
% is down (nobody asks its agent for a move). A plan heard from a UAV
% replaces M for it from the step the plan was made at (plan_from): from then on it is
% expected to fly that plan, whatever it did before (agent.teammates builds planned/2 so).
%
% Expects: hpd(A,S)                 own moves and the current explanation (agent.history)
%          planned(move(U,L),S)     the other UAVs' expected moves: M, or a plan heard from
%                                   them (agent.teammates, agent.replan)
%          plan_from(U,S)           optional: a plan heard from U starts at S (agent.teammates)
%          me(U), uav/1, radio/1, step/1
% Defines: o(A,S) for the actions above; off_plan(U,S): U no longer follows M at S
%          exogenous(A): the actions that only diagnosis may assume
% ==========================================================================================

#defined hpd/2.
#defined planned/2.
#defined plan_from/2.

o(A,S) :- hpd(A,S).

exogenous(break(R)) :- radio(R).
exogenous(repair(R)) :- radio(R).
exogenous(aborted(U)) :- uav(U), not me(U).
exogenous(unpredictable(U)) :- uav(U), not me(U).

off_plan(U,S) :- o(aborted(U),S).
off_plan(U,S) :- o(unpredictable(U),S).
off_plan(U,S+1) :- off_plan(U,S), step(S+1), not plan_from(U,S+1).  % a chain: linear in the steps

% A UAV whose radio is down makes no move: its agent is not asked, so it hovers (the world's
% rule, testbed/model/world.py: World.controlled), and flies on from there once it works again.
o(move(U,L),S) :- planned(move(U,L),S), step(S), not off_plan(U,S), not h(down(U),S).
