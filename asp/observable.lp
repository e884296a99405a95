% ==========================================================================================
% observable.lp -- closed world for the observed fluents the domain leaves open.
%
% domain.lp gives -h/2 for down and in_contact; an observation may also be about a link, a
% UAV's position or a held picture. Only observed fluents get their -h, so nothing is
% grounded for the (many) links and positions nobody looked at.
%
% With the capacity model (asp/capacity.lp) the model's h(has(N,T),S) is what N must hold by
% then; the network may carry a picture sooner (the model rounds the rate down). A picture
% cannot be there only where it could not be even if contact were delivery (may/3, the
% paper's flooding over the same links), so one that arrives early is not a fault, and one
% that arrives late is expected within history.picture_lag steps (more on slow links).
%
% Expects: obs/3 (agent.history), h/2 (asp/domain.lp), capacity/0 (asp/capacity.lp)
% Defines: -h(linked(X,Y),S), -h(at(U,L),S), -h(has(N,T),S) for each observed linked/at/has
%          fluent that does not (for has, with capacity: cannot) hold;
%          may(N,T,S)  N may hold T at S (capacity only)
% ==========================================================================================

#defined capacity/0.

-h(linked(X,Y),S) :- obs(linked(X,Y),_,S), not h(linked(X,Y),S).
-h(at(U,L),S) :- obs(at(U,L),_,S), not h(at(U,L),S).
-h(has(N,T),S) :- obs(has(N,T),_,S), not h(has(N,T),S), not capacity.
-h(has(N,T),S) :- obs(has(N,T),_,S), not may(N,T,S), capacity.

may(N,T,S) :- h(has(N,T),S), capacity.
may(N2,T,S) :- may(N1,T,S), h(linked(N1,N2),S).
may(N,T,S+1) :- may(N,T,S), step(S+1).
