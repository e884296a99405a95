"""The control protocol: every message between the harness and its broker and nodes, typed.

Each message is a frozen msgspec struct tagged by its ``op``; a channel encodes it as one
JSON line (:mod:`testbed.emu.control`) and decodes only the messages its receiver accepts,
so an unknown or malformed message is an error at the edge, not a ``KeyError`` deep inside.
Each process dispatches on the message's type through one table.

Who sends what (``->``: answered by):

* harness to broker: :class:`BrokerConfig` -> :class:`Ready`, :class:`Register` ->
  :class:`Registered`, :class:`AirState` (-> :class:`Stated` when ``ack``), :class:`Run`
  (lockstep -> :class:`Ran` once the phase has run; realtime: no answer), :class:`Dead`,
  :class:`GetStats` -> :class:`Stats`, :class:`Stop`.
* harness to node: :class:`NodeConfig` -> :class:`Ready`, :class:`Brief` ->
  :class:`Briefed`, :class:`MakePlan` -> :class:`Planned` (home), :class:`NodeState` (->
  :class:`Stated` when ``ack``), :class:`Run` (realtime only), :class:`Observe` ->
  :class:`Action` (UAVs), :class:`GetReport` -> :class:`Report`, :class:`Stop` ->
  :class:`Stopped`.
* any child may answer :class:`Error` instead.

Mission data never travels here once the mission has started: the briefing (:class:`Brief`)
is the one exception, before launch and again for a UAV whose process was restarted
(``design.md``, "Time").
"""

from __future__ import annotations

from typing import Any, Literal, Union

import msgspec

from testbed import constants

Mode = Literal["lockstep", "realtime"]
Addr = tuple[str, int]


class Message(msgspec.Struct, frozen=True, tag_field="op", forbid_unknown_fields=True):
    """Base of every control message."""


class RadioEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    id: int
    key: str  # hex; travels only here, never on disk or a command line
    addr: Addr | None = None


# -- harness to broker ------------------------------------------------------------------------
class BrokerConfig(Message, tag="broker_config"):
    radios: dict[str, RadioEntry]
    range: float
    bandwidth_kbps: float = 512.0
    delay_ms: float = 5.0
    loss: float = 0.0
    loss_edge: float = 0.0
    queue_kb: float = 256.0
    seed: int = 0
    mode: Mode = "lockstep"
    time_scale: float = 10.0
    bind: Addr = ("127.0.0.1", 0)
    log: str | None = None


class Register(Message, tag="register"):
    radios: dict[str, Addr]


class AirState(Message, tag="air_state"):
    step: int
    positions: dict[str, tuple[int, int]]
    up: dict[str, bool]
    ack: bool = False


class Run(Message, tag="run"):
    """Run the emulated air (and, in realtime, a node's clock) from ``t0`` to ``t1``; in
    lockstep ``nodes`` are the node processes alive, whose time the broker keeps."""

    step: int
    t0: float
    t1: float
    nodes: list[str] = []


class Dead(Message, tag="dead"):
    names: list[str]


class GetStats(Message, tag="get_stats"):
    pass


class Stop(Message, tag="stop"):
    pass


# -- harness to node ---------------------------------------------------------------------------
class NodeConfig(Message, tag="node_config"):
    """A node's configuration. Its secrets (``key``, its frames' MAC key; ``seal_seed``, its
    Ed25519 seed) travel only here, to it alone; ``public_keys`` are every node's."""

    name: str
    ids: dict[str, int]
    key: str
    broker: Addr
    bind: Addr
    run_dir: str
    isolation: str
    mode: Mode = "lockstep"
    strategy: str = "aware"
    agents: bool = True
    replanning: str = constants.DEFAULT_REPLANNING  # constants.REPLANNING
    seal_seed: str = ""  # hex; empty: this node seals with a key of its own, nobody can verify it
    public_keys: dict[str, str] = {}  # node name -> hex Ed25519 public key
    uid: int | None = None  # the unprivileged user the node becomes once its sockets are open
    attack: dict[str, Any] | None = None  # scripts/attack.py only: this node is compromised
    # A restarted node: the emulated time it starts at (its timeline's origin) and how many
    # times it was started before (its counters start above every one it used before).
    start_t: float = 0.0
    start_step: int = 0
    boot: int = 0


class Brief(Message, tag="brief"):
    """The mission plan, loaded into a UAV before launch (``step`` 0), or again into a UAV
    restarted at ``step`` (then with ``pos``, where it is: a real UAV knows that)."""

    plan: dict[str, Any]
    step: int = 0
    pos: tuple[int, int] | None = None


class MakePlan(Message, tag="make_plan"):
    strategy: str


class NodeState(Message, tag="node_state"):
    step: int
    t: float
    up: bool
    pos: tuple[int, int] | None = None
    ack: bool = False


class Observe(Message, tag="observe"):
    step: int
    t: float


class GetReport(Message, tag="get_report"):
    t: float | None = None


# -- answers ------------------------------------------------------------------------------------
class Ready(Message, tag="ready"):
    addr: Addr
    isolation: dict[str, Any] = {}  # a node: the confinement it actually got (testbed.emu.confine)


class Registered(Message, tag="registered"):
    pass


class Stated(Message, tag="stated"):
    step: int


class Ran(Message, tag="ran"):
    step: int
    t: float
    windows: int = 0


class Stats(Message, tag="stats"):
    stats: dict[str, Any]


class Briefed(Message, tag="briefed"):
    pass


class Planned(Message, tag="planned"):
    plan: dict[str, Any]  # what the UAVs are briefed with
    timings: dict[str, float] = {}  # how long planning took (wall clock)


class Action(Message, tag="action"):
    step: int
    move: tuple[int, int] | None = None
    why: str | None = None


class Report(Message, tag="report"):
    report: dict[str, Any]


class Stopped(Message, tag="stopped"):
    pass


class Error(Message, tag="error"):
    message: str


ToBroker = Union[BrokerConfig, Register, AirState, Run, Dead, GetStats, Stop]
ToNode = Union[NodeConfig, Brief, MakePlan, NodeState, Run, Observe, GetReport, Stop]
ToHarness = Union[Ready, Registered, Stated, Ran, Stats, Briefed, Planned, Action, Report, Stopped, Error]

_encoder = msgspec.json.Encoder()


def encode(message: Message) -> bytes:
    """One JSON line."""
    return _encoder.encode(message) + b"\n"


def decoder(accepted: Any) -> msgspec.json.Decoder:
    """A decoder for the messages one receiver accepts (``ToBroker``, ``ToNode``, ...)."""
    return msgspec.json.Decoder(accepted)


class ProtocolViolation(ValueError):
    """A control message that is not one the receiver accepts."""


def decode(dec: msgspec.json.Decoder, line: bytes) -> Any:
    try:
        return dec.decode(line)
    except msgspec.DecodeError as err:
        raise ProtocolViolation(str(err)) from None
