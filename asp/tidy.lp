% ==========================================================================================
% tidy.lp -- among the plans with the mission length and staleness already found, prefer
% the one with the fewest moves (a bridge stays parked, nobody wanders). Multi-shot: the
% part is grounded on the planner's control after its proof, so nothing is reground.
%
% Expects (from planner.lp and domain.lp): undone/1, h/2, home/1, moved/2.
% Parameters: length, staleness -- the values to keep.
% ==========================================================================================

#program tidy(length, staleness).

:- #count { S : undone(S) } > length.
:- #count { T,S : h(taken(T),S), home(B), not h(has(B,T),S) } > staleness.
#minimize { 1@0,U,S : moved(U,S) }.
