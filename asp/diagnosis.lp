% ==========================================================================================
% diagnosis.lp -- Explain_Observations(H): the simplest exogenous actions that make the
% whole history agree with the reality check.
%
% Candidates: a relay breaks (and may work again later: repair), another UAV aborts (then,
% like every aborted UAV, it stays where it was), or another UAV becomes unpredictable (then
% it may move anywhere, one waypoint per step, and its inferred moves are part of the
% explanation). A UAV has at most
% one of the last two. Side effects of the inferred course of events follow from the
% domain: a UAV that must have flown over t3 holds t3's picture, and shares it.
%
% Preferences, most important first:
%   @3 fewest exogenous actions (cardinality-minimal explanations);
%   @2 fewest unpredictable UAVs: "aborted and stayed" beats "unpredictable";
%   @1 fewest pictures held by unpredictable UAVs: a side effect only when it is forced;
%   @0 deviations as late as the observations allow: normal for as long as possible.
%
% Expects: now(N), step/1 (0..N), next/2, relay/1, uav/1, me/1, and the domain, behaviour,
%          observable, reality_check and goal encodings (agent.diagnosis loads them)
% Defines: wild(U,S)    U is unpredictable at S
% Shows:   hpd(A,S)     the explanation: exogenous actions and the unpredictable UAVs' moves
%          h(F,N)       the explained state at N: at/2, down/1, has/2
%          goal_achieved
% ==========================================================================================

% A relay seen again after it broke was repaired (a recover event): without repairs, no
% explanation of the whole history exists once a relay comes back. A relay may break and
% come back more than once (each time costs an action, so the simplest story wins).
{ o(break(R),S) : step(S), S < N } :- relay(R), now(N).
{ o(repair(R),S) : step(S), S < N } :- relay(R), now(N).
:- o(break(R),S), h(down(R),S).
:- o(repair(R),S), not h(down(R),S).
{ o(aborted(U),S) : step(S), S < N } 1 :- uav(U), not me(U), now(N).
{ o(unpredictable(U),S) : step(S), S < N } 1 :- uav(U), not me(U), now(N).
:- o(aborted(U),_), o(unpredictable(U),_).

wild(U,S) :- o(unpredictable(U),S0), step(S), S >= S0.
{ o(move(U,L2),S) : next(L1,L2) } 1 :- wild(U,S), h(at(U,L1),S), now(N), S < N.

#minimize { 1@3,A,S : o(A,S), exogenous(A) }.
#minimize { 1@2,U : o(unpredictable(U),_) }.
#minimize { 1@1,U,T : h(has(U,T),N), wild(U,N), now(N) }.
#minimize { N-S@0,A,S : o(A,S), exogenous(A), now(N) }.

#show.
#show hpd(A,S) : o(A,S), exogenous(A).
#show hpd(move(U,L),S) : o(move(U,L),S), wild(U,S).
#show h(at(U,L),N) : h(at(U,L),N), now(N).
#show h(down(R),N) : h(down(R),N), now(N).
#show h(has(X,T),N) : h(has(X,T),N), now(N).
#show goal_achieved/0.
