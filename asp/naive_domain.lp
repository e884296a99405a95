% ==========================================================================================
% naive_domain.lp -- a deliberately naive domain, for the benchmark only.
%
% Same fluents and meaning as domain.lp, but without its two techniques: links are found
% per step by comparing distances (dist2 over every pair of positions, no precomputed
% coverage), and contact is the transitive closure over all pairs of radios at every step,
% through which pictures are shared. scripts/bench_planner.py runs it beside domain.lp;
% tests/test_planner_naive.py checks that both reach the same optimum.
%
% Expects: step/1, radio/1, uav/1, target/1, target_at/2, next/2, init/1, o/2 as in
%   domain.lp, and fixed_at(R,L) (home and relays), dist2(L1,L2,D) for every pair of
%   waypoints and fixed positions, range2(M) (range squared, floored) -- agent.facts
%   network="naive".
% Defines: h(at(U,L),S), h(down(R),S), -h(down(R),S), h(linked(R1,R2),S),
%   h(in_contact(R1,R2),S), -h(in_contact(R1,R2),S) for all pairs, h(has(N,T),S),
%   h(taken(T),S), moved(U,S), pos(R,L,S) (where radio R is at step S).
% ==========================================================================================

#defined o/2.
#defined init/1.

h(F,0) :- init(F).

h(at(U,L),S+1) :- o(move(U,L),S), step(S+1).
moved(U,S) :- o(move(U,_),S).
h(at(U,L),S+1) :- h(at(U,L),S), step(S+1), not moved(U,S).
adjacent(U,L2,S) :- h(at(U,L1),S), next(L1,L2).
:- o(move(U,L),S), not adjacent(U,L,S).
:- uav(U), step(S), 2 { o(move(U,L),S) }.

h(down(R),S+1) :- o(break(R),S), step(S+1).
h(down(R),S+1) :- h(down(R),S), step(S+1), not o(repair(R),S).
-h(down(R),S) :- radio(R), step(S), not h(down(R),S).

pos(R,L,S) :- fixed_at(R,L), step(S).
pos(U,L,S) :- h(at(U,L),S).

h(linked(R1,R2),S) :- pos(R1,L1,S), pos(R2,L2,S), R1 != R2, dist2(L1,L2,D), range2(M), D <= M,
                      -h(down(R1),S), -h(down(R2),S).

h(in_contact(R1,R2),S) :- h(linked(R1,R2),S).
h(in_contact(R1,R3),S) :- h(in_contact(R1,R2),S), h(linked(R2,R3),S), R1 != R3.
-h(in_contact(R1,R2),S) :- radio(R1), radio(R2), R1 != R2, step(S), not h(in_contact(R1,R2),S).

h(has(U,T),S) :- h(at(U,L),S), target_at(T,L), uav(U).
h(has(N2,T),S) :- h(has(N1,T),S), h(in_contact(N1,N2),S).
h(has(N,T),S+1) :- h(has(N,T),S), step(S+1).
h(taken(T),S) :- h(has(N,T),S), radio(N), target(T).
