% ==========================================================================================
% airtime.lp -- the capacity network model where a picture spans steps (docs/capacity.md):
% airtime quanta along each picture's route. asp/capacity.lp is the model where a step
% carries whole pictures; the solver loads this file in its place when the capacity facts
% are these (agent.solver), so that the other's ground program stays as it was.
% testbed/model/capacity.py computes the numbers from radio.bandwidth_kbps, images.size_kb,
% clock.step_seconds, the number of radios and the transfer protocol's measured efficiency
% (scripts/bench_transfer.py --emulator, scripts/bench_routes.py); testbed/model/world.py
% applies the same rule step by step.
%
% Every radio has K quanta of airtime a step (fifths of it). A picture that has a holder in
% home's component goes home along one route: from the holder nearest home (ties by name),
% each hop to the neighbour one hop nearer with the smallest name, as the routing picks it;
% it needs P quanta over one hop and PR over several (the relays also forward the routing
% floods and the acknowledgements), and every radio of the route spends what it gets.
% Pictures are served oldest first (taken earlier; ties by name): each gets the least of
% what it still needs and what every radio of its route has left after the older ones. A
% picture with no holder in home's component goes one hop: each holder works on its oldest
% such pictures with what it has left, and every neighbour that lacks one gets the most any
% holder gave it. A sender whose contact is new (not in home's component at the previous
% step; for a hop, no link of the previous step kept) first loses SQ. The work done stays
% with the receiver, as the transfer protocol keeps the chunks of a cut transfer and
% resumes from whichever sender offers the picture next; once home holds a picture nobody
% sends it any more.
%
% Expects: quanta(K), need(P), need_relayed(PR), setup_quanta(SQ) (agent.facts.capacity_facts);
%   domain.lp's h/2, shot/3; home/1, radio/1, step/1.
% Defines: capacity (so that domain.lp does not flood), and for picture T at step S:
%   qlive(T,S)       taken, and home lacked it at S-1;  qavail(N,T,S): N can send a whole copy
%   hop(N,D,S)       N is D hops from home;  next(N,M,S): N's next hop towards home
%   src(T,N,S), route(T,R,S)  who sends T home, and the radios that transmit it
%   workge(T,J,S)    home gets at least J quanta of T;  lworkge(A,T,J,S): holder A gives J
%   ge(N,T,V,S)      N holds at least V quanta of T;  h(has(N,T),S) once V is enough
% Quantities are unary (ge(..,J): at least J), so that grounding never enumerates sums.
% ==========================================================================================

#defined quanta/1.
#defined need/1.
#defined need_relayed/1.
#defined setup_quanta/1.

capacity :- quanta(_).
qlive(T,S) :- h(taken(T),S), home(B), not h(has(B,T),S-1), quanta(_).
qavail(N,T,S) :- h(has(N,T),S-1), qlive(T,S).
qavail(U,T,S) :- shot(U,T,S), qlive(T,S).
qfirst(T,S) :- h(taken(T),S), not h(taken(T),S-1), quanta(_).
qprior(T2,T) :- qfirst(T,S), h(taken(T2),S-1).
qprior(T2,T) :- qfirst(T,S), qfirst(T2,S), T2 < T.
jv(1..K) :- quanta(K).
radios(R) :- R = #count { N : radio(N) }, quanta(_).

% Hops to home over the step's links, and each radio's next hop (smallest name).
near(B,0,S) :- home(B), step(S), quanta(_).
near(N,D+1,S) :- near(N,D,S), D < R, radios(R).
near(N,D+1,S) :- near(M,D,S), h(linked(M,N),S), D < R, radios(R).
hop(N,D,S) :- near(N,D,S), not near(N,D-1,S).
toward(N,M,S) :- hop(N,D,S), D > 0, hop(M,D-1,S), h(linked(N,M),S).
next(N,M,S) :- toward(N,M,S), not beaten(N,M,S).
beaten(N,M,S) :- toward(N,M,S), toward(N,M2,S), M2 < M.

% The sender of a routed picture (the holder nearest home), its route, the quanta it needs.
cand(T,N,D,S) :- qavail(N,T,S), hop(N,D,S), quanta(_).
routed(T,S) :- cand(T,_,_,S).
nearest(T,D,S) :- routed(T,S), D = #min { D2 : cand(T,_,D2,S) }.
src(T,N,S) :- cand(T,N,D,S), nearest(T,D,S), not outdone(T,N,S).
outdone(T,N,S) :- cand(T,N,D,S), nearest(T,D,S), cand(T,N2,D,S), N2 < N.
route(T,N,S) :- src(T,N,S).
route(T,M,S) :- route(T,N,S), next(N,M,S), not home(M).
needs(T,PR,S) :- src(T,N,S), hop(N,D,S), D > 1, need_relayed(PR).
needs(T,P,S) :- src(T,N,S), hop(N,1,S), need(P).

% One hop, where no holder is in home's component: to the neighbours that lack it.
lsrc(A,T,S) :- qavail(A,T,S), not routed(T,S), quanta(_).
lto(A,T,N,S) :- lsrc(A,T,S), h(linked(A,N),S), not qavail(N,T,S).
lsender(A,S) :- lto(A,_,_,S).

% Budgets: K quanta a radio, SQ less for a sender whose contact is new.
sender(A,S) :- src(_,A,S).
sender(A,S) :- lsender(A,S).
kept(A,S) :- src(_,A,S), hop(A,_,S-1).
kept(A,S) :- lsender(A,S), h(linked(A,N),S), h(linked(A,N),S-1).
budget(A,K-Q,S) :- sender(A,S), not kept(A,S), quanta(K), setup_quanta(Q).
budget(A,K,S) :- route(_,A,S), not sender(A,S), quanta(K).
budget(A,K,S) :- sender(A,S), kept(A,S), quanta(K).

% Routed, oldest first: T gets J quanta if it still needs J and every radio of its route
% has J left after the older pictures through it.
owes(T,J,S) :- needs(T,P,S), jv(J), J <= P, home(B), not ge(B,T,P-J+1,S-1).
spare(R,T,J,S) :- route(T,R,S), budget(R,Q,S), jv(J), J <= Q,
                  #count { T2,J2 : workge(T2,J2,S), route(T2,R,S), qprior(T2,T) } <= Q-J.
short(T,J,S) :- route(T,R,S), jv(J), not spare(R,T,J,S).
workge(T,J,S) :- owes(T,J,S), not short(T,J,S).

% One hop: a holder works on its oldest pictures with what it has left; a neighbour that
% lacks one gets the most any holder gave it (at most what it needs).
lowes(A,T,J,S) :- lto(A,T,N,S), need(P), jv(J), J <= P, not ge(N,T,P-J+1,S-1).
lspare(A,T,J,S) :- lowes(A,T,J,S), budget(A,Q,S), J <= Q,
                   #count { T2,J2 : lworkge(A,T2,J2,S), qprior(T2,T) } <= Q-J.
lworkge(A,T,J,S) :- lowes(A,T,J,S), lspare(A,T,J,S).

% Progress (quanta held; kept across steps), and a whole copy once it is enough.
ge(B,T,J,S) :- workge(T,J,S), home(B).
ge(B,T,V+J,S) :- ge(B,T,V,S-1), workge(T,J,S), home(B), needs(T,P,S), V+J <= P.
lgets(N,T,J,S) :- lworkge(A,T,J,S), lto(A,T,N,S).
ge(N,T,J,S) :- lgets(N,T,J,S).
ge(N,T,V+J,S) :- ge(N,T,V,S-1), lgets(N,T,J,S), need(P), V+J <= P.
ge(N,T,V,S) :- ge(N,T,V,S-1), qlive(T,S).
ge(N,T,V,S) :- ge(N,T,V+1,S), V >= 1.
h(has(B,T),S) :- ge(B,T,P,S), needs(T,P,S), home(B).
h(has(N,T),S) :- ge(N,T,P,S), lto(_,T,N,S), need(P).
