% ==========================================================================================
% monitor.lp -- Unexpected_Observations(H): the observations the expected course of events
% contradicts.
%
% With behaviour.lp and no choice, the history and its current explanation determine one
% course of events; an observation is unexpected when that course violates the reality
% check (asp/reality_check.lp) on it. H is consistent iff no unexpected/3 atom holds, which
% is the paper's test, and the atoms are what the agent logs.
%
% Expects: obs/3, h/2, -h/2 (domain.lp, observable.lp), goal.lp
% Defines: unexpected(F,V,S)   obs(F,V,S) contradicts the expected course of events
% Shows:   unexpected/3, goal_achieved
% ==========================================================================================

unexpected(F,true,S) :- obs(F,true,S), -h(F,S).
unexpected(F,false,S) :- obs(F,false,S), h(F,S).

#show.
#show unexpected/3.
#show goal_achieved/0.
