% ==========================================================================================
% reality_check.lp -- the paper's reality check: the model must agree with every observation.
%
% Used by Explain_Observations (asp/diagnosis.lp): an explanation is a set of exogenous
% actions under which no constraint below is violated.
%
% Expects: obs(F,true|false,S)   the agent's observations (agent.history, set by agent.loop)
%          h/2, -h/2             the fluents (asp/domain.lp, asp/observable.lp)
% Defines: nothing; two constraints.
% ==========================================================================================

:- obs(F,true,S), -h(F,S).
:- obs(F,false,S), h(F,S).
