"""How often the slave may change its model (issue 13, item 10). Functional core: time is an argument.

A model change re-forms the slave's estimator from its raw window on the
servo thread: 17 ms for six terms over a 1500-sample window when it was done
at once, so fifty changes a second made the slave miss a third of its
periods (it is now spread over ~30 periods, ``SlaveController.set_model``,
and still costs ~1 ms in the period it starts). Real changes
are rare (the operator adds an effect on the console; the master publishes
its model once a second, the same one, which costs nothing to refuse). So
the slave applies at most one change every ``min_interval_s``: a model that
arrives sooner waits, and a newer one replaces it while it waits (only the
newest matters, as for commands). The worst a flood of changes can cost the
servo is then one re-forming per interval.
"""

from __future__ import annotations

import math

__all__ = ["ModelGate", "MODEL_MIN_INTERVAL_S"]

MODEL_MIN_INTERVAL_S = 1.0


class ModelGate:
    """``offer(msg)`` every decoded ``model`` message; ``take(t)`` each period gives the one to apply now, if
    any; ``applied(t)`` when the slave really changed its model (a re-publication of the current one does not
    count)."""

    def __init__(self, min_interval_s: float = MODEL_MIN_INTERVAL_S):
        if not (math.isfinite(min_interval_s) and min_interval_s >= 0.0):
            raise ValueError(f"min_interval_s must be finite and >= 0, got {min_interval_s!r}")
        self.min_interval_s = float(min_interval_s)
        self._pending: dict | None = None
        self._last_t = -math.inf
        self.deferred = 0     # offers that had to wait
        self.superseded = 0   # offers replaced by a newer one before they were applied

    def offer(self, t_s: float, msg: dict) -> None:
        """A decoded model message (``model_id`` an int): kept if newer than the one waiting, or ``renumbered`` (a
        restarted master's, or one that took the id guard over: its numbers are the ones that count now)."""
        if self._pending is not None:
            if int(msg["model_id"]) <= int(self._pending["model_id"]) and not msg.get("renumbered"):
                return  # not newer than the one waiting: nothing to change
            self.superseded += 1
        elif t_s - self._last_t < self.min_interval_s:
            self.deferred += 1
        self._pending = msg

    def take(self, t_s: float) -> dict | None:
        if self._pending is None or t_s - self._last_t < self.min_interval_s:
            return None
        msg, self._pending = self._pending, None
        return msg

    def applied(self, t_s: float) -> None:
        self._last_t = t_s

    @property
    def waiting(self) -> bool:
        return self._pending is not None
