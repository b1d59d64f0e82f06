"""What a model change costs the slave's servo period (lock-step, no network).

Run:  python bench/bench_model_change.py [--repeat 10]

A ``SlaveController`` presses a spring-damper until its SALS raw window is
full (1500 samples), then is sent model changes of eight terms (nine
parameters, 55 sums), alternately ending in ``cubic_stiffness`` and
``stribeck``. For each change, in the same process and side by side:

* ``on_model_ms``: the call that screens the message and starts the change
  (regressors of the raw window, checks);
* ``forming_max_ms`` / ``forming_median_ms``: the slowest and the median
  servo period (``step``) while the new sums are formed, and
  ``forming_periods``, how many periods that took;
* ``steady_median_ms`` / ``steady_max_ms``: periods with no change under way
  (200 before each change);
* ``at_once_ms``: ``SlidingLeastSquares.from_samples`` over the same window,
  what one period cost when a change was formed at once (before 12-25).

Prints one JSON object: the medians over ``--repeat`` changes and their
ratio ``at_once / forming_max``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from common.sals import SlidingLeastSquares  # noqa: E402
from slave.hal import SensorReading  # noqa: E402
from slave.servo import SlaveController, SlaveParams  # noqa: E402

DT = 0.001
EIGHT = ["mass", "damping", "stiffness", "coulomb", "hunt_crossley", "preload", "quadratic_damping",
         "cubic_stiffness"]


def reading(t: float, x_c: float = 0.05, k: float = 500.0, b: float = 5.0) -> SensorReading:
    """Free until 0.2 s, then a slow sine pressing a spring-damper at x_c."""
    if t < 0.2:
        return SensorReading(t, x_c - 0.002, 0.0)
    w = 2 * math.pi * 0.7
    x = x_c + 0.004 + 0.003 * math.sin(w * (t - 0.2))
    return SensorReading(t, x, k * (x - x_c) + b * 0.003 * w * math.cos(w * (t - 0.2)))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=10, help="model changes measured")
    a = ap.parse_args(argv)
    s = SlaveController(SlaveParams(), DT)
    k = 0
    while len(s._raw) < s.p.sals.window:
        s.step(k * DT, reading(k * DT))
        k += 1
    rows = []
    for rep in range(a.repeat):
        steady = []
        for _ in range(200):
            t0 = time.perf_counter()
            s.step(k * DT, reading(k * DT))
            steady.append(time.perf_counter() - t0)
            k += 1
        terms = EIGHT if rep % 2 == 0 else EIGHT[:-1] + ["stribeck"]
        t0 = time.perf_counter()
        assert s.on_model(k * DT, {"model_id": rep + 1, "terms": terms})
        on_model = time.perf_counter() - t0
        forming = []
        while s.model_forming:
            t0 = time.perf_counter()
            s.step(k * DT, reading(k * DT))
            forming.append(time.perf_counter() - t0)
            k += 1
        raw = np.asarray(s._raw)
        regs = s.model.regressors(raw[:, 0], raw[:, 1], raw[:, 2])
        t0 = time.perf_counter()
        SlidingLeastSquares.from_samples(regs, raw[:, 3], s.p.sals.window, cond_limit=s.p.sals.cond_limit)
        at_once = time.perf_counter() - t0
        rows.append({"on_model_ms": on_model * 1e3, "forming_max_ms": max(forming) * 1e3,
                     "forming_median_ms": statistics.median(forming) * 1e3, "forming_periods": len(forming),
                     "steady_median_ms": statistics.median(steady) * 1e3, "steady_max_ms": max(steady) * 1e3,
                     "at_once_ms": at_once * 1e3})
    med = {key: round(statistics.median(r[key] for r in rows), 3) for key in rows[0]}
    out = {"bench": "model_change", "changes": a.repeat, "window": s.p.sals.window,
           "sums": (s.model.n_params + 1) * (s.model.n_params + 2) // 2, "median": med,
           "at_once_over_forming_max": round(med["at_once_ms"] / med["forming_max_ms"], 2),
           "python": platform.python_version(), "cpus": os.cpu_count()}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
