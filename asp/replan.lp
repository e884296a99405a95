% ==========================================================================================
% replan.lp -- Compute_Plan(G,H,P): this UAV's moves from the explained state, with the
% objective of the mission planner (shortest mission first, then least total staleness).
%
% Time is relative: step 0 is the agent's current step, and init/1 is the state there as
% the diagnosis explains it. The other UAVs go on with the mission plan (planned/2, shifted
% by the caller) unless the history says otherwise: the caller gives no planned moves for an
% aborted or unpredictable UAV, which then stays where it was last explained to be.
%
% Among equally good plans it keeps closest to prev_at/2, this UAV's part of the mission plan
% M (agent.loop), so that a replan changes no more of what the other UAVs expect than it must.
%
% A joint plan (agent.replan, members) also chooses the moves of the teammates in contact,
% member/1, from relative step 1 on: their move of step 0 is the one they are already making
% (their planned/2 at 0), since they decide it while this plan is being made.
%
% Expects: init/1, step/1 (0..H), me(U), reach(U,L,D) for this UAV (agent.facts), planned/2,
%          prev_at(L,S) where P puts this UAV at S (agent.replan), and domain.lp,
%          behaviour.lp (agent.replan loads them); optional member(U), reach/3 for them
% Defines: chooses(U,S)  U's move of step S is chosen here (this UAV from 0, members from 1)
% Defines: undone(S)  some picture is not at home at S;  done(S) every picture is
% Shows:   o(move(U,L),S) the moves of this UAV and the members;  received_step(T,S)
% ==========================================================================================

#defined prev_at/2.
#defined member/1.

chooses(U,S) :- me(U), step(S).
chooses(U,S) :- member(U), step(S), S > 0.
cand(U,L,S) :- chooses(U,_), reach(U,L,D), step(S), D <= S.
{ o(move(U,L),S) : cand(U,L,S+1) } 1 :- chooses(U,S), step(S+1).

undone(S) :- target(T), home(B), step(S), not h(has(B,T),S).
done(S) :- step(S), not undone(S).
:- undone(S), step(S), not step(S+1).
:- o(move(U,L),S), chooses(U,S), done(S).

% A joint plan reaches the members over the air during the next step: first of all, stay in
% contact with them then.
#minimize { 1@3,U : member(U), me(M), not h(in_contact(M,U),1) }.
#minimize { 1@2,S : undone(S) }.
#minimize { 1@1,T,S : h(taken(T),S), home(B), not h(has(B,T),S) }.
#minimize { 1@0,S : me(U), h(at(U,L),S), prev_at(P,S), L != P }.

received_step(T,S) :- home(B), h(has(B,T),S), target(T), not h(has(B,T),S-1).

#show.
#show o(move(U,L),S) : o(move(U,L),S), me(U).
#show o(move(U,L),S) : o(move(U,L),S), member(U).
#show received_step/2.
