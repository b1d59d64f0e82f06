"""Benchmark of ``teleop diagnose``: time against record length and library size.

Prints one JSON object per line:

* ``{"bench": "length", ...}``  for records of 37.5 s … 600 s at 1 kHz (the
  last is 10 minutes, 600k rows): CSV read, prepare (derivatives, contact
  episodes, phases), the floor (one least-squares fit of the base model on the
  same contact samples), the whole diagnosis with the whole library, and the
  total;
* ``{"bench": "library", ...}`` at one length, with the built-in library plus
  8, 16 or 32 synthetic user terms (registered like ``--effects-file`` terms);
* ``{"bench": "report", ...}``  the HTML page and plots for the 40 s and the longest record.

Rows carry CPU seconds (``time.process_time``, best of N: the machine is
shared) beside wall seconds, and issue 12's goals: 40 s → JSON in 0.5 s,
10 min in 3 s, the report at most 1 s more.

Data: ``tests/helpers/csvgen.py`` (hidden Coulomb friction), written as a plain CSV.

    .venv/bin/python bench/bench_diagnose.py [--lengths 40,75,150,300,600] [--library-at 600] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):   # as `teleop` (common/app/cli.py)
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.helpers import csvgen  # noqa: E402

from common.app import diagnose_cmd as CLI  # noqa: E402
from common import diagnosis as D  # noqa: E402
from common import terms as T  # noqa: E402


def _best(fn, repeat, clock=time.perf_counter):
    best = math.inf
    out = None
    for _ in range(repeat):
        t0 = clock()
        out = fn()
        best = min(best, clock() - t0)
    return best, out


# issue 12's speed goals, CPU seconds (prepare + diagnose; the HTML report on top)
GOALS_S = {40.0: 0.5, 600.0: 3.0}
REPORT_GOAL_S = 1.0


def _register_synthetic(k: int) -> list[str]:
    """k synthetic terms x^a·|ẋ|^b·sign(ẋ)^c, registered like user terms."""
    names = []
    combos = [(a, b, c) for a in (0.5, 1.0, 2.0, 4.0) for b in (0.0, 0.5, 1.0, 2.0) for c in (0, 1)]
    for i, (a, b, c) in enumerate(combos[:k]):
        name = f"bench_t{i}"

        def factory(a=a, b=b, c=c, name=name):
            def reg(x, xd, xdd):
                v = np.power(np.maximum(x, 0.0), a) * np.power(np.abs(xd), b)
                return v * np.tanh(xd / 0.002) if c else v

            def sc(x, xd, xdd):
                v = (max(x, 0.0) ** a) * (abs(xd) ** b)
                return (v * math.tanh(xd / 0.002) if c else v,)

            return T.Term(name=name, params=(name,), units=("N",), symbols=(f"x^{a}·|ẋ|^{b}",),
                          meaning="benchmark term", regressor=reg, scalar=sc, bounds=((-math.inf, math.inf),))

        T.register(name)(factory)
        names.append(name)
    return names


def bench_length(duration_s, repeat, tmp, library=None, tag="length"):
    rec = csvgen.generate(["coulomb"], seed=3, duration_s=duration_s)
    path = Path(tmp) / f"bench_{int(duration_s * 1000)}.csv"
    csvgen.write_csv(path, rec, extra_columns=False)
    t_read, data = _best(lambda: CLI.read_csv(path), repeat)
    t_prep, prep = _best(lambda: D.prepare(data["t"], data["x"], data["f"]), repeat)
    t_floor, _ = _best(lambda: D.fit_base_lstsq(prep), max(repeat, 5))
    t_diag, dg = _best(lambda: D.diagnose(prep, library=library), repeat)
    c_prep, _ = _best(lambda: D.prepare(data["t"], data["x"], data["f"]), repeat, time.process_time)
    c_diag, _ = _best(lambda: D.diagnose(prep, library=library), repeat, time.process_time)
    lib = library if library is not None else D.default_library()
    n_cand = len(dg.candidates)
    return {
        "bench": tag, "rows": len(data["t"]), "duration_s": round(duration_s, 1), "episodes": len(prep.episodes),
        "contact_samples": int(len(prep.contact_idx)), "library": len(lib), "candidates": n_cand,
        "read_csv_s": round(t_read, 4), "prepare_s": round(t_prep, 4), "floor_lstsq_s": round(t_floor, 4),
        "diagnose_s": round(t_diag, 4), "total_s": round(t_read + t_prep + t_diag, 4),
        "diagnose_over_floor": round(t_diag / t_floor, 1), "top": dg.candidates[0].effect,
        "recommendation": dg.recommendation, "recommended_set": list(dg.recommended_set),
        "cpu_prepare_diagnose_s": round(c_prep + c_diag, 4),
        "goal_cpu_s": GOALS_S.get(round(duration_s, 1)),
    }, dg


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lengths", default="40,75,150,300,600", help="record lengths in s (1 kHz)")
    ap.add_argument("--library-at", type=float, default=600.0, help="record length (s) for the library sweep")
    ap.add_argument("--extra-terms", default="8,16,32", help="synthetic terms added to the library")
    ap.add_argument("--repeat", type=int, default=3, help="best of N")
    a = ap.parse_args(argv)
    print(json.dumps({"bench": "machine", "python": platform.python_version(), "numpy": np.__version__,
                      "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()}), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        dg = None
        for L in [float(v) for v in a.lengths.split(",") if v]:
            row, dg = bench_length(L, a.repeat, tmp)
            print(json.dumps(row), flush=True)
            if L == 40.0:   # the report on a 40 s record (goal: at most 1 s more than the JSON)
                from common.diagnosis import report_html

                t_rep, _ = _best(lambda: report_html.write_report(dg, Path(tmp) / "report40", "bench"), a.repeat,
                                 time.process_time)
                print(json.dumps({"bench": "report", "rows": dg.prepared.n, "cpu_report_s": round(t_rep, 3),
                                  "goal_cpu_s": REPORT_GOAL_S}), flush=True)
        for k in [int(v) for v in a.extra_terms.split(",") if v]:
            lib = D.default_library() + _register_synthetic(k)
            lib = sorted(set(lib))
            row, _ = bench_length(a.library_at, max(1, a.repeat - 1), tmp, library=lib, tag="library")
            row["extra_terms"] = k
            print(json.dumps(row), flush=True)
        if dg is not None:
            from common.diagnosis import report_html as diagnose_report

            t0 = time.perf_counter()
            diagnose_report.write_report(dg, Path(tmp) / "report", "bench")
            print(json.dumps({"bench": "report", "rows": dg.prepared.n,
                              "report_s": round(time.perf_counter() - t0, 3)}), flush=True)
            # the whole command, in-process: read, analyse, report, JSON on stdout
            import contextlib
            import io

            path = Path(tmp) / f"bench_{int(float(a.lengths.split(',')[-1]) * 1000)}.csv"
            for extra in (["--no-report"], ["--out", str(Path(tmp) / "cli_report")]):
                buf = io.StringIO()
                t0 = time.perf_counter()
                with contextlib.redirect_stdout(buf):
                    rc = CLI.main([str(path), "--json", "--quiet"] + extra)
                print(json.dumps({"bench": "cli", "rows": dg.prepared.n, "args": " ".join(["--json"] + extra[:1]),
                                  "rc": rc, "wall_s": round(time.perf_counter() - t0, 3)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
