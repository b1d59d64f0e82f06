"""Link-emulator core: a seeded, clock-free delay line per channel.

Functional core (see ARCHITECTURE.md): nothing here reads a clock, opens a
socket or starts a thread. Time is an argument in seconds on whatever
monotonic time base the caller uses (virtual time in ``teleop sim``,
``time.monotonic()`` in ``teleop netem``). The same object therefore serves as
the simulator's lock-step delay line and as the scheduler of the Zenoh shaping
process, which calls ``offer`` from its receive path, sleeps until
``next_due_time()`` and forwards what ``pop_due`` returns.

What happens to one offered message (order matters, it is netem's order)
-----------------------------------------------------------------------
1. **duplicate**: with probability ``duplicate`` a second copy is made.
   Each copy then goes through steps 2-5 on its own (netem re-enqueues the
   clone the same way), so ``offer`` schedules zero, one or two deliveries.
2. **loss**: the copy is dropped (``stats.lost``). Without correlation each
   copy is lost independently with probability ``loss``. With
   ``loss_correlation = ρ > 0`` losses come from a two-state Gilbert chain
   (Good: deliver, Bad: drop) with P(Good→Bad) = (1-ρ)·loss and
   P(Bad→Good) = (1-ρ)·(1-loss): its long-run loss rate is exactly ``loss``,
   the lag-1 correlation of the lost/not-lost sequence is exactly ρ, and the
   mean burst length is 1/((1-ρ)(1-loss)) messages. ρ = 0 is the Bernoulli
   case. (netem's own "loss 1% 25%" correlation does not keep the mean; its
   ``loss gemodel p r`` is this chain, and ``tc_command`` emits that.)
3. **queue limit**: if ``held`` (messages scheduled and not yet popped)
   already equals the queue limit, the copy is dropped (``stats.overflow``).
4. **reorder** (Linux netem semantics, gap 1): with probability ``reorder``
   the copy is due *at its offer time* -- it skips the delay, the jitter, the
   FIFO rule and the rate queue, and so overtakes everything in flight
   (``stats.reordered`` counts copies that took this path, whether or not
   anything was in flight to overtake). It does not hold back later copies.
   With ``delay_s == 0`` and no jitter it changes nothing.
5. **delay, jitter, FIFO, rate** for the other copies::

       d     = max(0, delay_s + jitter_s · Z)          # never below 0
       base  = t_offer + d
       rate_bps == 0, allow_reorder_by_jitter: due = base
       rate_bps == 0, FIFO (default):          due = max(base, tail)
       rate_bps  > 0:                          due = max(base, tail) + 8·size/rate_bps
       tail  = due                             # last due time of the FIFO

   Z per distribution: ``"none"``: 0. ``"uniform"``: uniform on [-1, 1], so
   delay ± ``jitter_s`` (netem's jitter without a distribution table; std
   jitter_s/√3). ``"normal"``: N(0, 1), std ``jitter_s``. ``"pareto"``: a
   Pareto(α = 3) variable shifted and scaled to mean 0 and std 1: it never
   goes below -0.577 and has a heavy upper tail (P(Z > 10) ≈ 1e-3, against
   1e-23 for the normal); its median is -0.277 and its 99th percentile
   3.63. The mean delay is ``delay_s`` except where the clamp at 0 or the
   FIFO rule adds to it.

   FIFO (``allow_reorder_by_jitter=False``, the default) means a copy is never
   delivered before one offered earlier (except copies sent by the reorder
   path): a late copy holds back those behind it, as in a single queue. When
   jitter_s is comparable to the message spacing this adds delay and makes
   delivery bursty: at 1 kHz, normal jitter of 1 ms adds 0.2 ms on average,
   5 ms adds 4.5 ms (pareto 5 ms: +10 ms, std 21 ms, from head-of-line
   blocking behind the tail), and most ticks then deliver nothing while some
   deliver 10-20 messages at once.
   ``allow_reorder_by_jitter=True`` lets each copy keep its own jittered
   delay, so jitter reorders (netem's tfifo without ``rate``).

   The rate rule is netem's (``net/sched/sch_netem.c``): a copy is handed
   over no earlier than its delayed time and only after the previous one
   finished, then takes ``8·size/rate_bps`` seconds. With constant delay it is
   the same as serialising at the sender and then propagating; in every case
   the delivered throughput never exceeds ``rate_bps`` (consecutive due times
   are at least one serialisation time apart; reorder-path copies bypass the
   rate queue, as in netem). With ``rate_bps > 0`` the
   delivery order is always FIFO, whatever ``allow_reorder_by_jitter`` says.

Delivery
--------
``pop_due(t)`` returns, in delivery order (due time, then offer order), every
copy with due time <= ``t + due_tolerance_s``. The tolerance (1 µs by
default) absorbs float rounding in lock-step clocks: ``k·0.001 + 60.0`` is
larger than ``(k + 60000)·0.001`` for about 5 % of k, and without it a
simulator stepping at 1 kHz would get those messages one tick late. Due times
themselves are exact: with constant delay, due == offer time + ``delay_s``.

Memory and cost
---------------
One heap entry ``(due_s, counter, payload)`` per copy in flight: memory is
O(held) -- delay × message rate in steady state -- and ``offer``/``pop_due``
cost O(log held) per copy. The counter breaks ties in offer order and keeps
payloads out of comparisons. ``queue_limit`` bounds ``held``.

Randomness
----------
Deterministic for a seed. Each effect (duplicate, loss, reorder, jitter) has
its own ``random.Random`` stream seeded from a string derived from the seed,
and only ``random()`` is used (the one method whose sequence Python promises
to keep across versions). Per copy, every enabled effect draws whether or not
an earlier step dropped the copy, so e.g. turning loss on does not change the
jitter that each copy gets (common random numbers across experiment arms).

Not thread-safe: the shell serialises calls (a lock, or one loop that owns
the shaper). After an ``offer`` the next due time may have moved earlier
(reorder path, delay 0): a sleeping timer loop should re-read
``next_due_time()``. Payloads are delivered as the same object; a duplicated
mutable payload is the same object twice.
"""

from __future__ import annotations

import hashlib
import heapq
import math
import random
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Callable, Iterator, Mapping

__all__ = [
    "JITTER_DISTRIBUTIONS",
    "CHANNELS",
    "DUE_TOLERANCE_S",
    "ShapeConfig",
    "ShaperStats",
    "ChannelShaper",
    "LinkConfig",
    "Link",
    "validate_field",
    "channel_seed",
]

JITTER_DISTRIBUTIONS = ("none", "uniform", "normal", "pareto")

#: direction -> its channels. m2s: master → slave, s2m: slave → master.
CHANNELS: dict[str, tuple[str, ...]] = {
    "m2s": ("cmd", "model"),
    "s2m": ("state", "params", "frame"),
}

#: pop_due(t) also releases copies due up to this much after t (float rounding).
DUE_TOLERANCE_S = 1e-6

_PARETO_ALPHA = 3.0
_PARETO_MEAN = _PARETO_ALPHA / (_PARETO_ALPHA - 1.0)  # 1.5 for xm = 1
_PARETO_STD = math.sqrt(_PARETO_ALPHA / ((_PARETO_ALPHA - 1.0) ** 2 * (_PARETO_ALPHA - 2.0)))  # √3/2
_TWO_PI = 2.0 * math.pi


# ---------------------------------------------------------------- validation


def _number(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"must be finite, got {value!r}")
    return x


def _non_negative(value: object) -> float:
    x = _number(value)
    if x < 0.0:
        raise ValueError(f"must be >= 0, got {value!r}")
    return x


def _probability(value: object) -> float:
    x = _number(value)
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"must be a probability in [0, 1], got {value!r}")
    return x


def _correlation(value: object) -> float:
    x = _number(value)
    if not 0.0 <= x < 1.0:
        raise ValueError(f"must be in [0, 1), got {value!r}")
    return x


def _jitter(value: object) -> str:
    if value not in JITTER_DISTRIBUTIONS:
        raise ValueError(f"must be one of {', '.join(JITTER_DISTRIBUTIONS)}, got {value!r}")
    return str(value)


def _boolean(value: object) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"must be true or false, got {value!r}")
    return value


def _queue_limit(value: object) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"must be a whole number of messages (or unset), got {value!r}")
    if value < 1:
        raise ValueError(f"must be >= 1, got {value!r}")
    return int(value)


def _positive(value: object) -> float:
    x = _number(value)
    if x <= 0.0:
        raise ValueError(f"must be > 0, got {value!r}")
    return x


_FIELD_CHECKS: dict[str, Callable[[object], Any]] = {
    "delay_s": _non_negative,
    "jitter": _jitter,
    "jitter_s": _non_negative,
    "loss": _probability,
    "loss_correlation": _correlation,
    "duplicate": _probability,
    "reorder": _probability,
    "allow_reorder_by_jitter": _boolean,
    "rate_bps": _non_negative,
    "queue_limit": _queue_limit,
    "expected_rate_hz": _positive,
}


def validate_field(name: str, value: object) -> Any:
    """Normalised value of ShapeConfig field ``name``; ValueError(problem) if bad.

    The message says what is wrong with the value but not where it came from;
    callers (ShapeConfig, the TOML loader) prefix the field or key name.
    KeyError if ``name`` is not a field.
    """
    return _FIELD_CHECKS[name](value)


# ---------------------------------------------------------------- config


@dataclass(frozen=True)
class ShapeConfig:
    """Impairments of one channel in one direction (see the module docstring).

    delay_s: constant one-way delay [s], >= 0 (60 s and beyond are fine).
    jitter: "none" | "uniform" | "normal" | "pareto"; jitter_s its scale [s]
        (uniform: ± jitter_s; normal and pareto: standard deviation).
    loss: probability a copy is dropped; loss_correlation: ρ of the Gilbert
        chain in [0, 1), 0 = independent losses.
    duplicate: probability a second copy is made.
    reorder: probability a copy is due at once, skipping delay and queue.
    allow_reorder_by_jitter: False (default) keeps FIFO order under jitter.
    rate_bps: bottleneck [bit/s], 0 = unlimited; needs message sizes.
    queue_limit: max copies held; None = ``effective_queue_limit``'s default.
    expected_rate_hz: messages/s the channel carries, only used for that
        default.
    """

    delay_s: float = 0.0
    jitter: str = "none"
    jitter_s: float = 0.0
    loss: float = 0.0
    loss_correlation: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    allow_reorder_by_jitter: bool = False
    rate_bps: float = 0.0
    queue_limit: int | None = None
    expected_rate_hz: float = 1000.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            try:
                normalised = validate_field(f.name, value)
            except ValueError as exc:
                raise ValueError(f"ShapeConfig.{f.name} {exc}") from None
            object.__setattr__(self, f.name, normalised)
        if self.jitter == "none" and self.jitter_s > 0.0:
            raise ValueError(
                f"ShapeConfig.jitter_s={self.jitter_s!r} has no effect with jitter='none'; "
                "set jitter to uniform, normal or pareto, or jitter_s to 0"
            )

    @property
    def effective_queue_limit(self) -> int:
        """``queue_limit`` if set, else room for twice the copies in flight.

        Copies in flight ≈ expected_rate_hz × (1 + duplicate) × (delay_s +
        10·jitter_s + 1 s); the default is twice that and at least 1000
        (netem's default). 1 kHz at 60 s gives 122 000.
        """
        if self.queue_limit is not None:
            return self.queue_limit
        span_s = self.delay_s + (10.0 * self.jitter_s if self.jitter != "none" else 0.0) + 1.0
        in_flight = self.expected_rate_hz * (1.0 + self.duplicate) * span_s
        return max(1000, math.ceil(2.0 * in_flight))

    def replace(self, **changes: Any) -> "ShapeConfig":
        """A copy with some fields changed (validated again)."""
        values = asdict(self)
        for name in changes:
            if name not in values:
                raise ValueError(f"ShapeConfig has no field {name!r}")
        values.update(changes)
        return ShapeConfig(**values)


@dataclass(frozen=True)
class ShaperStats:
    """Counters of one shaper; copies, not offers, except ``offered``.

    Invariant: offered + duplicated == delivered + lost + overflow + held.
    ``over_budget``: the copies of ``overflow`` refused by the byte budget
    (``byte_limit``); ``held_bytes``: the bytes held now (0 without a budget).
    """

    offered: int = 0
    delivered: int = 0
    lost: int = 0
    duplicated: int = 0
    reordered: int = 0
    overflow: int = 0
    held: int = 0
    max_held: int = 0
    over_budget: int = 0
    held_bytes: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


# ---------------------------------------------------------------- shaper


def _stream(seed: int, purpose: str) -> random.Random:
    return random.Random(f"teleop-netem:{seed}:{purpose}")


class ChannelShaper:
    """Delay line for one channel: ``offer`` in, ``pop_due`` out.

    ``seed`` makes every random decision reproducible (see module docstring).
    """

    __slots__ = (
        "config", "seed", "due_tolerance_s", "_heap", "_counter", "_tail_s", "_limit",
        "_delay_s", "_jitter_kind", "_jitter_s", "_loss", "_p_good_to_bad", "_p_bad_to_good",
        "_bad", "_duplicate", "_reorder", "_fifo", "_rate_bps",
        "_rng_dup", "_rng_loss", "_rng_reorder", "_rng_jitter",
        "_offered", "_delivered", "_lost", "_duplicated", "_reordered", "_overflow", "_max_held",
        "_byte_limit", "_held_bytes", "_sizes", "_over_budget",
    )

    def __init__(self, config: ShapeConfig, seed: int = 0, *, due_tolerance_s: float = DUE_TOLERANCE_S,
                 byte_limit: int | None = None):
        """``byte_limit``: most payload bytes held at once (each copy counted); a copy beyond it is an overflow,
        counted in ``over_budget`` too, and ``offer`` needs ``size_bytes`` as with a rate (issue 13, item 9)."""
        if not isinstance(config, ShapeConfig):
            raise ValueError(f"ChannelShaper config must be a ShapeConfig, got {type(config).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f"ChannelShaper seed must be an int, got {seed!r}")
        try:
            self.due_tolerance_s = _non_negative(due_tolerance_s)
        except ValueError as exc:
            raise ValueError(f"ChannelShaper due_tolerance_s {exc}") from None
        self.config = config
        self.seed = seed
        self._heap: list[tuple[float, int, object]] = []
        self._counter = 0
        self._tail_s = -math.inf  # due time of the last FIFO copy
        self._limit = config.effective_queue_limit

        self._delay_s = config.delay_s
        self._jitter_kind = config.jitter if config.jitter_s > 0.0 else "none"
        self._jitter_s = config.jitter_s
        self._loss = config.loss
        rho = config.loss_correlation
        self._p_good_to_bad = (1.0 - rho) * config.loss
        self._p_bad_to_good = (1.0 - rho) * (1.0 - config.loss)
        self._duplicate = config.duplicate
        self._reorder = config.reorder
        self._fifo = not config.allow_reorder_by_jitter
        self._rate_bps = config.rate_bps

        self._rng_dup = _stream(seed, "duplicate")
        self._rng_loss = _stream(seed, "loss")
        self._rng_reorder = _stream(seed, "reorder")
        self._rng_jitter = _stream(seed, "jitter")
        # start the Gilbert chain in its stationary distribution
        self._bad = self._loss > 0.0 and self._rng_loss.random() < self._loss

        self._offered = self._delivered = self._lost = 0
        self._duplicated = self._reordered = self._overflow = self._max_held = 0
        if byte_limit is not None and (isinstance(byte_limit, bool) or not isinstance(byte_limit, int)
                                       or byte_limit < 0):
            raise ValueError(f"ChannelShaper byte_limit must be an int >= 0 or None, got {byte_limit!r}")
        self._byte_limit = byte_limit
        self._held_bytes = self._over_budget = 0
        self._sizes: dict[int, int] = {}  # counter -> size, only with a byte limit

    # -- input ---------------------------------------------------------------

    def offer(self, t_s: float, payload: object, size_bytes: int | None = None) -> None:
        """Accept ``payload`` sent at ``t_s``; schedules 0, 1 or 2 deliveries.

        ``size_bytes`` is only needed when ``rate_bps > 0``; it defaults to
        ``len(payload)`` for bytes, bytearray and memoryview (``nbytes``).
        """
        if not math.isfinite(t_s):
            raise ValueError(f"offer t_s must be finite, got {t_s!r}")
        if self._rate_bps > 0.0 or self._byte_limit is not None:
            size_bytes = self._size_of(payload, size_bytes)
        self._offered += 1
        if self._duplicate > 0.0 and self._rng_dup.random() < self._duplicate:
            self._duplicated += 1
            self._schedule(t_s, payload, size_bytes)
        self._schedule(t_s, payload, size_bytes)

    @staticmethod
    def _size_of(payload: object, size_bytes: int | None) -> int:
        if size_bytes is None:
            if isinstance(payload, (bytes, bytearray)):
                return len(payload)
            if isinstance(payload, memoryview):
                return payload.nbytes
            raise ValueError(
                f"offer size_bytes is required for a {type(payload).__name__} payload when rate_bps > 0"
            )
        if isinstance(size_bytes, bool) or not isinstance(size_bytes, int) or size_bytes < 0:
            raise ValueError(f"offer size_bytes must be an int >= 0, got {size_bytes!r}")
        return size_bytes

    def _jitter_sample(self) -> float:
        """Z · jitter_s with Z of mean 0 and std 1 (uniform: ± jitter_s)."""
        rng = self._rng_jitter
        kind = self._jitter_kind
        if kind == "normal":  # Box-Muller from two random() draws
            radius = math.sqrt(-2.0 * math.log(1.0 - rng.random()))
            return self._jitter_s * radius * math.cos(_TWO_PI * rng.random())
        if kind == "uniform":
            return self._jitter_s * (2.0 * rng.random() - 1.0)
        # pareto: X = (1-u)^(-1/α) ≥ 1, then standardised
        x = (1.0 - rng.random()) ** (-1.0 / _PARETO_ALPHA)
        return self._jitter_s * (x - _PARETO_MEAN) / _PARETO_STD

    def _schedule(self, t_s: float, payload: object, size_bytes: int | None) -> None:
        # draw for every enabled effect first (common random numbers)
        lost = False
        if self._loss > 0.0:  # Gilbert chain step: lost iff in Bad after the transition
            u = self._rng_loss.random()
            self._bad = (u >= self._p_bad_to_good) if self._bad else (u < self._p_good_to_bad)
            lost = self._bad
        reordered = self._reorder > 0.0 and self._rng_reorder.random() < self._reorder
        jitter_s = self._jitter_sample() if self._jitter_kind != "none" else 0.0

        if lost:
            self._lost += 1
            return
        heap = self._heap
        if len(heap) >= self._limit:
            self._overflow += 1
            return
        if self._byte_limit is not None:
            if self._held_bytes + size_bytes > self._byte_limit:
                self._overflow += 1
                self._over_budget += 1
                return
            self._held_bytes += size_bytes
            self._sizes[self._counter + 1] = size_bytes
        if reordered:
            self._reordered += 1
            due_s = t_s
        else:
            delay_s = self._delay_s + jitter_s
            due_s = t_s + (delay_s if delay_s > 0.0 else 0.0)
            if self._rate_bps > 0.0:
                if self._tail_s > due_s:
                    due_s = self._tail_s
                due_s += 8.0 * size_bytes / self._rate_bps
                self._tail_s = due_s
            elif self._fifo:
                if self._tail_s > due_s:
                    due_s = self._tail_s
                else:
                    self._tail_s = due_s
        self._counter += 1
        heapq.heappush(heap, (due_s, self._counter, payload))
        if len(heap) > self._max_held:
            self._max_held = len(heap)

    # -- output --------------------------------------------------------------

    def pop_due(self, t_s: float) -> list[object]:
        """Payloads due at or before ``t_s`` (+ tolerance), in delivery order."""
        heap = self._heap
        limit_s = t_s + self.due_tolerance_s
        out = []
        if self._byte_limit is not None:
            sizes = self._sizes
            while heap and heap[0][0] <= limit_s:
                _, k, payload = heapq.heappop(heap)
                self._held_bytes -= sizes.pop(k)
                out.append(payload)
        while heap and heap[0][0] <= limit_s:
            out.append(heapq.heappop(heap)[2])
        self._delivered += len(out)
        return out

    def pop_due_timed(self, t_s: float) -> list[tuple[float, object]]:
        """Like ``pop_due`` but as ``(due_s, payload)`` pairs (for logs and tests)."""
        heap = self._heap
        limit_s = t_s + self.due_tolerance_s
        out = []
        sizes = self._sizes if self._byte_limit is not None else None
        while heap and heap[0][0] <= limit_s:
            due_s, k, payload = heapq.heappop(heap)
            if sizes is not None:
                self._held_bytes -= sizes.pop(k)
            out.append((due_s, payload))
        self._delivered += len(out)
        return out

    def next_due_time(self) -> float | None:
        """Due time [s] of the next delivery, None when nothing is held."""
        return self._heap[0][0] if self._heap else None

    def __len__(self) -> int:
        return len(self._heap)

    @property
    def queue_limit(self) -> int:
        return self._limit

    @property
    def stats(self) -> ShaperStats:
        """A snapshot of the counters."""
        return ShaperStats(
            offered=self._offered,
            delivered=self._delivered,
            lost=self._lost,
            duplicated=self._duplicated,
            reordered=self._reordered,
            overflow=self._overflow,
            held=len(self._heap),
            max_held=self._max_held,
            over_budget=self._over_budget,
            held_bytes=self._held_bytes,
        )

    def __repr__(self) -> str:
        return f"ChannelShaper({self.config!r}, seed={self.seed}, held={len(self._heap)})"


# ---------------------------------------------------------------- link


def _check_channel(direction: str, channel: str | None = None) -> None:
    if direction not in CHANNELS:
        raise ValueError(f"unknown direction {direction!r} (expected {' or '.join(CHANNELS)})")
    if channel is not None and channel not in CHANNELS[direction]:
        raise ValueError(
            f"unknown channel {direction}.{channel!s} (expected one of {', '.join(CHANNELS[direction])})"
        )


@dataclass(frozen=True)
class LinkConfig:
    """ShapeConfigs for every channel: channel, else its direction, else default.

    ``directions`` maps "m2s"/"s2m" to a ShapeConfig; ``channels`` maps
    ``(direction, channel)`` pairs to one. The fallback is whole-object; the
    TOML loader (netem.config) merges field by field and fills ``channels``.
    """

    default: ShapeConfig = field(default_factory=ShapeConfig)
    directions: Mapping[str, ShapeConfig] = field(default_factory=dict)
    channels: Mapping[tuple[str, str], ShapeConfig] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.default, ShapeConfig):
            raise ValueError(f"LinkConfig.default must be a ShapeConfig, got {type(self.default).__name__}")
        for direction, cfg in self.directions.items():
            _check_channel(direction)
            if not isinstance(cfg, ShapeConfig):
                raise ValueError(f"LinkConfig.directions[{direction!r}] must be a ShapeConfig")
        for key, cfg in self.channels.items():
            if not (isinstance(key, tuple) and len(key) == 2):
                raise ValueError(f"LinkConfig.channels keys are (direction, channel) pairs, got {key!r}")
            _check_channel(*key)
            if not isinstance(cfg, ShapeConfig):
                raise ValueError(f"LinkConfig.channels[{key!r}] must be a ShapeConfig")
        object.__setattr__(self, "directions", dict(self.directions))
        object.__setattr__(self, "channels", dict(self.channels))

    def resolve(self, direction: str, channel: str) -> ShapeConfig:
        _check_channel(direction, channel)
        if (direction, channel) in self.channels:
            return self.channels[(direction, channel)]
        return self.directions.get(direction, self.default)


def channel_seed(seed: int, direction: str, channel: str) -> int:
    """Stable per-channel seed (not ``hash()``, which is salted per process)."""
    digest = hashlib.sha256(f"{seed}/{direction}/{channel}".encode()).digest()
    return int.from_bytes(digest[:8], "big")


class Link:
    """One ChannelShaper per (direction, channel) of CHANNELS, each seeded apart."""

    def __init__(self, config: LinkConfig | ShapeConfig | None = None, seed: int = 0, *,
                 byte_limit: int | None = None):
        if config is None:
            config = LinkConfig()
        elif isinstance(config, ShapeConfig):
            config = LinkConfig(default=config)
        elif not isinstance(config, LinkConfig):
            raise ValueError(f"Link config must be a LinkConfig or ShapeConfig, got {type(config).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f"Link seed must be an int, got {seed!r}")
        self.config = config
        self.seed = seed
        self._shapers = {
            (d, c): ChannelShaper(config.resolve(d, c), channel_seed(seed, d, c), byte_limit=byte_limit)
            for d, chans in CHANNELS.items()
            for c in chans
        }

    def shaper(self, direction: str, channel: str) -> ChannelShaper:
        _check_channel(direction, channel)
        return self._shapers[(direction, channel)]

    def __iter__(self) -> Iterator[tuple[str, str, ChannelShaper]]:
        for (d, c), s in self._shapers.items():
            yield d, c, s

    def next_due_time(self) -> float | None:
        """Earliest due time over all channels (one timer loop can serve all)."""
        times = [t for s in self._shapers.values() if (t := s.next_due_time()) is not None]
        return min(times) if times else None

    def stats(self) -> dict[str, ShaperStats]:
        """``{"m2s.cmd": ShaperStats, ...}``."""
        return {f"{d}.{c}": s.stats for (d, c), s in self._shapers.items()}
