% ==========================================================================================
% replan_hint.lp -- steer a large replan's first model along this UAV's part of the
% mission plan, so that a model comes within the first conflicts of its budget.
%
% Used with replan.lp and clingo's --heuristic=Domain by agent.replan, only for programs
% too large for the paper's budgets (agent.replan.LARGE_RULES); any model is still one of
% replan.lp, and branch-and-bound improves on it from there.
%
% Expects: me/1, prev_at(L,S) (agent.replan), cand/3 and o/2 from replan.lp.
% Defines: nothing; only #heuristic preferences.
% ==========================================================================================

#defined prev_at/2.

#heuristic o(move(U,L),S) : me(U), cand(U,L,S+1), prev_at(L,S+1). [2,true]
