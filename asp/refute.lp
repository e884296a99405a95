% ==========================================================================================
% refute.lp -- a sub-mission posed only to be refuted (agent.refute): is there any plan at
% this horizon? Objectives are ignored (clingo --opt-mode=ignore); this part only adds a
% stronger symmetry breaking between twin UAVs than planner.lp's.
%
% Twins start at the same place in the same state, so permuting them maps plans to plans.
% Every plan has a permutation in which, within each twin group, the UAVs are sorted by the
% least rank of a target they take (a UAV taking none last): keep only those. planner.lp's
% rule (the first twin is among the first target's takers) is implied when the first target
% has rank 0.
%
% Expects: twin(U1,U2) (U1 before U2 in one group), taken_by/2 (planner.lp),
%          target_rank(T,I) (agent.refute: 0, 1, ... over the sub-mission's targets)
% ==========================================================================================

takes_rank_within(U,I) :- taken_by(U,T), target_rank(T,J), target_rank(_,I), J <= I.
:- twin(U1,U2), taken_by(U2,T), target_rank(T,I), not takes_rank_within(U1,I).
