% ==========================================================================================
% goal.lp -- Goal_Achieved(H,G): home holds every picture at the current step.
%
% Expects: now(N) (the last observed step, agent.diagnosis), home/1, target/1, h/2
% Defines: goal_achieved
% ==========================================================================================

goal_achieved :- now(N), home(B), h(has(B,T),N) : target(T).
