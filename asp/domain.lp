% ==========================================================================================
% domain.lp -- the UAV domain: how the world evolves from step to step.
%
% Semantics: docs/scenario-format.md ("What the keys mean together"). Step 0 is the
% initial state; o(A,S) happens during step S and its effects hold at S+1. Pictures persist.
% How they cross links is the network model's: without the capacity facts (the paper's
% model, planner.network instant) they are shared instantly, within a step, between radio
% nodes joined by links (relays store and forward too); with them, asp/capacity.lp says how
% many a sender moves in a step and how many steps one needs (docs/capacity.md).
%
% Expects (static, from agent.facts; all sorted, one grounding per call):
%   step(S)            the steps 0..H of this grounding
%   radio(R)           every radio node: home, relays, UAVs
%   uav(U)  home(B)    UAVs; the home base (a radio node at a fixed place)
%   target(T)          targets; target_at(T,L) their waypoint
%   next(L1,L2)        L2 is a neighbouring non-blocked waypoint of L1 (4 or 8 moves)
%   contact_source(X)  radios whose in_contact(X,_) is wanted (home and the UAVs)
%   init(F)            fluents that hold at step 0 (at(U,L), optionally down(R), has(N,T))
%   fixed_at(R,L)      home and relays (on lattice points, blocked ones too)
%   near_offset(DX,DY) the lattice offsets within range ((0,0) included), computed once in
%                      Python; left out for the baselines (see unaware.lp, optimistic.lp)
% Defines (static, from those offsets; no distance is ever compared here):
%   fixed_link(R1,R2)  fixed radios (home, relays) within range of each other, both orders
%   covers(R,L)        fixed radio R is within range of waypoint L
%   near(L1,L2)        waypoints within range of each other (L1 = L2 included), both orders
% Expects (actions, from the caller's programs):
%   o(move(U,L),S)     planner.lp (choice), or the agent's history/diagnosis
%   o(break(R),S)      exogenous, from diagnosis: radio R stops working from S+1 on
%   o(repair(R),S)     exogenous, from diagnosis: radio R works again from S+1 on
%
% Defines (fluents, h/2 holds, -h/2 does not):
%   h(at(U,L),S)             UAV U is at waypoint L               (inertial)
%   h(down(R),S)  -h(..)     radio R does not work                (inertial; closed world)
%   h(linked(R1,R2),S)       R1, R2 both work and are in range    (defined; both orders; its
%                            -h only where observed, see asp/observable.lp)
%   h(in_contact(X,R),S) -h(..)  a path of links joins source X and R  (defined, recursive;
%                             closed world); only for contact_source(X), never all pairs
%   h(has(N,T),S)            radio node N holds the picture of T  (inertial)
%   shot(U,T,S)              U is at T's waypoint at S and takes (or holds) its picture
%   h(taken(T),S)            the picture of T has been taken
%   moved(U,S)               U performed a move during step S
%   adjacent(U,L,S)          L is a neighbour of U's waypoint at step S
% Locations are (X,Y) tuples; names are constants (or strings when they contain '-').
% ==========================================================================================

#defined o/2.
#defined init/1.
#defined fixed_at/2.
#defined near_offset/2.
#defined contact_source/1.
#defined capacity/0.

h(F,0) :- init(F).

% --- moving --------------------------------------------------------------------------------
h(at(U,L),S+1) :- o(move(U,L),S), step(S+1).
moved(U,S) :- o(move(U,_),S).
h(at(U,L),S+1) :- h(at(U,L),S), step(S+1), not moved(U,S).

% A move goes to a neighbour of where the UAV is, and a UAV makes at most one per step.
adjacent(U,L2,S) :- h(at(U,L1),S), next(L1,L2).
:- o(move(U,L),S), not adjacent(U,L,S).
:- uav(U), step(S), 2 { o(move(U,L),S) }.

% --- radios that stop working --------------------------------------------------------------
h(down(R),S+1) :- o(break(R),S), step(S+1).
h(down(R),S+1) :- h(down(R),S), step(S+1), not o(repair(R),S).
-h(down(R),S) :- radio(R), step(S), not h(down(R),S).

% --- links, from the static geometry: no distance is computed per step ---------------------
% Pairs in range: each radio position plus each offset of the (small) disc of range, so the
% grounding is linear in the pairs found, and no pair is passed as text.
near((X,Y),(X+DX,Y+DY)) :- waypoint((X,Y)), near_offset(DX,DY), waypoint((X+DX,Y+DY)).
covers(R,(X+DX,Y+DY)) :- fixed_at(R,(X,Y)), near_offset(DX,DY), waypoint((X+DX,Y+DY)).
fixed_link(R1,R2) :- fixed_at(R1,(X,Y)), near_offset(DX,DY), fixed_at(R2,(X+DX,Y+DY)), R1 != R2.
h(linked(R1,R2),S) :- fixed_link(R1,R2), step(S), -h(down(R1),S), -h(down(R2),S).
h(linked(R,U),S) :- covers(R,L), h(at(U,L),S), -h(down(R),S), -h(down(U),S).
h(linked(U,R),S) :- h(linked(R,U),S), covers(R,_), uav(U).  % one rule per link, not per place
h(linked(U1,U2),S) :- h(at(U1,L1),S), h(at(U2,L2),S), U1 < U2, near(L1,L2),
                      -h(down(U1),S), -h(down(U2),S).
h(linked(U2,U1),S) :- h(linked(U1,U2),S), uav(U1), uav(U2), U1 < U2.

% --- contact: reachability from each source over that step's links ------------------------
h(in_contact(X,R),S) :- contact_source(X), h(linked(X,R),S).
h(in_contact(X,R2),S) :- h(in_contact(X,R1),S), h(linked(R1,R2),S), R2 != X.
-h(in_contact(X,R),S) :- contact_source(X), radio(R), R != X, step(S),
                         not h(in_contact(X,R),S).

% --- pictures: taken at the target, then flooded along the links of each step -------------
shot(U,T,S) :- h(at(U,L),S), target_at(T,L), uav(U).
h(has(U,T),S) :- shot(U,T,S).
h(has(N2,T),S) :- h(has(N1,T),S), h(linked(N1,N2),S), not capacity.  % instant: contact is delivery
h(has(N,T),S+1) :- h(has(N,T),S), step(S+1).
h(taken(T),S) :- h(has(N,T),S), radio(N), target(T).
