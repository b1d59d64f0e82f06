"""Zenoh plumbing shared by the nodes: configuration from flags, inboxes.

Imperative shell. Three things live here:

* :func:`add_zenoh_arguments` / :func:`config_from_args` / :func:`make_config`:
  ``--connect`` / ``--listen`` (repeatable Zenoh endpoints such as
  ``tcp/127.0.0.1:7447``), ``--mode peer|client|router``, ``--zenoh-config
  FILE`` (a Zenoh JSON5 file passed through: TLS, access control, ...) and
  ``--scout`` into a ``zenoh.Config``. **Multicast scouting is off** unless
  ``--scout`` is given or the file switches it on: with it on, two peers on
  one machine find each other by themselves, and a master and a slave that
  are meant to talk only through ``teleop netem`` would bypass it. Nodes
  therefore meet through explicit endpoints only.
* :class:`Inbox`: what a subscriber callback does. Zenoh runs callbacks on
  its own threads; they must be short, so a callback only stamps the arrival
  time and appends ``(t_rx, key, bytes)`` to a bounded deque, which the
  node's loop drains (``collections.deque`` append/popleft are atomic). A full
  inbox drops the oldest entry and counts it. A drain stops after
  ``budget_s`` (0.4 ms) of the caller's time and leaves the rest for the next
  one, so a flood of messages (valid or not) spreads over several periods
  instead of stalling one: a 1 kHz loop keeps its period.
* :class:`Liveliness`: watches liveliness tokens and reports appear/disappear
  events through an inbox in the same way.
"""

from __future__ import annotations

import json
import time
from collections import deque
from typing import Iterable

import zenoh

__all__ = [
    "add_zenoh_arguments",
    "config_from_args",
    "make_config",
    "Inbox",
    "LivelinessWatch",
    "publisher",
]

MODES = ("peer", "client", "router")


def add_zenoh_arguments(p, *, prefix: str = "", what: str = "", defaults: str = "") -> None:
    """``--connect``/``--listen`` (repeatable), ``--mode``; with ``prefix="master-"``
    the flags become ``--master-connect`` etc. (netem joins two networks)."""
    d = prefix.replace("-", "_")
    side = f" on the {what} side" if what else ""
    p.add_argument(f"--{prefix}connect", dest=f"{d}connect", action="append", default=[], metavar="ENDPOINT",
                   help=f"Zenoh endpoint to connect to{side}, e.g. tcp/10.0.0.2:7447 (repeatable){defaults}")
    p.add_argument(f"--{prefix}listen", dest=f"{d}listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"Zenoh endpoint to listen on{side}, e.g. tcp/0.0.0.0:7447 (repeatable)")
    if not prefix:
        p.add_argument("--mode", choices=MODES, default=None,
                       help="Zenoh mode (default peer; use client with a router)")
        p.add_argument("--zenoh-config", metavar="FILE",
                       help="Zenoh JSON5 configuration file, passed through (TLS, access control, ...); "
                            "--connect/--listen/--mode given as flags override it")
        p.add_argument("--scout", action="store_true",
                       help="enable Zenoh multicast scouting (off by default: nodes meet only through explicit "
                            "endpoints, so nothing can bypass teleop netem)")


def make_config(connect: Iterable[str] = (), listen: Iterable[str] = (), *, mode: str | None = None,
                zenoh_config: str | None = None, scout: bool = False) -> zenoh.Config:
    """A ``zenoh.Config``: file (if any), then the flags on top."""
    conf = zenoh.Config.from_file(zenoh_config) if zenoh_config else zenoh.Config()
    if mode is not None:
        conf.insert_json5("mode", json.dumps(mode))
    elif not zenoh_config:
        conf.insert_json5("mode", json.dumps("peer"))
    connect, listen = list(connect), list(listen)
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if scout:
        conf.insert_json5("scouting/multicast/enabled", "true")
    elif json.loads(conf.get_json("scouting/multicast/enabled")) is None:
        conf.insert_json5("scouting/multicast/enabled", "false")
    _deepen_real_time_queue(conf)
    return conf


#: batches the REAL_TIME transmission queue holds (Zenoh's default: 2). cmd and state are express (one message
#: a batch) with congestion control *drop*: with 2, a burst of more than two messages that the transmit task
#: does not flush within ``wait_before_drop`` (1 ms) is dropped -- on a loaded 2-core machine, 4-8 % of the
#: states netem forwards at 1 kHz with duplication and reordering. 16 small messages cost nothing to hold.
REAL_TIME_QUEUE_BATCHES = 16


def _deepen_real_time_queue(conf: zenoh.Config) -> None:
    try:
        if json.loads(conf.get_json("transport/link/tx/queue/size/real_time")) == 2:  # Zenoh's default: not chosen
            conf.insert_json5("transport/link/tx/queue/size/real_time", str(REAL_TIME_QUEUE_BATCHES))
    except Exception:  # pragma: no cover - a Zenoh without this setting
        pass


def config_from_args(args, *, prefix: str = "", default_connect=(), default_listen=()) -> zenoh.Config:
    d = prefix.replace("-", "_")
    connect = getattr(args, f"{d}connect") or []
    listen = getattr(args, f"{d}listen") or []
    zfile = getattr(args, "zenoh_config", None)
    if not connect and not listen and not zfile:
        connect, listen = list(default_connect), list(default_listen)
    return make_config(connect, listen, mode=getattr(args, "mode", None), zenoh_config=zfile,
                       scout=getattr(args, "scout", False))


def describe(conf: zenoh.Config) -> str:
    def g(path):
        try:
            return json.loads(conf.get_json(path))
        except Exception:  # pragma: no cover - an unusual config file
            return None
    return (f"mode={g('mode') or 'peer'} connect={g('connect/endpoints') or []} "
            f"listen={g('listen/endpoints') or []} multicast={g('scouting/multicast/enabled')}")


class Inbox:
    """Bounded, thread-safe mailbox: Zenoh threads put, the loop drains.

    ``callback(sample)`` is what to give ``declare_subscriber``: it appends
    ``(t_rx, key_expr, payload_bytes)`` with ``t_rx`` on ``clock`` (the node's
    loop clock, so arrival times and tick times compare).
    """

    def __init__(self, maxlen: int = 100_000, clock=None, event=None, budget_s: float = 0.0004):
        self.q: deque = deque()
        self.budget_s = float(budget_s)  # longest a drain goes on (the caller's processing included); 0: no limit
        self.budget_hits = 0  # drains that stopped on the budget with messages left
        self.event = event  # a threading.Event set on every arrival (netem's loop waits on it)
        self.maxlen = int(maxlen)
        self.dropped = 0
        self.received = 0
        self.clock = clock or time.monotonic

    def callback(self, sample) -> None:
        q = self.q
        if len(q) >= self.maxlen:
            try:
                q.popleft()
            except IndexError:  # pragma: no cover - drained meanwhile
                pass
            self.dropped += 1
        q.append((self.clock(), str(sample.key_expr), sample.payload.to_bytes()))
        self.received += 1
        if self.event is not None:
            self.event.set()

    def drain(self, limit: int = 10_000):
        """Yield what arrived, oldest first: at most ``limit`` entries and, after the first, only while
        ``budget_s`` (wall time since the drain began, the caller's work on each entry included) lasts."""
        q = self.q
        popleft = q.popleft
        clock = time.perf_counter
        end = clock() + self.budget_s if self.budget_s > 0 else None
        for i in range(limit):
            if end is not None and i and clock() > end:
                if q:
                    self.budget_hits += 1
                return
            try:
                yield popleft()
            except IndexError:
                return

    def __len__(self) -> int:
        return len(self.q)


class LivelinessWatch:
    """Liveliness tokens matching ``key_expr``: appear/disappear events in an inbox.

    Entries drained are ``(t, key, alive: bool)``. ``alive`` is the set of
    keys currently present.
    """

    def __init__(self, session: zenoh.Session, key_expr: str, clock=None):
        self.clock = clock or time.monotonic
        self.q: deque = deque()
        self.alive: set[str] = set()
        self._sub = session.liveliness().declare_subscriber(key_expr, self._cb, history=True)

    def _cb(self, sample) -> None:
        self.q.append((self.clock(), str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def drain(self):
        q = self.q
        while True:
            try:
                t, k, up = q.popleft()
            except IndexError:
                return
            if up:
                self.alive.add(k)
            else:
                self.alive.discard(k)
            yield t, k, up

    def undeclare(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:  # pragma: no cover - session already closed
            pass


def publisher(session: zenoh.Session, key_expr: str, *, channel: str, block: bool = False):
    """A publisher with the QoS protocol.md suggests for the channel.

    ``block=True`` (cmd, state): wait for room in Zenoh's transmission queue instead of dropping. For a forwarder
    (netem): a burst it releases -- a held backlog, 150 commands at once -- would otherwise be dropped silently
    whenever Zenoh's transmit thread is a millisecond late (a loaded machine), loss its configuration never asked for.
    """
    cc = zenoh.CongestionControl
    if channel in ("cmd", "state"):
        return session.declare_publisher(key_expr, congestion_control=cc.BLOCK if block else cc.DROP, express=True,
                                         priority=zenoh.Priority.REAL_TIME)
    if channel == "frame":
        return session.declare_publisher(key_expr, congestion_control=cc.DROP, priority=zenoh.Priority.DATA_LOW)
    return session.declare_publisher(key_expr, congestion_control=cc.BLOCK, priority=zenoh.Priority.DATA_HIGH)
