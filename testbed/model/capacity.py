"""How many pictures a radio can send in one step: the capacity model's two numbers.

Pure. The planner's ``capacity`` network model (``planner.network``, asp/capacity.lp) and the
world model (:mod:`testbed.model.world`) both read :func:`of`: a sender works on at most
``slots`` pictures in a step, and a picture needs ``units`` steps of that work before the
receiver holds it (1: it crosses within the step). One of the two is always 1: a step
carries whole pictures (``slots`` of them) or a picture spans steps (``units`` of them).

The figures come from the transfer protocol as measured over one hop of the emulator
(``scripts/bench_transfer.py --emulator``, lockstep, no loss, 48 kB): 14.13 s at 32 kbit/s,
6.68 s at 64, 3.26 s at 128, 0.80 s at 512, 0.20 s at 2048. They fit
``8 * size / (EFFICIENCY * (bandwidth_kbps - CONTROL_KBPS))`` within 1 %: chunk headers,
acknowledgements and frame overhead cost a share of the rate, routing's HELLO/TC a fixed
amount. A contact that begins in a step first spends ``SETUP_SECONDS`` on routes, the
inventory exchange and the offer; the model charges it in every step, so it never promises
more than a step of fresh contact carries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from testbed.model.topology import Topology

EFFICIENCY = 0.947  # share of (rate - routing) that carries picture bytes (bench_transfer, fitted)
CONTROL_KBPS = 3.3  # routing traffic on a link (HELLO/TC), kbit/s (bench_transfer, fitted)
SETUP_SECONDS = 1.0  # routes, inventories and the offer before the first chunk of a contact
# A route home of D hops (docs/capacity.md, measured over relay chains in the emulator): the
# routes take HOP_SETUP more seconds per hop to form, and each hop beyond the first adds
# HOP_COST of the one-hop time (relays carry the acknowledgements and the routing traffic
# too); HOP_COST was measured at these rates and is interpolated in log(rate) between them.
HOP_SETUP = 0.3
HOP_COST = {64.0: 0.20, 128.0: 0.08, 512.0: 0.07}
# (the sharing service waits up to its route_wait, 1 s, for a route home after a contact begins)


@dataclass(frozen=True)
class Capacity:
    slots: int  # pictures one sender advances in a step
    units: int  # steps of contact one picture needs (slots == 1 when units > 1)
    picture_seconds: float  # one picture over one hop, at the measured efficiency
    usable: float = 4.0  # seconds of a step that carry pictures

    @property
    def pictures_per_step(self) -> float:
        return self.slots / self.units

    hop_cost: float = 0.0  # share of the one-hop time each further hop adds
    step_seconds: float = 5.0

    def home(self, hops: int) -> tuple[int, int]:
        """(slots, units) of a transfer home over a route of ``hops`` hops: more setup, and a
        slower transfer, so a picture may need more steps; where one still crosses within a
        step the one-hop ``slots`` stand (the contact goes on, and the slowdown per picture
        is small at those rates: docs/capacity.md). ``home(1) == (slots, units)``."""
        extra = max(hops - 1, 0)
        _, units = _regime(self.picture_seconds * (1.0 + self.hop_cost * extra), self.usable - HOP_SETUP * extra,
                           self.step_seconds)
        return (self.slots, 1) if units == 1 else (1, max(units, self.units))


def picture_seconds(bandwidth_kbps: float, size_kb: float) -> float:
    """Seconds to carry one picture of ``size_kb`` kB (1000 bytes) over one hop."""
    rate = EFFICIENCY * max(bandwidth_kbps - CONTROL_KBPS, 0.05 * bandwidth_kbps)
    return 8.0 * size_kb / rate


def model(topo: Topology) -> str:
    """The network model the reasoning uses for ``topo``: ``planner.network``, except that a
    capacity that never binds -- a step carries every picture there is, each within the
    step -- is the instant model itself (home receives the same pictures at the same steps),
    which the planner then grounds rather than the capacity rule."""
    if topo.planner.network == "instant":
        return "instant"
    cap = of(topo)
    return "instant" if cap.units == 1 and cap.slots >= len(topo.targets) else "capacity"


def of(topo: Topology) -> Capacity:
    """The capacity of every radio of ``topo`` per step (they all share one rate)."""
    return of_rate(topo.radio.bandwidth_kbps, topo.images.size_kb, topo.clock.step_seconds)


def of_rate(bandwidth_kbps: float, size_kb: float, step_seconds: float) -> Capacity:
    t = picture_seconds(bandwidth_kbps, size_kb)
    usable = max(step_seconds - SETUP_SECONDS, 0.1 * step_seconds)
    slots, units = _regime(t, usable, step_seconds)
    return Capacity(slots, units, t, usable, hop_cost(bandwidth_kbps), step_seconds)


def hop_cost(bandwidth_kbps: float) -> float:
    """HOP_COST at ``bandwidth_kbps``: the measured points, interpolated in log(rate)."""
    pts = sorted(HOP_COST.items())
    if bandwidth_kbps <= pts[0][0]:
        return pts[0][1]
    for (r0, c0), (r1, c1) in zip(pts, pts[1:]):
        if bandwidth_kbps <= r1:
            w = math.log(bandwidth_kbps / r0) / math.log(r1 / r0)
            return c0 + w * (c1 - c0)
    return pts[-1][1]


def _regime(seconds: float, usable: float, step_seconds: float) -> tuple[int, int]:
    """Pictures a step, or steps a picture: (slots, 1) when a step's ``usable`` seconds carry
    one picture of ``seconds``, else (1, units): the steps whose contact, less one setup,
    covers it (a transfer that spans steps pays the setup once)."""
    usable = max(usable, 0.1 * step_seconds)
    if seconds <= usable + 1e-9:
        return min(int(usable / seconds + 1e-9), 10_000), 1
    setup = step_seconds - usable
    return 1, max(2, math.ceil((seconds + setup) / step_seconds - 1e-9))
