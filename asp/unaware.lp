% ==========================================================================================
% unaware.lp -- the network-unaware baseline: a picture reaches home only from the UAV that
% holds it, once that UAV is at home. Load after domain.lp (and capacity.lp) with facts
% built without radio geometry (agent.facts network="none"), so that no radio is linked
% otherwise. Instant model: home holds the picture at once. Capacity model: the one link is
% that of a UAV at home's waypoint with home, over which asp/capacity.lp moves the pictures
% (so a UAV stays at home long enough to hand them over).
%
% Expects: home/1, fixed_at/2 (home's waypoint), uav/1, h(at(U,L),S), h(has(U,T),S),
%          -h(down(R),S), capacity/0 (asp/capacity.lp).
% Defines: h(has(B,T),S) (instant), or h(linked(B,U),S), h(linked(U,B),S) (capacity) for the
%          home B and a UAV at its waypoint.
% ==========================================================================================

#defined capacity/0.

h(has(B,T),S) :- home(B), fixed_at(B,L), uav(U), h(at(U,L),S), h(has(U,T),S), target(T), not capacity.

h(linked(B,U),S) :- home(B), fixed_at(B,L), uav(U), h(at(U,L),S), -h(down(B),S), -h(down(U),S), capacity.
h(linked(U,B),S) :- h(linked(B,U),S), home(B), uav(U), capacity.
