% ==========================================================================================
% lns.lp -- large-neighbourhood search: re-solve the plan of some UAVs, the others fly on.
%
% Used with domain.lp and planner.lp (and hint.lp, to start from the current plan) by
% agent.lns. The UAVs outside the neighbourhood keep their current moves, given as keep/2;
% reach/3 is given only for the UAVs inside it, so planner.lp's choice covers only them.
% A kept move after the mission is done does not happen (planner.lp forbids it).
%
% Expects: keep(move(U,L),S) (agent.lns), done/1 (planner.lp)
% Defines: o(move(U,L),S) for the kept UAVs
% ==========================================================================================

#defined keep/2.

o(A,S) :- keep(A,S), not done(S).
