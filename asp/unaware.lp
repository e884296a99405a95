% ==========================================================================================
% unaware.lp -- the network-unaware baseline: a picture reaches home only from the UAV that
% holds it, once that UAV is at home. Load after domain.lp with facts built without radio
% geometry (agent.facts network="none"), so that no other radio is ever linked: the one
% link is a UAV at home's waypoint with home, over which the network model (instant, or
% asp/capacity.lp) moves the pictures.
%
% Expects: home/1, fixed_at/2 (home's waypoint), uav/1, h(at(U,L),S), -h(down(R),S).
% Defines: h(linked(B,U),S), h(linked(U,B),S) for the home B and a working UAV at its waypoint.
% ==========================================================================================

h(linked(B,U),S) :- home(B), fixed_at(B,L), uav(U), h(at(U,L),S), -h(down(B),S), -h(down(U),S).
h(linked(U,B),S) :- h(linked(B,U),S), home(B), uav(U).
