% ==========================================================================================
% observable.lp -- closed world for the observed fluents the domain leaves open.
%
% domain.lp gives -h/2 for down and in_contact; an observation may also be about a link, a
% UAV's position or a held picture. Only observed fluents get their -h, so nothing is
% grounded for the (many) links and positions nobody looked at.
%
% Expects: obs/3 (agent.history), h/2 (asp/domain.lp)
% Defines: -h(linked(X,Y),S), -h(at(U,L),S), -h(has(N,T),S) for each observed linked/at/has
%          fluent that does not hold
% ==========================================================================================

-h(linked(X,Y),S) :- obs(linked(X,Y),_,S), not h(linked(X,Y),S).
-h(at(U,L),S) :- obs(at(U,L),_,S), not h(at(U,L),S).
-h(has(N,T),S) :- obs(has(N,T),_,S), not h(has(N,T),S).
