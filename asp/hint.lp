% ==========================================================================================
% hint.lp -- steer the first model of an anytime search towards a known plan.
%
% Used with planner.lp and clingo's --heuristic=Domain, only when the exact search ran out
% of time: the first model then follows the hinted plan (a greedy tour computed in
% agent.planner) and branch-and-bound improves on it from there.
%
% Expects: hint(U,L,S) (UAV U moves to L during step S in the hinted plan), cand/3 and
%   o/2 from planner.lp.
% Defines: nothing; only #heuristic preferences.
% ==========================================================================================

#defined hint/3.

#heuristic o(move(U,L),S) : hint(U,L,S). [2,true]
#heuristic o(move(U,L),S) : cand(U,L,S+1), step(S), not hint(U,L,S). [1,false]
