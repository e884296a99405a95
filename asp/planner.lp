% ==========================================================================================
% planner.lp -- mission planning: choose the moves of every UAV so that every picture
% reaches home; shortest mission first, then least total staleness.
%
% Used with domain.lp (aware), or domain.lp + unaware.lp / optimistic.lp (baselines), or
% naive_domain.lp (benchmark only). Inputs are set by agent.facts.mission_facts.
%
% Expects: step/1, uav/1, home/1, target/1, h/2 (from the domain), and
%   reach(U,L,D)   U cannot be at L before step D (lattice distance from its start)
%   twin(U1,U2)    optional: U1, U2 are interchangeable (same start, same state), U1 first
%   first_target(T) optional: the target whose taker breaks the symmetry between twins
% Defines:
%   o(move(U,L),S)         the plan (choice)
%   undone(S)  done(S)     some picture is / every picture is at home at step S
%   taken_step(T,S)  received_step(T,S)  taken_by(U,T)   the predicted metrics
% Shows (what agent.planner reads): h(at(U,L),S), taken_step/2, received_step/2, taken_by/2.
% ==========================================================================================

#defined twin/2.
#defined first_target/1.

% A UAV may be at L at step S only if L is within S moves of its start.
cand(U,L,S) :- reach(U,L,D), step(S), D <= S.
{ o(move(U,L),S) : cand(U,L,S+1) } 1 :- uav(U), step(S), step(S+1).

undone(S) :- target(T), home(B), step(S), not h(has(B,T),S).
done(S) :- step(S), not undone(S).
:- undone(S), step(S), not step(S+1).

% Swapping twins maps a plan to one of equal cost: keep only the plans in which the first
% twin is among the takers of the first target whenever the second one is.
:- twin(U1,U2), first_target(T), taken_by(U2,T), not taken_by(U1,T).

% Nothing the UAVs do after the last picture arrives changes a metric: forbid it.
:- o(move(U,L),S), done(S).

% Mission length = the number of steps at which a picture is still missing at home.
#minimize { 1@2,S : undone(S) }.
% Total staleness = the number of (picture, step) pairs taken but not yet at home.
#minimize { 1@1,T,S : h(taken(T),S), home(B), not h(has(B,T),S) }.

taken_step(T,S) :- h(taken(T),S), not h(taken(T),S-1).
taken_by(U,T) :- taken_step(T,S), h(at(U,L),S), target_at(T,L), uav(U).
received_step(T,S) :- home(B), h(has(B,T),S), target(T), not h(has(B,T),S-1).

#show.
#show h(at(U,L),S) : h(at(U,L),S), uav(U).
#show taken_step/2.
#show received_step/2.
#show taken_by/2.
