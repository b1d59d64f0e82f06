"""The operator console: a web page served by the master process, live.

``teleop master --console PORT`` (and ``teleop demo``) serves
``http://127.0.0.1:PORT/``: the camera frame with both overlays (MJPEG), force
and position traces, the link, the model with its SALS estimates and
validity, the live diagnosis with a control that adds an effect to the
running model, and a slider that drives the master instead of the simulated
operator, with the reflected force as a bar. Vanilla JavaScript and canvas
(``master/console_static/``), no build step, nothing fetched from elsewhere.

Threads, and what each may touch:

* **the 1 kHz loop** calls :meth:`Console.on_tick` every period (it keeps a
  sample every 10 periods and, every 40, appends one snapshot dict to a
  deque: an atomic append, no lock, no JSON), :meth:`on_state` /
  :meth:`on_params` per accepted message and :meth:`on_event`; it drains
  :meth:`requests` (model changes asked for by the page) and applies them
  itself (``master.change_model`` + the ``model`` message);
* **the pump thread** takes the snapshots, keeps the histories (traces, the
  virtual force for the time-matched error, the state samples the diagnosis
  reads, the estimates), encodes each update as JSON once and wakes the
  clients;
* **HTTP threads** (``ThreadingHTTPServer``, one per connection) serve the
  page, Server-Sent Events (``/events``), MJPEG (``/frames.mjpg``) and a small
  JSON API; they never touch the loop's objects;
* the vision worker hands overlaid JPEG frames to :meth:`on_frame`, and the
  diagnosis thread (``master.live_diagnosis``) reads :meth:`diagnosis_data`
  and delivers :meth:`on_diagnosis`.

Only 127.0.0.1 unless ``bind`` says otherwise (``--console-bind``). Beyond
loopback every request needs the console's token and a ``Host`` on the
allow-list (``--console-allow-host``); SSE and MJPEG streams and connections
are capped and every connection has an idle timeout: ``master.console_guard``.
Requests that change something must be JSON POSTs from an allowed origin.
"""

from __future__ import annotations

import json
import math
import select
import socket
import sys
import threading
import time
from collections import deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from common import semantic
from common import terms as T

from .console_guard import IDLE_TIMEOUT_S, ConsoleGuard
from .vision import PredictionHistory

__all__ = ["Console", "DrivenOperator", "STATIC_DIR"]

STATIC_DIR = Path(__file__).with_name("console_static")
_CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                  ".css": "text/css; charset=utf-8", ".png": "image/png", ".svg": "image/svg+xml",
                  ".txt": "text/plain; charset=utf-8"}
SAMPLE_EVERY = 10     # loop periods per trace sample (100 Hz at 1 kHz)
SNAPSHOT_EVERY = 40   # loop periods per snapshot (25 Hz at 1 kHz)
MAX_BODY = 4096


# ---------------------------------------------------------------------------------------------
# Driving the master from the page
# ---------------------------------------------------------------------------------------------


class DrivenOperator:
    """The simulated operator, or the page's intended position when the page has taken control.

    Same interface as :class:`master.operator.SimulatedOperator` (``step(t, felt)
    -> (x, ẋ)``, ``target_N``). In page mode the hand is the same impedance
    (``hand_k_N_m``, ``hand_b_Ns_m``) on the same handle mass, pulling toward
    the position the page set (its motion limited to ``max_speed_m_s``); the
    reflected force pushes back. The page must refresh its command at least
    every ``timeout_s`` of loop time (it sends one every 0.2 s while in control): when it
    stops, the script takes over again and retreats home.
    ``set_target`` is called from an HTTP thread (attribute stores only); the loop's
    next :meth:`step` stamps the request with the loop's time, so this class reads no clock.
    """

    def __init__(self, sim, *, max_speed_m_s: float = 0.1, timeout_s: float = 2.0, min_m: float = -0.02):
        self.sim = sim
        self.p = sim.p
        self.dt = sim.dt
        self.max_speed_m_s = float(max_speed_m_s)
        self.timeout_s = float(timeout_s)
        self.min_m = float(min_m)
        self.max_m = float(sim.p.max_reach_m)
        self.target_m = float(sim.p.home_m)
        self._stamp = -math.inf   # loop time of the page's last command
        self._fresh = False       # a command arrived since the last step (set by the HTTP thread)
        self._t_prev: float | None = None
        self._active_req = False
        self.active = False
        self.takeovers = 0

    def set_target(self, x_m: float | None, active: bool) -> None:
        if x_m is not None and math.isfinite(x_m):
            self.target_m = min(self.max_m, max(self.min_m, float(x_m)))
        self._active_req = bool(active)
        self._fresh = True

    @property
    def mode(self) -> str:
        return "page" if self.active else "script"

    @property
    def target_N(self) -> float:
        return math.nan if self.active else self.sim.target_N

    @property
    def x_i(self) -> float:
        return self.sim.x_i

    @property
    def phase(self) -> str:
        return "page" if self.active else self.sim.phase

    def step(self, t_s: float, felt_N: float) -> tuple[float, float]:
        s = self.sim
        if self._fresh:  # it arrived after the previous step: stamped with that step's time
            self._fresh = False
            self._stamp = t_s if self._t_prev is None else self._t_prev
        self._t_prev = t_s
        want = self._active_req and (t_s - self._stamp) <= self.timeout_s
        if want != self.active:
            self.active = want
            if want:
                self.takeovers += 1
            else:  # the script takes over from where the hand is: back home, then its cycles
                s.x_i, s.v_i = s.x, 0.0
                s._set_phase("release", t_s)
        if not want:
            return s.step(t_s, felt_N)
        dt = self.dt
        step = max(-self.max_speed_m_s * dt, min(self.max_speed_m_s * dt, self.target_m - s.x_i))
        s.x_i += step
        s.v_i = step / dt
        return s.move_handle(felt_N)


# ---------------------------------------------------------------------------------------------
# The console
# ---------------------------------------------------------------------------------------------


def _f(v):
    """JSON-safe float (None for nan/inf/None)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _r(v, nd=6):
    v = _f(v)
    return None if v is None else round(v, nd)


def is_loopback(addr: str) -> bool:
    return addr in ("127.0.0.1", "::1", "localhost") or addr.startswith("127.")


def next_terms(current: list[str], add: str, replaces=()) -> list[str]:
    """``current`` with term ``add`` added (replacing a term of the same name, and those in ``replaces``)."""
    new = T.parse_spec(add)  # ValueError for anything but a known term
    drop = {T.parse_spec(r).name for r in replaces} | {new.name}
    out = [s for s in current if T.parse_spec(s).name not in drop]
    out.append(new.spec)
    T.Model(out)  # validate the whole set
    return out


class Console:
    """HTTP server + pump thread for the operator console (see the module's docstring)."""

    def __init__(self, port: int, *, bind: str = "127.0.0.1", info: dict | None = None, master=None,
                 operator=None, loop=None, liveliness=None, vision=None, log=None, window_s: float = 20.0,
                 history_s: float = 180.0, diag_window_s: float = 60.0, loop_summary=None, allow_hosts=(),
                 token: str | None = None, guard_env=None, idle_timeout_s: float = IDLE_TIMEOUT_S):
        self.info = dict(info or {})
        self.master = master
        self.operator = operator
        self.loop = loop
        self.liveliness = liveliness
        self.vision = vision
        self._log = log
        self.window_s = float(window_s)
        self.diag_window_s = float(diag_window_s)
        self._loop_summary = loop_summary
        # ---- loop side (written by the loop thread only)
        self._k = 0
        self._seq = 0
        self._samples: list = []
        self._states: list = []
        self._params: list = []
        self._events: list = []
        self._snaps: deque = deque(maxlen=500)
        self._requests: deque = deque(maxlen=100)
        self.requested_terms: list[str] | None = None
        # ---- pump side (guarded by _lock against the HTTP threads)
        self._lock = threading.Lock()
        n_hist = int(history_s * 1000 / SAMPLE_EVERY)
        self._hist_samples: deque = deque(maxlen=n_hist)
        self._hist_states: deque = deque(maxlen=int(history_s * 1000))
        self._hist_params: deque = deque(maxlen=2000)
        self._hist_events: deque = deque(maxlen=200)
        self._diag_states: deque = deque(maxlen=int(diag_window_s * 1000) + 1)
        self._fv = PredictionHistory(horizon_s=history_s, min_interval_s=0.005)
        self._latest_view: dict | None = None
        self._slave_params: dict | None = None
        self._diagnosis: dict | None = None
        self._diag_seq = 0
        self._diag_sent = 0
        self._out: deque = deque(maxlen=400)   # (seq, bytes) SSE messages
        self._out_seq = 0
        self._out_cond = threading.Condition()
        # ---- frames (vision worker -> MJPEG clients)
        self._frame_cond = threading.Condition()
        self._frame: tuple[int, bytes] | None = None
        self._frame_seq = 0
        self._frame_meta: dict = {}
        # ---- counters
        self.clients_sse = 0
        self.clients_mjpeg = 0
        self.requests_served = 0
        self.model_requests = 0
        self.drive_requests = 0
        self._closing = False
        self._bind = bind
        self.idle_timeout_s = float(idle_timeout_s)
        self.guard = None  # set once the port is known
        family = __import__("socket").AF_INET6 if ":" in bind else __import__("socket").AF_INET
        handler = _make_handler(self)

        console = self

        class _Server(ThreadingHTTPServer):
            address_family = family
            daemon_threads = True
            allow_reuse_address = True
            request_queue_size = 64  # listen backlog: a burst of connections is accepted (and capped) at once

            def process_request(self, request, client_address):  # one thread per connection, capped
                if console.guard is None or not console.guard.open_connection():
                    self.shutdown_request(request)
                    return
                try:
                    super().process_request(request, client_address)
                except Exception:
                    console.guard.close_connection()
                    raise

            def process_request_thread(self, request, client_address):
                try:
                    super().process_request_thread(request, client_address)
                finally:
                    console.guard.close_connection()

            def handle_error(self, request, client_address):
                # a client that resets or drops its connection is ordinary on a network: counted, no traceback on
                # the node's stderr (issue 13, item 16); anything else: one line
                exc = sys.exc_info()[1]
                console.client_errors += 1
                if not isinstance(exc, (ConnectionError, TimeoutError)) and console._log is not None:
                    console._log(f"console: request from {client_address[0]} failed: {type(exc).__name__}: {exc}")

        console = self
        self.client_errors = 0
        self.server = _Server((bind, int(port)), handler)
        self.port = self.server.server_address[1]
        host = f"[{bind}]" if ":" in bind else bind
        try:
            self.guard = ConsoleGuard(bind, self.port, allow_hosts=allow_hosts, token=token, env=guard_env)
        except ValueError:
            self.server.server_close()
            raise
        self.base_url = f"http://{host}:{self.port}/"  # without the token: what stats files and reports show
        self.url = self.guard.url(self.base_url)        # with it: printed once at start, for the operator
        self._threads = [threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.25},
                                          name="console-http", daemon=True),
                         threading.Thread(target=self._pump, name="console-pump", daemon=True)]

    def start(self) -> "Console":
        for th in self._threads:
            th.start()
        return self

    def __enter__(self) -> "Console":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._closing = True
        with self._out_cond:
            self._out_cond.notify_all()
        with self._frame_cond:
            self._frame_cond.notify_all()
        self.server.shutdown()
        self.server.server_close()
        for th in self._threads:
            th.join(timeout=2.0)

    # ================= the loop's thread: cheap appends only =================
    def on_tick(self, t: float, x_m: float, f_felt: float) -> None:
        k = self._k = self._k + 1
        if k % SAMPLE_EVERY:
            return
        m = self.master
        vm = m.vm
        op = self.operator
        self._samples.append((t, x_m, vm.x_v, vm.virtual_force_N, f_felt, op.x_i, vm.in_contact))
        if k % SNAPSHOT_EVERY:
            return
        link = m.link
        st = self.loop.stats if self.loop is not None else None
        self._seq += 1
        snap = {
            "seq": self._seq, "t": t, "samples": self._samples, "states": self._states, "params": self._params,
            "events": self._events,
            "link": (link.rtt_s, link.states, link.states_lost, link.params, link.slave_watchdog, link.state_age_s,
                     bool(self.liveliness.alive) if self.liveliness is not None else None),
            "vm": (vm.env_model, vm.env_theta, vm.env_rest_m, vm.geo.offset_m, vm.params_updates, vm.contact_updates,
                   m.model_id, m.params_rejected, self.requested_terms),
            "op": (op.mode, op.target_N, op.x_i, op.phase, x_m, f_felt, m.delayed_force_N),
            "loop": None if st is None else (st.n, st.missed, st.max_s),
        }
        self._samples, self._states, self._params, self._events = [], [], [], []
        self._snaps.append(snap)

    def on_state(self, t_rx: float, msg: dict, t_answer: float | None) -> None:
        self._states.append((t_rx, t_answer, msg["t"], msg["x_s"], msg["f_s"], msg["in_contact"]))

    def on_params(self, t_rx: float, msg: dict) -> None:
        self._params.append((t_rx, msg))

    def on_event(self, t: float, kind: str, text: str, **extra) -> None:
        self._events.append(dict(t=t, kind=kind, text=text, **extra))

    def requests(self):
        """Model changes the page asked for: ``("add", spec, replaces)`` or ``("set", terms)`` (loop thread)."""
        q = self._requests
        while q:
            yield q.popleft()

    # ================= vision worker / diagnosis threads =================
    def on_frame(self, res, jpeg: bytes | None) -> None:
        if jpeg is None:
            return
        with self._frame_cond:
            self._frame_seq += 1
            self._frame = (self._frame_seq, jpeg)
            self._frame_meta = {"seq": self._frame_seq, "t_rx": res.t_s, "capture_t": res.capture_t_s,
                                "error": {k: _r(v, 7) for k, v in res.error.items()}, "corrected": res.corrected}
            self._frame_cond.notify_all()

    def diagnosis_data(self):
        """(t, x, f, model specs) of the last ``diag_window_s`` of slave state received, or None."""
        with self._lock:
            rows = list(self._diag_states)
            sp = self._slave_params
        if len(rows) < 2:
            return None
        # a restarted slave starts its clock again: keep the newest monotonic run
        start = 0
        for i in range(len(rows) - 1, 0, -1):
            if rows[i][0] <= rows[i - 1][0]:
                start = i
                break
        rows = rows[start:]
        t_end = rows[-1][0]
        rows = [r for r in rows if r[0] >= t_end - self.diag_window_s]
        specs = list(sp["terms"]) if sp is not None else list(T.BASE_TERMS)
        return [r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows], specs

    def on_diagnosis(self, res: dict) -> None:
        res = _finite(dict(res))
        res["window_s"] = self.diag_window_s
        with self._lock:
            self._diag_seq += 1
            res["seq"] = self._diag_seq
            self._diagnosis = res

    # ================= the pump thread =================
    def _pump(self) -> None:
        while not self._closing:
            time.sleep(0.02)
            q = self._snaps
            while q and not self._closing:
                snap = q.popleft()
                try:
                    self._digest(snap)
                except Exception as e:  # pragma: no cover - a bug in the console must not stop the master
                    if self._log is not None:
                        self._log(f"console: pump error {type(e).__name__}: {e}")

    def _digest(self, snap: dict) -> None:
        fv = self._fv
        samples = [(_r(t, 4), _r(xm), _r(xv), _r(f, 4), _r(fr, 4), _r(xi), 1 if c else 0)
                   for (t, xm, xv, f, fr, xi, c) in snap["samples"]]
        for (t, _xm, xv, f, _fr, _xi, _c) in snap["samples"]:
            fv.record(t, f, xv)
        states = []
        diag_rows = []
        for (t_rx, t_ans, ts, xs, fs, c) in snap["states"]:
            same = fv.at(t_ans) if t_ans is not None else None
            fv_same = None if same is None else same[0]
            err = None if fv_same is None else fs - fv_same
            states.append((_r(t_rx, 4), _r(xs), _r(fs, 4), _r(fv_same, 4), _r(err, 4), 1 if c else 0))
            diag_rows.append((ts, xs, fs))
        params = []
        slave = None
        for (t_rx, msg) in snap["params"]:
            names = _param_names(msg["terms"])
            params.append({"t": _r(t_rx, 4), "model_id": msg["model_id"], "valid": bool(msg["valid"]),
                           "theta": dict(zip(names, (_f(v) for v in msg["theta"])))})
            slave = msg
        events = snap["events"]
        view = self._view(snap, slave)
        with self._lock:
            if slave is not None:
                self._slave_params = slave
            self._hist_samples.extend(samples)
            self._hist_states.extend(states)
            self._hist_params.extend(params)
            self._hist_events.extend(events)
            self._diag_states.extend(diag_rows)
            view["model"]["slave"] = _slave_view(self._slave_params, snap["t"])
            msg = {"seq": snap["seq"], "t": _r(snap["t"], 4), "samples": samples, "states": states,
                   "params": params, "events": events, **view}
            if self._diag_seq != self._diag_sent:
                self._diag_sent = self._diag_seq
                msg["diagnosis"] = self._diagnosis
            self._latest_view = {**view, "t": msg["t"], "seq": msg["seq"], "diagnosis": self._diagnosis}
        data = _sse("snap", msg)
        with self._out_cond:
            self._out_seq += 1
            self._out.append((self._out_seq, data))
            self._out_cond.notify_all()

    def _view(self, snap: dict, slave) -> dict:
        rtt, states, lost, n_params, wd, age, alive = snap["link"]
        model, theta, rest, offset, used, contacts, model_id, rejected, requested = snap["vm"]
        mode, target, x_i, phase, x_m, f_felt, f_meas = snap["op"]
        n = states + lost
        t = snap["t"]
        vw = self.vision
        frame_age = None
        vis = None
        if vw is not None:
            if vw.last_rx_t is not None:
                frame_age = t - vw.last_rx_t
            fm = self._frame_meta
            dropped = {k: v for k, v in vw.frames_dropped.items() if v}
            if vw.wire_rejected:
                dropped["wire"] = vw.wire_rejected
            now_s = vw.slave_now_s
            vis = {"frames_rx": vw.frames_rx, "frames_ok": vw.frames_ok, "overlays": vw.results,
                   "dropped": dropped, "dropped_total": sum(dropped.values()), "ring_dropped": vw.ring_dropped,
                   "errors": vw.counters.get("errors", 0), "estimate_m": _r(vw.estimate_m, 7),
                   "updates": vw.positions_applied, "error": fm.get("error"), "frame_seq": fm.get("seq", 0),
                   "capture_age_s": None if vw.last_capture_t is None or now_s is None
                   else _r(now_s - vw.last_capture_t, 3),
                   "work_ms": _r(vw.work_ms[-1], 3) if vw.work_ms else None, "mode": vw.mode}
        loop = snap["loop"]
        return {
            "link": {"rtt_s": _r(rtt, 4), "states": states, "states_lost": lost,
                     "loss_pct": _r(100.0 * lost / n, 3) if n else None, "params": n_params, "watchdog": wd,
                     "state_age_s": _r(age, 3), "frame_age_s": _r(frame_age, 3), "slave_alive": alive},
            "model": {"master": {"model_id": model_id, "requested": requested, "terms": list(model.specs),
                                 "theta": dict(zip(model.param_names, (_f(v) for v in theta))),
                                 "units": model.units(), "equation": model.equation(theta),
                                 "rest_m": _r(rest, 7), "offset_m": _r(offset, 7), "params_used": used,
                                 "params_rejected": rejected, "contact_updates": contacts}},
            "vision": vis,
            "op": {"mode": mode, "target_N": _r(target, 3), "x_i": _r(x_i), "phase": phase, "x_m": _r(x_m),
                   "f_reflected": _r(f_felt, 4), "f_measured": _r(f_meas, 4),
                   "min_m": self.operator.min_m if isinstance(self.operator, DrivenOperator) else None,
                   "max_m": self.operator.max_m if isinstance(self.operator, DrivenOperator) else None},
            "loop": None if loop is None else {"ticks": loop[0], "missed": loop[1], "max_ms": _r(loop[2] * 1e3, 3)},
            "clients": {"sse": self.clients_sse, "mjpeg": self.clients_mjpeg},
        }

    def init_message(self) -> bytes:
        t_end = None
        with self._lock:
            samples = list(self._hist_samples)
            if samples:
                t_end = samples[-1][0]
            cut = -math.inf if t_end is None else t_end - max(self.window_s, 60.0)
            data = {
                "info": self.info, "window_s": self.window_s,
                "samples": [s for s in samples if s[0] >= cut],
                "states": [s for s in self._hist_states if s[0] is not None and s[0] >= cut],
                "params": list(self._hist_params), "events": list(self._hist_events),
                "view": self._latest_view, "diagnosis": self._diagnosis,
            }
        return _sse("init", data)

    def state(self) -> dict:
        """The newest view (what ``/api/state`` returns)."""
        with self._lock:
            v = dict(self._latest_view or {})
        v["info"] = self.info
        v["frame"] = dict(self._frame_meta)
        v["counts"] = {"requests": self.requests_served, "model_requests": self.model_requests,
                       "drive_requests": self.drive_requests}
        return v

    # ================= requests from HTTP threads =================
    def request_model(self, body: dict) -> tuple[int, dict]:
        """{"add": spec, "replaces": [...]} or {"terms": [...]}: queue it for the loop thread."""
        self.model_requests += 1
        try:
            if "terms" in body:
                terms = [str(s) for s in body["terms"]]
                semantic.checked_model(terms)  # what can go on the wire: <= 16 terms, specs <= 64 characters
                self._requests.append(("set", terms))
                return 200, {"queued": True, "terms": terms}
            add = str(body["add"])
            replaces = [str(r) for r in body.get("replaces") or []]
            with self._lock:
                sp = self._slave_params
            current = self.requested_terms or (list(sp["terms"]) if sp is not None else list(T.BASE_TERMS))
            terms = next_terms(current, add, replaces)  # checked here, applied by the loop
            self._requests.append(("add", add, replaces))
            return 200, {"queued": True, "terms": terms}
        except (KeyError, TypeError, ValueError) as e:
            return 400, {"error": f"{type(e).__name__}: {e}"}

    def request_drive(self, body: dict) -> tuple[int, dict]:
        self.drive_requests += 1
        op = self.operator
        if not isinstance(op, DrivenOperator):
            return 409, {"error": "this master's operator cannot be driven from the page"}
        try:
            x = body.get("x_m")
            x = None if x is None else float(x)
            active = body.get("active", True)
            if type(active) is not bool:  # "false" is a non-empty string: truthy, it drove the arm (issue 13)
                raise TypeError(f"active must be true or false, got {active!r}")
            op.set_target(x, active)
        except (TypeError, ValueError) as e:
            return 400, {"error": f"{type(e).__name__}: {e}"}
        return 200, {"target_m": op.target_m, "mode": op.mode}

    def host_ok(self, host: str | None) -> bool:
        return self.guard.host_ok(host)


def _finite(obj):
    """A copy of a JSON-like value with nan/inf floats replaced by None (the page's JSON has no nan)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def _param_names(terms) -> list[str]:
    try:
        return list(T.Model(list(terms)).param_names)
    except ValueError:
        return [f"p{i}" for i in range(32)]


def _slave_view(msg: dict | None, t_now: float) -> dict | None:
    if msg is None:
        return None
    try:
        model = T.Model(list(msg["terms"]))
        names = list(model.param_names)
        equation = model.equation(msg["theta"])
        units = model.units()
    except ValueError:
        names, equation, units = [f"p{i}" for i in range(len(msg["theta"]))], "", {}
    ident = msg.get("identified")
    return {"model_id": msg["model_id"], "terms": list(msg["terms"]), "names": names, "units": units,
            "theta": [_f(v) for v in msg["theta"]], "stderr": [_f(v) for v in msg["stderr"]],
            "valid": bool(msg["valid"]), "reason": msg["reason"], "cond": _f(msg["cond"]),
            "identified": None if ident is None else [bool(b) for b in ident], "n_samples": msg["n_samples"],
            "window": msg["window"], "equation": equation}


def _sse(event: str, data) -> bytes:
    return f"event: {event}\ndata: {json.dumps(data, separators=(',', ':'), allow_nan=False)}\n\n".encode()


# ---------------------------------------------------------------------------------------------
# HTTP
# ---------------------------------------------------------------------------------------------


def _make_handler(console: Console):
    static = {p.name: p for p in STATIC_DIR.iterdir() if p.is_file()} if STATIC_DIR.is_dir() else {}

    class Handler(BaseHTTPRequestHandler):
        server_version = "teleop-console"
        protocol_version = "HTTP/1.1"
        timeout = console.idle_timeout_s  # on the socket: an idle (or unread) connection frees its thread

        def log_message(self, fmt, *args):  # no per-request lines on the node's stderr
            pass

        # ---- helpers
        def _send(self, code: int, body: bytes, ctype: str, extra=None) -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            for k, v in (extra or {}).items():
                self.send_header(k, v)
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(body)

        def _peer_gone(self) -> bool:
            """The client closed its end (a stream's reader that went away): its thread can end."""
            try:
                if not select.select([self.connection], [], [], 0)[0]:
                    return False
                return self.connection.recv(1, socket.MSG_PEEK) == b""
            except OSError:
                return True

        def _json(self, code: int, obj) -> None:
            self._send(code, json.dumps(obj, allow_nan=False, default=str).encode(), "application/json")

        def _guard(self) -> bool:
            console.requests_served += 1
            refused = console.guard.check(self.headers, self.path)
            if refused is not None:
                self.close_connection = True
                self._send(refused[0], refused[1], "text/plain")
                return False
            return True

        # ---- GET
        def do_HEAD(self):
            self.do_GET()

        def do_GET(self):
            if not self._guard():
                return
            path = self.path.split("?", 1)[0]
            if path in ("/", "/index.html"):
                return self._static("index.html")
            if path.startswith("/static/"):
                return self._static(path[len("/static/"):])
            if path == "/events":
                return self._events()
            if path == "/frames.mjpg":
                return self._mjpeg()
            if path == "/frame.jpg":
                f = console._frame
                if f is None:
                    return self._send(404, b"no frame yet\n", "text/plain")
                return self._send(200, f[1], "image/jpeg")
            if path == "/favicon.ico":
                return self._send(204, b"", "image/x-icon")
            if path == "/api/state":
                return self._json(200, console.state())
            if path == "/api/loop":
                s = console._loop_summary() if console._loop_summary is not None else None
                return self._json(200, s)
            self._send(404, b"not found\n", "text/plain")

        def _static(self, name: str):
            p = static.get(name)
            if p is None:
                return self._send(404, b"not found\n", "text/plain")
            body = p.read_bytes()
            if name == "index.html" and console.guard.token is not None:  # its own assets need the token too
                q = f"?token={console.guard.token}".encode()
                body = body.replace(b'/static/console.css"', b'/static/console.css' + q + b'"').replace(
                    b'/static/console.js"', b'/static/console.js' + q + b'"')
            self._send(200, body, _CONTENT_TYPES.get(p.suffix, "application/octet-stream"))

        def _events(self):
            if not console.guard.open_stream("sse"):
                self.close_connection = True
                return self._send(503, b"too many event streams\n", "text/plain", {"Retry-After": "5"})
            try:
                self._events_stream()
            finally:
                console.guard.close_stream("sse")

        def _events_stream(self):
            self.send_response(200)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.send_header("Connection", "close")
            self.end_headers()
            self.close_connection = True
            if self.command == "HEAD":  # headers only: a HEAD request must not stream a body (issue 13, item 16)
                return
            console.clients_sse += 1
            try:
                with console._out_cond:
                    last = console._out_seq
                self.wfile.write(b"retry: 1000\n\n" + console.init_message())
                self.wfile.flush()
                while not console._closing:
                    with console._out_cond:
                        console._out_cond.wait_for(lambda: console._out_seq != last or console._closing,
                                                   timeout=min(10.0, console.idle_timeout_s))
                        pending = [d for (s, d) in console._out if s > last]
                        if console._out_seq != last and console._out and console._out[0][0] > last + 1:
                            pending = [console.init_message()] + pending  # fell behind: resend the history
                        last = console._out_seq
                    if console._closing or (not pending and self._peer_gone()):
                        return
                    self.wfile.write(b"".join(pending) if pending else b": keep-alive\n\n")
                    self.wfile.flush()
            except (BrokenPipeError, ConnectionResetError, OSError):
                return
            finally:
                console.clients_sse -= 1

        def _mjpeg(self):
            if not console.guard.open_stream("mjpeg"):
                self.close_connection = True
                return self._send(503, b"too many frame streams\n", "text/plain", {"Retry-After": "5"})
            try:
                self._mjpeg_stream()
            finally:
                console.guard.close_stream("mjpeg")

        def _mjpeg_stream(self):
            self.send_response(200)
            self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=teleopframe")
            self.send_header("Cache-Control", "no-store")
            self.send_header("Connection", "close")
            self.end_headers()
            self.close_connection = True
            if self.command == "HEAD":
                return
            console.clients_mjpeg += 1
            last = -1
            try:
                while not console._closing:
                    with console._frame_cond:
                        console._frame_cond.wait_for(
                            lambda: console._closing or (console._frame is not None and console._frame[0] != last),
                            timeout=min(10.0, console.idle_timeout_s))
                        f = console._frame
                    if console._closing:
                        return
                    if (f is None or f[0] == last) and self._peer_gone():  # no frame to send: is anyone there?
                        return
                    if f is None or f[0] == last:
                        continue
                    last, jpeg = f
                    self.wfile.write(b"--teleopframe\r\nContent-Type: image/jpeg\r\nContent-Length: "
                                     + str(len(jpeg)).encode() + b"\r\n\r\n" + jpeg + b"\r\n")
                    self.wfile.flush()
            except (BrokenPipeError, ConnectionResetError, OSError):
                return
            finally:
                console.clients_mjpeg -= 1

        # ---- POST
        def do_POST(self):
            if not self._guard():
                return
            if not console.guard.origin_ok(self.headers.get("Origin")):  # the allow-list, not the request's Host
                console.guard.refused["origin"] += 1
                return self._json(403, {"error": "cross-origin request refused"})
            if (self.headers.get("Content-Type") or "").split(";")[0].strip() != "application/json":
                return self._json(415, {"error": "send application/json"})
            try:
                n = int(self.headers.get("Content-Length") or 0)
            except ValueError:
                n = -1
            if not 0 < n <= MAX_BODY:
                return self._json(413, {"error": f"body must be 1..{MAX_BODY} bytes"})
            try:
                body = json.loads(self.rfile.read(n))
                if not isinstance(body, dict):
                    raise ValueError("expected a JSON object")
            except ValueError as e:
                return self._json(400, {"error": f"bad JSON: {e}"})
            path = self.path.split("?", 1)[0]
            if path == "/api/model":
                code, obj = console.request_model(body)
            elif path == "/api/drive":
                code, obj = console.request_drive(body)
            else:
                code, obj = 404, {"error": "not found"}
            self._json(code, obj)

    return Handler
