% ==========================================================================================
% diagnosis.lp -- Explain_Observations(H): the simplest exogenous actions that make the
% whole history agree with the reality check.
%
% Candidates: a radio breaks -- home, a relay or a UAV's -- (and may work again later:
% repair), another UAV aborts (then,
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
% Expects: now(N), step/1 (0..N), next/2, waypoint/1, init/1, obs/3, radio/1, uav/1, me/1,
%          and the domain, behaviour, observable, reality_check and goal encodings
%          (agent.diagnosis loads them)
% Defines: may_down(R,S) radio R may be down at S: no observation says it works
%          wild(U,S)    U is unpredictable at S
%          walk(U,L,S)  U (not me) may be at L at S, as far as its seen places tell
% Shows:   hpd(A,S)     the explanation: exogenous actions and the unpredictable UAVs' moves
%          h(F,N)       the explained state at N: at/2, down/1, has/2
%          off_plan(U,N) U does not follow its expected plan now
%          goal_achieved
% ==========================================================================================

% A radio seen again after it broke was repaired (a recover event): without repairs, no
% explanation of the whole history exists once a radio comes back. A radio may break and
% come back more than once (each time costs an action, so the simplest story wins). Any
% radio: home, relays, UAVs (this agent's own too, though it observes its own radio working
% whenever it observes anything: agent.history records obs(down(me),false,S)).
% Candidates only where the radio may be down (may_down): never at a step at which this agent
% was in contact with it (in contact means working, asp/domain.lp), nor, for its own radio,
% at a step it observed it working. Only candidates that the reality check would reject are
% left out, so the explanations are the same, and the grounding holds far fewer of them.
may_down(R,S) :- radio(R), step(S), me(M), R != M, not obs(in_contact(M,R),true,S).
may_down(M,S) :- me(M), step(S), not obs(down(M),false,S).
{ o(break(R),S) : step(S), S < N, may_down(R,S+1) } :- radio(R), now(N).
{ o(repair(R),S) : step(S), S < N, may_down(R,S) } :- radio(R), now(N).
:- o(break(R),S), h(down(R),S).
:- o(repair(R),S), not h(down(R),S).
{ o(aborted(U),S) : step(S), S < N } 1 :- uav(U), not me(U), now(N).
% Unpredictable more than once only across a heard plan (each time costs an action).
{ o(unpredictable(U),S) : step(S), S < N } :- uav(U), not me(U), now(N).
:- o(aborted(U),_), o(unpredictable(U),_).

wild(U,S) :- o(unpredictable(U),S).
wild(U,S+1) :- wild(U,S), step(S+1), not plan_from(U,S+1).  % until a plan heard from it starts
% Its moves range over the places it can be at by then, on some walk from its start (a
% neighbour or stay per step) through every place it was seen at, and never within range
% of this agent when it was not heard (an unpredictable UAV is assumed to keep its radio
% working while it wanders; any other UAV's radio may break): computed statically,
% forwards from step 0, then backwards from now. Any other place would contradict an
% observation, so the answers are the same, and the grounding holds only these places.
% Depending on h/2 instead (the neighbours of where it is) would also put every UAV's
% position into one component with the choice, and the grounder would no longer know even
% this agent's own positions as facts. The domain's constraint keeps each move to a
% neighbour.
seen(U,S) :- obs(at(U,_),true,S), uav(U), not me(U).
stay_or_next(L,L) :- waypoint(L).
stay_or_next(L1,L2) :- next(L1,L2).
way(U,L,0) :- init(at(U,L)), uav(U), not me(U).
way(U,L2,S+1) :- way(U,L1,S), stay_or_next(L1,L2), step(S+1),
                 not seen(U,S+1), not unheard(U,L2,S+1).
unheard(U,L,S) :- obs(linked(M,U),false,S), me(M), obs(at(M,LM),true,S), near(LM,L),
                  not init(down(U)), not init(down(M)).
way(U,L,S+1) :- way(U,L1,S), stay_or_next(L1,L), obs(at(U,L),true,S+1).
walk(U,L,N) :- way(U,L,N), now(N).
walk(U,L1,S) :- walk(U,L2,S+1), stay_or_next(L1,L2), way(U,L1,S).
{ o(move(U,L),S) : walk(U,L,S+1) } 1 :- wild(U,S), now(N), S < N.

#defined plan_from/2.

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
#show off_plan(U,N) : off_plan(U,N), now(N).
#show goal_achieved/0.
