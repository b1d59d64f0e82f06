"""The offline diagnosis (``common.diagnosis``), run periodically on what the master received.

The master only has the slave's ``state`` messages (``x_s``, ``f_s`` at the
state rate, 100 Hz by default, one delay late), not the slave's 1 kHz
record: :class:`LiveDiagnosis` diagnoses the last ``window_s`` seconds of
those, every ``every_s`` seconds, against the model the slave is estimating
now. 100 Hz is coarse for the derivatives (the Savitzky–Golay window becomes
7 samples, 70 ms) but enough to see which effect is missing; the page says
so.

The analysis runs in a child process (spawned, its own GIL, ``nice`` +10), so
the master's 1 kHz loop does not share an interpreter lock with a few hundred
milliseconds of numpy and Python; a thread in the master only hands it the
arrays and waits for the answer. ``get_data()`` (called in that thread) returns
``(t, x, f, model_specs)`` or None; ``on_result(dict)`` receives a compact
JSON-able result (the CLI's ``--json`` fields that the console shows).
"""

from __future__ import annotations

import multiprocessing as mp
import threading
import time

import numpy as np

from common import diagnosis as D
from common.diagnosis.summary import result_json
from common.shell import effects
from common.shell import runtime as rt

__all__ = ["LiveDiagnosis", "diagnose_arrays"]

MAX_CANDIDATES = 6


def diagnose_arrays(t, x, f, model_specs) -> dict:
    """One diagnosis of (t, x, f) against ``model_specs``; a compact, JSON-able dict (or ``{"error": ...}``)."""
    t0 = time.perf_counter()
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    f = np.asarray(f, float)
    base = {"samples": int(len(t)), "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
            "model": list(model_specs)}
    try:
        prep = D.prepare(t, x, f)
        # only what the console can apply (a term of the slave's model): no contact_position, no force_delay
        lib = [n for n in D.default_library() if n not in D.special_effects()]
        dg = D.diagnose(prep, model=list(model_specs), library=lib)
    except ValueError as e:
        return {**base, "error": str(e), "elapsed_s": round(time.perf_counter() - t0, 3)}
    r = result_json(dg, "live", None, {})
    keep = ("samples", "dt_s", "duration_s", "model", "specs", "equation", "parameters", "units", "implausible",
            "rms_error_N", "nrmse", "noise_floor_N", "contact_episodes", "contact_samples", "phase_summary",
            "findings", "largest_errors", "recommendation", "recommendation_text", "notes")
    out = {k: r[k] for k in keep if k in r}
    cands = []
    for c in r["candidates"][:MAX_CANDIDATES]:
        cands.append({k: c[k] for k in ("effect", "spec", "variant", "rms_error_N", "reduction", "parameters",
                                         "units", "plausible", "significant", "evidence_text")})
    out["candidates"] = cands
    out["elapsed_s"] = round(time.perf_counter() - t0, 3)
    return out


def _diagnose_job(job) -> dict:
    t, x, f, specs = job
    try:
        return diagnose_arrays(t, x, f, specs)
    except Exception as e:  # a bug in the analysis must not stop the console
        return {"error": f"{type(e).__name__}: {e}", "samples": len(t), "model": list(specs)}


def _child(conn, effects_files=()) -> None:  # pragma: no cover - runs in the child process
    rt.child_setup(10)
    effects.load_effects_files(effects_files)  # the same user terms as the master (checked there at start-up)
    rt.serve_child(conn, _diagnose_job)


class LiveDiagnosis:
    """Every ``every_s`` s: ``get_data()`` -> diagnosis in a child process -> ``on_result(dict)``."""

    def __init__(self, get_data, on_result, *, every_s: float = 5.0, min_samples: int = 200, log=None,
                 timeout_s: float = 60.0, effects_files=()):
        self.effects_files = tuple(str(f) for f in effects_files)
        self.get_data = get_data
        self.on_result = on_result
        self.every_s = float(every_s)
        self.min_samples = int(min_samples)
        self.timeout_s = float(timeout_s)
        self._log = log
        self._stop = threading.Event()
        self._kick = threading.Event()
        self._proc = None
        self._conn = None
        self.runs = 0
        self.failures = 0
        self._thread = threading.Thread(target=self._run, name="diagnosis", daemon=True)

    def start(self) -> "LiveDiagnosis":
        self._thread.start()
        return self

    def kick(self) -> None:
        """Run the next diagnosis now (e.g. after a model change)."""
        self._kick.set()

    def _ensure_child(self):
        if self._proc is not None and self._proc.is_alive():
            return
        ctx = mp.get_context("spawn")  # never fork a process that runs Zenoh threads
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child, args=(child, self.effects_files), name="diagnosis", daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent

    def _run(self) -> None:
        next_t = time.monotonic() + min(self.every_s, 2.0)
        while not self._stop.is_set():
            self._kick.wait(max(0.0, next_t - time.monotonic()))
            if self._stop.is_set():
                return
            self._kick.clear()
            next_t = time.monotonic() + self.every_s
            try:
                data = self.get_data()
            except Exception as e:  # pragma: no cover - a bug in the caller
                data = None
                self._say(f"diagnosis: no data ({type(e).__name__}: {e})")
            if data is None or len(data[0]) < self.min_samples:
                n = 0 if data is None else len(data[0])
                self.on_result({"error": f"waiting for data: {n} state samples, need {self.min_samples}",
                                "samples": n, "waiting": True})
                continue
            try:
                self._ensure_child()
                self._conn.send(data)
                if not self._conn.poll(self.timeout_s):
                    raise TimeoutError(f"no answer in {self.timeout_s:g} s")
                res = self._conn.recv()
            except (OSError, EOFError, TimeoutError) as e:
                self.failures += 1
                self._say(f"diagnosis: the analysis process failed ({type(e).__name__}: {e}); restarting it")
                self._kill_child()
                continue
            self.runs += 1
            res["t_wall"] = time.time()
            self.on_result(res)

    def _say(self, line: str) -> None:
        if self._log is not None:
            self._log(line)

    def _kill_child(self) -> None:
        p, c = self._proc, self._conn
        self._proc = self._conn = None
        rt.stop_child(p, c, join_s=1.0)

    def __enter__(self) -> "LiveDiagnosis":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        self._kick.set()
        self._thread.join(timeout=0.5)
        self._kill_child()  # a diagnosis still running is abandoned: the thread's wait ends with the pipe
        self._thread.join(timeout=3.0)
