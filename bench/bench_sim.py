"""sim_speed of `teleop sim` (simulated seconds per wall second), paper scenario.

    .venv/bin/python bench/bench_sim.py [--repeat 3]

Prints one JSON line per correction mode with the median over repeats.
"""
import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.app import scenario  # noqa: E402
from common.app.lockstep import run  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scenario", default="paper")
    a = ap.parse_args()
    for corr in ("full", "none"):
        speeds = []
        for _ in range(a.repeat):
            sc = scenario.load(a.scenario, {"correction": corr})
            t0 = time.perf_counter()
            r = run(sc)
            speeds.append(sc.duration_s / (time.perf_counter() - t0))
        print(json.dumps({"bench": "sim_speed", "scenario": a.scenario, "correction": corr, "duration_s": sc.duration_s,
                          "median_sim_speed": round(statistics.median(speeds), 2), "min": round(min(speeds), 2),
                          "max": round(max(speeds), 2), "repeat": a.repeat}))


if __name__ == "__main__":
    main()
