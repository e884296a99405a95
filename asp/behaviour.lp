% ==========================================================================================
% behaviour.lp -- what the agent assumes about everyone's actions, unless told otherwise.
%
% Its own recorded actions happened; every other UAV normally performs the mission plan M,
% and when its part of M is done it has no more moves, so it stays where it is (inertia).
% A UAV that aborted or became unpredictable at S0 no longer follows M from S0 on; an
% aborted one then makes no move at all, so it stays where it was.
%
% Expects: hpd(A,S)                 own moves and the current explanation (agent.history)
%          planned(move(U,L),S)     M's moves of the other UAVs (agent.diagnosis / replan)
%          me(U), uav/1, relay/1, step/1
% Defines: o(A,S) for the actions above; off_plan(U,S): U no longer follows M at S
%          exogenous(A): the actions that only diagnosis may assume
% ==========================================================================================

#defined hpd/2.
#defined planned/2.

o(A,S) :- hpd(A,S).

exogenous(break(R)) :- relay(R).
exogenous(repair(R)) :- relay(R).
exogenous(aborted(U)) :- uav(U), not me(U).
exogenous(unpredictable(U)) :- uav(U), not me(U).

off_plan(U,S) :- o(aborted(U),S).
off_plan(U,S) :- o(unpredictable(U),S).
off_plan(U,S+1) :- off_plan(U,S), step(S+1).  % a chain: linear in the steps, not quadratic

o(move(U,L),S) :- planned(move(U,L),S), step(S), not off_plan(U,S).
