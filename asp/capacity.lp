% ==========================================================================================
% capacity.lp -- the capacity network model (planner.network: capacity): a picture takes
% time on a link.
%
% A radio carries at most slots(M) pictures in a step, oldest first (taken earlier; ties
% by name), as the sharing service sends them one after another (testbed/net/sharing.py);
% in home's component every picture sent home crosses the radio of home's neighbour on its
% route (routing's shortest path, ties to the smallest name), so the senders behind one
% such neighbour share its M; a sender away from home has its own M,
% and a picture needs units(Q) steps of that work before a receiver holds it. A route
% home of D hops is slower than one hop (relays also carry the acknowledgements and the
% routing traffic): a sender D hops from home gets hslots(D,M) pictures a step, and home
% holds a picture after hneed(D,Q) steps of work (D the route of its nearest sender in
% the step the work completes). One of M, Q is 1; testbed/model/capacity.py computes both from radio.bandwidth_kbps, images.size_kb,
% clock.step_seconds and the transfer protocol's measured efficiency (its EFFICIENCY,
% CONTROL_KBPS and SETUP_SECONDS, calibrated with scripts/bench_transfer.py --emulator).
% The work done stays with the receiver, as the protocol keeps the chunks of a cut transfer
% and resumes from whichever sender offers the picture next. A transfer runs end to end
% over the step's links: relays forward it frame by frame, so a path takes the time of one
% hop, and every node on the way that lacks the picture receives it too. Once home holds a
% picture nobody sends it any more. testbed/model/world.py applies the same rule.
%
% Expects: units(Q), slots(M), nradios(R), rank(N,I), hslots(D,M), hneed(D,Q), maxneed(X)
%   (agent.facts.capacity_facts: I is N's place among the radios' names in routing's
%   order, D = 1 .. R-1, X the largest Q of hneed; without them this file derives
%   nothing, and they are left out where the capacity never binds: Q = 1 and M at least the
%   number of targets is the instant model); domain.lp's h/2, shot/3; home/1, step/1.
% Defines: capacity (so that domain.lp does not flood), and for picture T at step S:
%   live(T,S)     taken, and home lacked it at S-1
%   avail(N,T,S)  N holds a whole copy it can send in S (held at S-1, or taken at S)
%   flows(T,N,S)  a path of links joins N to a node that can send T;  lacks(N,T,S): and N
%                 has no whole copy;  needy(T,S): some node lacks it
%   hd(N,D,S)     N is D hops from home;  branch(N,G,S): N's route home leaves through G
%   group(A,G,S)  sender A shares G's rate (G = A away from home)
%   sel(A,T,S)    A works on T in S (one of its group's M oldest);  gain(N,T,S): N gets it
%   got(N,T,K,S)  N holds K units of T at S (kept where a picture needs several);
%                 h(has(N,T),S) once K = Q, home's once K >= hneed(D,_) of its route
% ==========================================================================================

#defined units/1.
#defined slots/1.
#defined nradios/1.
#defined rank/2.
#defined hneed/2.
#defined hslots/2.
#defined maxneed/1.

capacity :- units(_).

live(T,S) :- h(taken(T),S), home(B), not h(has(B,T),S-1), units(_).
avail(N,T,S) :- h(has(N,T),S-1), live(T,S).
avail(U,T,S) :- shot(U,T,S), live(T,S).

flows(T,N,S) :- avail(N,T,S).
flows(T,N2,S) :- flows(T,N1,S), h(linked(N1,N2),S).
lacks(N,T,S) :- flows(T,N,S), not avail(N,T,S).
needy(T,S) :- lacks(_,T,S).

% Routes home, as routing computes them from the step's links: hops from home (hd), and
% the next hop, the nearest-to-home neighbour first, ties to the smallest name (rank/2).
hwalk(B,0,S) :- home(B), step(S), units(_).
hwalk(N2,K+1,S) :- hwalk(N1,K,S), h(linked(N1,N2),S), K < R, nradios(R).
hd(N,D,S) :- hwalk(N,_,S), D = #min { K : hwalk(N,K,S) }.
hcand(N,M,I,S) :- hd(N,D,S), D > 1, h(linked(N,M),S), hd(M,D-1,S), rank(M,I).
hnext(N,M,S) :- hcand(N,M,I,S), I = #min { J : hcand(N,_,J,S) }.
% branch(N,G,S): N's route home leaves through home's neighbour G, whose radio transmits
% everything sent home through that branch (a relay forwards at its own rate).
branch(N,N,S) :- hd(N,1,S).
branch(N,G,S) :- hnext(N,M,S), branch(M,G,S).

% A radio's rate is shared: the senders of one branch of home's component together work on
% the branch's M oldest pictures (taken earlier first; ties by name); a sender away from
% home works on its own M oldest.
first(T,S) :- h(taken(T),S), not h(taken(T),S-1), units(_).
prior(T2,T) :- first(T,S), h(taken(T2),S-1).
prior(T2,T) :- first(T,S), first(T2,S), T2 < T.
queued(A,T,S) :- avail(A,T,S), needy(T,S).
group(A,G,S) :- queued(A,_,S), branch(A,G,S).
group(A,A,S) :- queued(A,_,S), not hd(A,_,S).
quota(A,M,S) :- group(A,_,S), hd(A,D,S), hslots(D,M).
quota(A,M,S) :- group(A,_,S), not hd(A,_,S), slots(M).
sel(A,T,S) :- queued(A,T,S), group(A,G,S), quota(A,M,S),
              #count { T2 : queued(A2,T2,S), group(A2,G,S), prior(T2,T) } < M.
sent(T,N,S) :- sel(N,T,S).
sent(T,N2,S) :- sent(T,N1,S), h(linked(N1,N2),S).
gain(N,T,S) :- sent(T,N,S), lacks(N,T,S).

% Progress: a step's work on T is one unit; the receiver keeps what it got. A node other
% than home holds T after Q units (a hand-over in contact); home after the units its route
% needs in the step the work completes (hneed(D,Q): over D hops, from the nearest sender).
keeps(N,Q) :- radio(N), not home(N), units(Q), Q > 1.
keeps(B,X) :- home(B), maxneed(X), X > 1.
h(has(N,T),S) :- gain(N,T,S), units(1), not home(N).
got(N,T,1,S) :- gain(N,T,S), keeps(N,_), not part(N,T,S-1).
got(N,T,K+1,S) :- gain(N,T,S), got(N,T,K,S-1), keeps(N,X), K < X.
got(N,T,K,S) :- got(N,T,K,S-1), not gain(N,T,S), step(S).
part(N,T,S) :- got(N,T,_,S).
h(has(N,T),S) :- got(N,T,Q,S), units(Q), Q > 1, not home(N).
hroute(T,D,S) :- gain(B,T,S), home(B), D = #min { D2 : sel(A,T,S), hd(A,D2,S) }.
h(has(B,T),S) :- home(B), hroute(T,D,S), hneed(D,1).
h(has(B,T),S) :- home(B), hroute(T,D,S), hneed(D,Q), Q > 1, got(B,T,K,S), K >= Q.
