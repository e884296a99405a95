% ==========================================================================================
% unaware.lp -- the network-unaware baseline: a picture counts as delivered only when the
% UAV that took it is at home. Load after domain.lp with facts built without radio
% geometry (agent.facts network="none"), so that no radio is ever linked.
%
% Expects: home/1, fixed_at/2 (home's waypoint), uav/1, h(at(U,L),S), h(has(U,T),S).
% Defines: h(has(B,T),S) for the home B, when a UAV holding T is at home's waypoint.
% ==========================================================================================

h(has(B,T),S) :- home(B), fixed_at(B,L), uav(U), h(at(U,L),S), h(has(U,T),S), target(T).
