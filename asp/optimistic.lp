% ==========================================================================================
% optimistic.lp -- the optimistic baseline: every radio is always in contact with every
% other, whatever the distance. Load after domain.lp with facts built without radio
% geometry (agent.facts network="none"); a picture is then home when it is taken.
%
% Expects: radio/1, step/1.
% Defines: h(linked(R1,R2),S) for every pair of distinct radios and every step.
% ==========================================================================================

h(linked(R1,R2),S) :- radio(R1), radio(R2), R1 != R2, step(S).
