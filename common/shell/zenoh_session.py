"""Zenoh plumbing shared by the nodes: configuration, inboxes, liveliness.

Imperative shell. Three things live here (the flags that feed :func:`make_config` are
``common.app.zenoh_flags``):

* :func:`make_config`:
  ``--connect`` / ``--listen`` (repeatable Zenoh endpoints such as
  ``tcp/127.0.0.1:7447``), ``--mode peer|client|router``, ``--zenoh-config
  FILE`` (a Zenoh JSON5 file passed through: TLS, access control, ...) and
  ``--scout`` into a ``zenoh.Config``. **Multicast scouting is off** unless
  ``--scout`` is given or the file switches it on: with it on, two peers on
  one machine find each other by themselves, and a master and a slave that
  are meant to talk only through ``teleop netem`` would bypass it. Nodes
  therefore meet through explicit endpoints only. **A node listens only where
  told** (``--listen`` or the file's ``listen.endpoints``; Zenoh's own default
  is every interface on a random port) and **gossip is off** unless
  ``--scout`` or the file switches it on: with gossip, a session connected
  only to the slave was told the master's locators and connected to it.
* :class:`Inbox`: what a subscriber callback does. Zenoh runs callbacks on
  its own threads; they must be short, so a callback only stamps the arrival
  time and appends ``(t_rx, key, bytes)`` to a bounded deque, which the
  node's loop drains (``collections.deque`` append/popleft are atomic). A full
  inbox drops the oldest entry and counts it. A drain stops after
  ``budget_s`` (0.4 ms) of the caller's time and leaves the rest for the next
  one, so a flood of messages (valid or not) spreads over several periods
  instead of stalling one: a 1 kHz loop keeps its period.
* :class:`PolledInbox`: the slave's and the master's 1 kHz loops take their
  samples from Zenoh's own queues instead, every period, into bounded
  backlogs that drop and count as :class:`Inbox` does (no Python callback on
  Zenoh's threads for those keys, so none holds the GIL at the loop's
  deadline); netem, which waits for arrivals, keeps :class:`Inbox`.
* :class:`LivelinessWatch`: watches liveliness tokens and reports appear/disappear
  events through an inbox in the same way.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from typing import Iterable

import zenoh

__all__ = [
    "make_config",
    "Inbox",
    "PolledInbox",
    "Oversize",
    "take_payload",
    "LivelinessWatch",
    "publisher",
]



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
    elif _unchosen(conf, "listen/endpoints"):  # Zenoh's default would listen on every interface (issue 13, 4)
        conf.insert_json5("listen/endpoints", "[]")
    if scout:
        conf.insert_json5("scouting/multicast/enabled", "true")
    elif json.loads(conf.get_json("scouting/multicast/enabled")) is None:
        conf.insert_json5("scouting/multicast/enabled", "false")
    if not scout and json.loads(conf.get_json("scouting/gossip/enabled")) is None:
        # gossip on, a peer that connected only to the slave learnt the master's locators and was connected to it
        conf.insert_json5("scouting/gossip/enabled", "false")
    _deepen_real_time_queue(conf)
    if _unchosen(conf, "transport/link/rx/max_message_size"):  # Zenoh's default: 1 GiB reassembled per message
        conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
    return conf


#: the largest message a session reassembles (Zenoh's default: 1 GiB): twice the largest valid payload (a frame,
#: ``wire.MAX_PAYLOAD_BYTES["frame"]``, 2.06 MiB); a larger one is dropped by Zenoh before any of it reaches
#: Python -- not to the byte: measured with eclipse-zenoh 1.10.2 on loopback (3 tries each), 6 MiB messages still
#: arrived every time, 8 MiB ones 2 times of 3, 16, 32 and 64 MiB ones never: the bound is about twice this
MAX_MESSAGE_BYTES = 4 * 1024 * 1024


def _unchosen(conf: zenoh.Config, path: str) -> bool:
    """True when ``path`` still holds Zenoh's default (neither a flag nor the file chose it)."""
    try:
        return conf.get_json(path) == zenoh.Config().get_json(path)
    except Exception:  # pragma: no cover - a Zenoh without this setting
        return False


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


def describe(conf: zenoh.Config) -> str:
    def g(path):
        try:
            return json.loads(conf.get_json(path))
        except Exception:  # pragma: no cover - an unusual config file
            return None
    return (f"mode={g('mode') or 'peer'} connect={g('connect/endpoints') or []} "
            f"listen={g('listen/endpoints') or []} multicast={g('scouting/multicast/enabled')}")


class Oversize:
    """Stands for a payload an :class:`Inbox` refused to copy: only its length."""

    __slots__ = ("nbytes",)

    def __init__(self, nbytes: int):
        self.nbytes = int(nbytes)

    def __len__(self) -> int:
        return self.nbytes


def take_payload(payload, limit: int | None):
    """A sample's payload as bytes, or an :class:`Oversize` of its length where that is over ``limit``: the
    length is read first (``ZBytes.__len__``, no copy), so a payload refused is never copied (issue 13)."""
    n = len(payload)
    if limit is not None and n > limit:
        return Oversize(n)
    return payload.to_bytes()


class Inbox:
    """Bounded, thread-safe mailbox: Zenoh threads put, the loop drains.

    ``callback(sample)`` is what to give ``declare_subscriber``: it appends
    ``(t_rx, key_expr, payload_bytes)`` with ``t_rx`` on ``clock`` (the node's
    loop clock, so arrival times and tick times compare).
    """

    def __init__(self, maxlen: int = 100_000, clock=None, event=None, budget_s: float = 0.0004, limits=None,
                 max_bytes: int | None = None):
        self.q: deque = deque()
        # most payload bytes queued at once: a payload that would go beyond is dropped uncopied and counted in
        # ``over_budget`` (callbacks, which may run on several Zenoh threads at once, add to bytes_in and
        # bytes_dropped under ``_lock``; the drain alone adds to bytes_out)
        self.max_bytes = None if max_bytes is None else int(max_bytes)
        # bytes_dropped: payloads pushed out of a full queue by the callback (given back to the budget, or a long
        # run at maxlen would shrink it for good)
        self.bytes_in = self.bytes_out = self.bytes_dropped = 0
        self.over_budget = 0
        # {channel (a key's last segment): most bytes}: a payload over its limit is not copied out of Zenoh (its
        # length is read without a copy); an :class:`Oversize` of its length is queued instead, for the loop to
        # count as refused (issue 13, item 9)
        self.limits = dict(limits) if limits else None
        self.oversize = 0
        self.budget_s = float(budget_s)  # longest a drain goes on (the caller's processing included); 0: no limit
        self.budget_hits = 0  # drains that stopped on the budget with messages left
        self.event = event  # a threading.Event set on every arrival (netem's loop waits on it)
        self.maxlen = int(maxlen)
        self.dropped = 0
        self.received = 0
        self.clock = clock or time.monotonic
        self._lock = threading.Lock()

    def callback(self, sample) -> None:
        with self._lock:  # netem's inbox takes five subscribers on two sessions: its counters are read-modify-write
            self._callback(sample)

    def _callback(self, sample) -> None:
        q = self.q
        if len(q) >= self.maxlen:
            try:
                old = q.popleft()
            except IndexError:  # pragma: no cover - drained meanwhile
                pass
            else:
                if self.max_bytes is not None:
                    self.bytes_dropped += len(old[2])
            self.dropped += 1
        key = str(sample.key_expr)
        payload = sample.payload
        if self.max_bytes is not None:
            n = len(payload)
            if self.bytes_in - self.bytes_out - self.bytes_dropped + n > self.max_bytes:
                self.over_budget += 1
                return
            self.bytes_in += n
        item = take_payload(payload, None if self.limits is None else self.limits.get(key.rsplit("/", 1)[-1]))
        if type(item) is Oversize:
            self.oversize += 1
        q.append((self.clock(), key, item))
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
                item = popleft()
            except IndexError:
                return
            if self.max_bytes is not None:
                self.bytes_out += len(item[2])
            yield item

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

    def __enter__(self) -> "LivelinessWatch":
        return self

    def __exit__(self, *exc) -> None:
        self.undeclare()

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


class PolledInbox:
    """Zenoh's own queue per key, emptied by the node's loop: no Python runs on Zenoh's threads for these keys.

    What the 1 kHz loops of the slave and the master use (issue 15). An :class:`Inbox` callback runs on a Zenoh
    thread and needs the GIL; under ``--realtime`` with every core busy, such a thread that took the GIL while
    the loop slept is kept off the cores by other real-time loops, and the loop waits for it at its deadline
    (priority inversion through the GIL). Here each key has a ``zenoh.handlers.FifoChannel`` of ``capacity``
    samples that Zenoh fills in Rust. Every :meth:`drain` (once a period) first *moves* what Zenoh holds into a
    bounded Python backlog per key (``try_recv()``: 0.14 µs when empty; the length checked, the bytes copied),
    at most ``move_max`` samples a key, then hands the backlog out under ``budget_s``, one sample of each key in
    turn (a flood on one key does not starve another).

    * Nothing is lost uncounted: a full backlog drops its oldest entry and counts it (``dropped``, as
      :class:`Inbox`); a payload over its channel's limit in ``limits`` is not copied, an :class:`Oversize`
      stands for it. Zenoh's queue is emptied every period, so it holds its receiving task back (back-pressure to
      the sender, everything else on that link waits too) only when more than ``capacity`` (or ``move_max``)
      samples of a key arrive in one period or the loop stands still: ``held_back`` counts the moves that
      took a whole queue's worth (it was full) or stopped on ``move_max``. A link held back for longer than
      Zenoh's lease (10 s) is closed by Zenoh: subscribe just before the loop starts, undeclare when it ends.
    * ``t_rx`` is the period the loop moved the sample in (when it can act on it), not when Zenoh delivered it.
    * Memory: Zenoh's queues hold at most ``capacity`` samples a key (each as large as Zenoh delivers, see
      ``MAX_MESSAGE_BYTES``); the backlogs at most ``backlog`` payloads a key, each within its channel's limit.
    """

    def __init__(self, capacity: dict[str, int], *, clock=None, limits=None, budget_s: float = 0.0004,
                 backlog: dict[str, int] | None = None, move_max: int = 64):
        self.capacity = {str(k): int(v) for k, v in capacity.items()}  # {channel (a key's last segment): samples}
        if not self.capacity or min(self.capacity.values()) < 1:
            raise ValueError(f"capacity must give each channel >= 1 sample, got {capacity!r}")
        self.backlog = {c: int((backlog or {}).get(c, 100_000)) for c in self.capacity}
        if min(self.backlog.values()) < 1:
            raise ValueError(f"backlog must give each channel >= 1 entry, got {backlog!r}")
        self.move_max = int(move_max)
        if self.move_max < 1:
            raise ValueError(f"move_max must be >= 1, got {move_max!r}")
        self.clock = clock or time.monotonic
        self.limits = dict(limits) if limits else None
        self.budget_s = float(budget_s)
        # per key, fixed at subscribe: (key, subscriber, backlog, its size, its channel's payload limit or None,
        # Zenoh's queue size); the backlogs alone, in the same order, for drain
        self._keys: list[tuple[str, object, deque, int, int | None, int]] = []
        self._queues: list[deque] = []
        self.received = 0
        self.oversize = 0
        self.dropped = 0      # backlog entries pushed out by newer ones, counted
        self.held_back = 0    # moves that found Zenoh's queue full (its link held back) or stopped on move_max
        self.budget_hits = 0  # drains that stopped on the budget with entries left

    def subscribe(self, session: zenoh.Session, key: str):
        """``declare_subscriber`` for ``key`` with its queue; returns the subscriber (undeclare it when done)."""
        channel = key.rsplit("/", 1)[-1]
        if channel not in self.capacity:
            raise ValueError(f"no capacity for channel {channel!r} (key {key!r})")
        n = self.capacity[channel]
        sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(n))
        q: deque = deque()
        lim = self.limits.get(channel) if self.limits is not None else None
        self._keys.append((key, sub, q, self.backlog[channel], lim, n))
        self._queues.append(q)
        return sub

    def _move(self) -> None:
        t = self.clock()
        for key, sub, q, cap, lim, full in self._keys:
            moved = 0
            for _ in range(self.move_max):
                sample = sub.try_recv()
                if sample is None:
                    break
                moved += 1
                item = take_payload(sample.payload, lim)
                if type(item) is Oversize:
                    self.oversize += 1
                if len(q) >= cap:
                    q.popleft()
                    self.dropped += 1
                q.append((t, key, item))
                self.received += 1
            if moved >= full or moved == self.move_max:  # Zenoh's queue was full: its link was held back
                self.held_back += 1

    def drain(self, limit: int = 10_000):
        """Move what Zenoh holds, then yield ``(t_rx, key, payload bytes | Oversize)``: each key's oldest first,
        the keys in turn, at most ``limit`` in all and, after the first, only while ``budget_s`` (the caller's
        work on each included) lasts."""
        self._move()
        perf = time.perf_counter
        end = perf() + self.budget_s if self.budget_s > 0 else None
        queues = self._queues
        i = 0
        while i < limit:
            served = False
            for q in queues:
                if not q:
                    continue
                if end is not None and i and perf() > end:
                    self.budget_hits += 1
                    return
                served = True
                i += 1
                yield q.popleft()
                if i >= limit:
                    return
            if not served:
                return

    def __len__(self) -> int:
        """Entries in the backlogs (not counting what Zenoh's queues hold)."""
        return sum(len(q) for q in self._queues)
