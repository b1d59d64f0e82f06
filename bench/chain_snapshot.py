"""Snapshot of the recommendation chain on the accuracy benchmark's records, and a comparison of two snapshots.

For checking that a speed-up changes no result (issue 12)::

    .venv/bin/python bench/chain_snapshot.py run --n 40 --seed 2 --json before.json
    ... change the code ...
    .venv/bin/python bench/chain_snapshot.py run --n 40 --seed 2 --json after.json
    .venv/bin/python bench/chain_snapshot.py compare before.json after.json

``run`` makes the records of ``bench_diagnosis_accuracy.py`` (same generators, seeds and cases), follows the chain
on each (``follow_recommendations``) and keeps, per record, the effects added, the last recommendation and its text,
the final model (specs, delay, rest position, contact shifts, θ, held-out error) and the CPU time (prepare + chain,
``time.process_time``, one BLAS thread). ``compare`` says which records differ: sets, recommendations, specs must be
equal, numbers equal to ``--rtol`` (relative; 1e-6). Exit status 1 when any record differs.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_diagnosis_accuracy as B  # noqa: E402  (sets one BLAS thread per process)

from common import diagnosis as D  # noqa: E402


def snapshot(job):
    i, gen, seed, max_steps = job
    rng = np.random.default_rng(seed)
    category, effects = B.draw_case(rng, gen)
    out = {"i": i, "generator": gen, "seed": seed, "effects": list(effects)}
    try:
        t, x, f, *_ = B.MAKERS[gen](rng, seed, effects)
        t0 = time.process_time()
        prep = D.prepare(t, x, f)
        add, dg = D.follow_recommendations(prep, max_steps)
        out["time_s"] = time.process_time() - t0
    except Exception as e:  # kept as it is: the same error before and after is the same result
        out["error"] = f"{type(e).__name__}: {e}".splitlines()[0][:300]
        return out
    final = dg.fit
    st = final.state
    out.update({
        "added": list(add), "recommendation": dg.recommendation, "recommendation_text": dg.recommendation_text,
        "recommended_set": list(dg.recommended_set), "specs": list(st.specs), "force_delay_s": float(st.force_delay_s),
        "rest_position_m": None if st.rest_position_m is None else float(st.rest_position_m),
        "contact_shift_m": np.atleast_1d(np.asarray(st.contact_shift_m, float)).tolist(),
        "param_names": list(final.param_names), "theta": [float(v) for v in final.theta],
        "rms_error_N": float(final.rms_error_N),
        "candidates": [[c.effect, c.variant, float(c.rms_error_N)] for c in dg.candidates],
    })
    return out


def run(a) -> int:
    gens = a.generators.split(",")
    bad = {"holdout2", "mujoco"} & set(gens)
    if bad:
        raise SystemExit(f"hold-out generators not allowed here: {', '.join(sorted(bad))}")
    jobs = [(i, gens[i % len(gens)], a.seed * 1_000_003 + i, a.max_steps) for i in range(a.n)]
    with mp.get_context("spawn").Pool(a.jobs) as pool:
        recs = sorted(pool.map(snapshot, jobs, chunksize=1), key=lambda r: r["i"])
    ts = [r["time_s"] for r in recs if "time_s" in r]
    summary = {"n": len(recs), "errors": sum("error" in r for r in recs),
               "time_median_s": float(np.median(ts)), "time_p90_s": float(np.quantile(ts, 0.9)),
               "time_total_s": float(np.sum(ts))}
    Path(a.json).write_text(json.dumps({"summary": summary, "records": recs}, indent=1))
    print(json.dumps(summary))
    return 0


def _close(u, v, rtol) -> bool:
    if isinstance(u, list) and isinstance(v, list):
        return len(u) == len(v) and all(_close(p, q, rtol) for p, q in zip(u, v))
    if isinstance(u, float) and isinstance(v, float):
        return u == v or abs(u - v) <= rtol * max(abs(u), abs(v))
    return u == v


EXACT = ("error", "added", "recommendation", "recommended_set", "specs", "param_names")
NUMBERS = ("force_delay_s", "rest_position_m", "contact_shift_m", "theta", "rms_error_N", "candidates")


def compare(a) -> int:
    r0 = json.loads(Path(a.before).read_text())["records"]
    r1 = json.loads(Path(a.after).read_text())["records"]
    diff = 0
    worst = 0.0
    for p, q in zip(r0, r1):
        bad = [k for k in EXACT if p.get(k) != q.get(k)]
        bad += [k for k in NUMBERS if not _close(p.get(k), q.get(k), a.rtol)]
        if p.get("theta") and q.get("theta") and len(p["theta"]) == len(q["theta"]):
            worst = max(worst, max(abs(u - v) / max(abs(u), abs(v), 1e-300) for u, v in zip(p["theta"], q["theta"])))
        if p.get("recommendation_text") != q.get("recommendation_text"):
            bad.append("recommendation_text (wording only?)")
        if bad:
            diff += 1
            print(f"record {p['i']} ({p['generator']}): differs in {', '.join(bad)}")
    print(f"{len(r0)} records, {diff} differ (sets, recommendations, specs exact; numbers to rtol {a.rtol:g}); "
          f"largest relative θ difference {worst:.2g}")
    return 1 if diff or len(r0) != len(r1) else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--n", type=int, default=40)
    r.add_argument("--seed", type=int, default=2)
    r.add_argument("--generators", default="sim,csvgen,impact,holdout")
    r.add_argument("--jobs", type=int, default=2)
    r.add_argument("--max-steps", type=int, default=6)
    r.add_argument("--json", required=True)
    c = sub.add_parser("compare")
    c.add_argument("before")
    c.add_argument("after")
    c.add_argument("--rtol", type=float, default=1e-6)
    a = ap.parse_args(argv)
    return run(a) if a.cmd == "run" else compare(a)


if __name__ == "__main__":
    sys.exit(main())
