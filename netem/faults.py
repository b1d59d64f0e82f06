"""Run-time link faults: cut, hold and pass per direction (the decisions of ``teleop netem --control``).

Functional core: no clock, no thread; the node passes the time of each change and of each delivery.

* ``cut``: the link is down at its far end; every message that falls due is dropped (counted).
* ``hold``: store and forward; nothing is delivered, what falls due waits in the delay line, and
  ``pass`` releases the backlog at once, oldest first.
* ``pass``: normal shaping.

A released backlog is late because of the fault, not because of netem: :meth:`LinkFaults.counts_lateness`
tells the node which deliveries its forwarding-lateness statistics should count.
"""

from __future__ import annotations

import math

DIRECTIONS = ("m2s", "s2m")
MODES = ("cut", "hold", "pass")
ALIASES = {"restore": "pass", "up": "pass", "down": "cut", "drop": "cut"}
MAX_EVENTS = 1000


def parse_control(line: str):
    """'cut', 'hold m2s', 'pass s2m' ... -> (mode, directions) or None."""
    parts = line.lower().split()
    if not parts or len(parts) > 2:
        return None
    what = ALIASES.get(parts[0], parts[0])
    if what not in MODES:
        return None
    if len(parts) == 1 or parts[1] == "both":
        return what, DIRECTIONS
    if parts[1] in DIRECTIONS:
        return what, (parts[1],)
    return None


class LinkFaults:
    """The fault mode of each direction, the release times of held backlogs, and the counts."""

    def __init__(self) -> None:
        self.mode = {d: "pass" for d in DIRECTIONS}
        self.released_at = {d: -math.inf for d in DIRECTIONS}
        self.cut_dropped = {d: 0 for d in DIRECTIONS}
        self.events: list[dict] = []

    def apply(self, t_s: float, line: str):
        """Apply one control line at ``t_s``: ``(mode, directions)``, or None when the line is not understood."""
        change = parse_control(line)
        if change is None:
            return None
        what, dirs = change
        for d in dirs:
            if self.mode[d] == "hold" and what != "hold":
                self.released_at[d] = t_s  # the backlog goes out now: its lateness is the fault's, not ours
            self.mode[d] = what
        self.events.append({"t_s": round(t_s, 6), "mode": what, "directions": list(dirs)})
        if len(self.events) > MAX_EVENTS:
            del self.events[:MAX_EVENTS // 2]
        return change

    def held(self, direction: str) -> bool:
        return self.mode[direction] == "hold"

    def cut(self, direction: str) -> bool:
        return self.mode[direction] == "cut"

    def dropped(self, direction: str, n: int) -> None:
        """``n`` messages fell due while ``direction`` was cut."""
        self.cut_dropped[direction] += n

    def counts_lateness(self, direction: str, due_s: float) -> bool:
        """Whether a delivery due at ``due_s`` counts in the forwarding lateness (not part of a released backlog)."""
        return due_s >= self.released_at[direction]

    def summary(self) -> dict:
        return {"mode": dict(self.mode), "cut_dropped": dict(self.cut_dropped), "events": list(self.events)}
