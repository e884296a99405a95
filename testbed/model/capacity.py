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
# (the sharing service waits up to its route_wait, 1 s, for a route home after a contact begins)


@dataclass(frozen=True)
class Capacity:
    slots: int  # pictures one sender advances in a step
    units: int  # steps of contact one picture needs (slots == 1 when units > 1)
    picture_seconds: float  # one picture over one hop, at the measured efficiency

    @property
    def pictures_per_step(self) -> float:
        return self.slots / self.units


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
    per_step = usable / t
    if per_step >= 1.0:
        return Capacity(min(int(per_step + 1e-9), 10_000), 1, t)
    return Capacity(1, math.ceil(1.0 / per_step - 1e-9), t)
