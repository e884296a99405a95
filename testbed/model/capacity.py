"""How much a radio can send in one step: the capacity model's numbers.

Pure. The planner's ``capacity`` network model (``planner.network``, asp/capacity.lp) and the
world model (:mod:`testbed.model.world`) both read :func:`of`. Two regimes:

* a step carries whole pictures (``units == 1``): a sender works on at most ``slots``
  pictures in a step, each crossing within it;
* a picture spans steps (``units > 1``, ``slots == 1``): the step is cut into ``quanta``
  (fifths) of airtime per radio; a picture needs ``need`` of them over one hop and
  ``need_relayed`` over a route of several (whose relays also forward the routing floods and
  the acknowledgements), every radio on its route spends them, and a sender whose contact
  with the receiver is new first loses ``setup_quanta``. ``units`` is then how many steps a
  lone picture takes from a fresh contact over one hop.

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
# (the sharing service waits up to its route_wait, 1 s, for a route home after a contact begins)
QUANTA_PER_STEP = 5  # a picture that spans steps is counted in fifths of a step
# A relay forwards the chunks, the acknowledgements and the routing floods; over a route of
# several hops a picture takes RELAY_FACTOR times as long, on a rate less RELAY_KBPS and
# TC_KBPS_PER_RADIO for every radio beyond two (scripts/bench_routes.py at 64 and 128 kbit/s:
# four pictures over 3 hops, 8.4 and 3.82 s each against 6.8 and 3.33 over one; one picture
# over 3 hops beside 0-12 idle relays, fitted 2.07 kbit/s a radio). The floods take at most
# MAX_FLOOD_SHARE of the rate: a relay forwards the TCs of the radios that chose it, not of all.
RELAY_FACTOR = 1.07
RELAY_KBPS = 5.9
TC_KBPS_PER_RADIO = 2.07
MAX_FLOOD_SHARE = 0.5


@dataclass(frozen=True)
class Capacity:
    slots: int  # pictures one sender advances in a step
    units: int  # steps of contact one picture needs (slots == 1 when units > 1)
    picture_seconds: float  # one picture over one hop, at the measured efficiency
    quanta: int = 0  # airtime quanta of a radio per step (0: whole pictures, units == 1)
    need: int = 0  # quanta one picture needs over one hop
    need_relayed: int = 0  # ... over a route of several hops
    setup_quanta: int = 0  # quanta a sender loses when its contact is new

    @property
    def pictures_per_step(self) -> float:
        return self.slots / self.units


def picture_seconds(bandwidth_kbps: float, size_kb: float) -> float:
    """Seconds to carry one picture of ``size_kb`` kB (1000 bytes) over one hop."""
    rate = EFFICIENCY * max(bandwidth_kbps - CONTROL_KBPS, 0.05 * bandwidth_kbps)
    return 8.0 * size_kb / rate


def relayed_seconds(bandwidth_kbps: float, size_kb: float, radios: int) -> float:
    """Seconds to carry one picture over a route of several hops in a network of ``radios``."""
    flood = min(RELAY_KBPS + TC_KBPS_PER_RADIO * max(radios - 2, 0), MAX_FLOOD_SHARE * bandwidth_kbps)
    rate = EFFICIENCY * max(bandwidth_kbps - CONTROL_KBPS - flood, 0.05 * bandwidth_kbps)
    return RELAY_FACTOR * 8.0 * size_kb / rate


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
    return of_rate(topo.radio.bandwidth_kbps, topo.images.size_kb, topo.clock.step_seconds, len(topo.radios))


def of_rate(bandwidth_kbps: float, size_kb: float, step_seconds: float, radios: int = 2) -> Capacity:
    t = picture_seconds(bandwidth_kbps, size_kb)
    usable = max(step_seconds - SETUP_SECONDS, 0.1 * step_seconds)
    per_step = usable / t
    if per_step >= 1.0:
        return Capacity(min(int(per_step + 1e-9), 10_000), 1, t)
    quantum = step_seconds / QUANTA_PER_STEP
    need = math.ceil(t / quantum - 1e-9)
    relayed = max(need, math.ceil(relayed_seconds(bandwidth_kbps, size_kb, radios) / quantum - 1e-9))
    setup = math.ceil(SETUP_SECONDS / quantum - 1e-9)
    units = math.ceil((need + setup) / QUANTA_PER_STEP)
    return Capacity(1, units, t, QUANTA_PER_STEP, need, relayed, setup)
