% ==========================================================================================
% capacity.lp -- the capacity network model (planner.network: capacity) where a step
% carries whole pictures: a picture takes time on a link. (Where a picture spans steps the
% solver loads asp/airtime.lp instead, docs/capacity.md.)
%
% A sender works on at most slots(M) pictures in a step, oldest first (taken earlier; ties
% by name), as the sharing service sends them one after another (testbed/net/sharing.py),
% and each crosses within the step; testbed/model/capacity.py computes M (with units(1))
% from radio.bandwidth_kbps, images.size_kb, clock.step_seconds and the transfer protocol's
% measured efficiency (its EFFICIENCY, CONTROL_KBPS and SETUP_SECONDS, calibrated with
% scripts/bench_transfer.py --emulator). A transfer runs end to end over the step's links:
% relays forward it frame by frame, so a path takes the time of one hop, and every node on
% the way that lacks the picture receives it too. Once home holds a picture nobody sends
% it any more. testbed/model/world.py applies the same rule.
%
% Expects: units(1), slots(M) (agent.facts.capacity_facts; without them this file derives
%   nothing, and they are left out where the capacity never binds: M at least the number
%   of targets is the instant model); domain.lp's h/2, shot/3; home/1, step/1.
% Defines: capacity (so that domain.lp does not flood), and for picture T at step S:
%   live(T,S)     taken, and home lacked it at S-1
%   avail(N,T,S)  N holds a whole copy it can send in S (held at S-1, or taken at S)
%   flows(T,N,S)  a path of links joins N to a node that can send T;  lacks(N,T,S): and N
%                 has no whole copy;  needy(T,S): some node lacks it
%   sel(A,T,S)    A works on T in S (one of its M oldest);  gain(N,T,S): N gets that work,
%                 and h(has(N,T),S)
% ==========================================================================================

#defined units/1.
#defined slots/1.

capacity :- units(_).

live(T,S) :- h(taken(T),S), home(B), not h(has(B,T),S-1), units(_).
avail(N,T,S) :- h(has(N,T),S-1), live(T,S).
avail(U,T,S) :- shot(U,T,S), live(T,S).

flows(T,N,S) :- avail(N,T,S).
flows(T,N2,S) :- flows(T,N1,S), h(linked(N1,N2),S).
lacks(N,T,S) :- flows(T,N,S), not avail(N,T,S).
needy(T,S) :- lacks(_,T,S).

% A sender's rate is shared: it works on its oldest pictures first, at most M of them.
first(T,S) :- h(taken(T),S), not h(taken(T),S-1), units(_).
prior(T2,T) :- first(T,S), h(taken(T2),S-1).
prior(T2,T) :- first(T,S), first(T2,S), T2 < T.
queued(A,T,S) :- avail(A,T,S), needy(T,S).
sel(A,T,S) :- queued(A,T,S), slots(M), #count { T2 : queued(A,T2,S), prior(T2,T) } < M.
sent(T,N,S) :- sel(N,T,S).
sent(T,N2,S) :- sent(T,N1,S), h(linked(N1,N2),S).
gain(N,T,S) :- sent(T,N,S), lacks(N,T,S).

h(has(N,T),S) :- gain(N,T,S), units(1).
