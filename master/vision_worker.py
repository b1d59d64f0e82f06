"""Master vision off the 1 kHz loop: camera frames in, overlays and the environment's position out.

Imperative shell around :class:`master.fusion.MasterVision` for the master
node. The work is split so that the loop only ever does cheap appends:

* the **Zenoh callback** (:meth:`VisionWorker.callback`) puts the frame's
  bytes into a ring of size one: the newest frame wins, one that was still
  waiting is counted in ``ring_dropped``;
* the **1 kHz loop** appends snapshots: :meth:`record` (what the virtual model
  shows, at most every 5 ms, like ``PredictionHistory``) and :meth:`on_state`
  (the slave clock ↔ master time map), and takes back the environment
  positions the image gave (:meth:`positions`), which it applies to the
  virtual model itself (``vm.on_vision_position``): the model is only ever
  changed by the loop thread;
* the **vision core** (:class:`VisionCore`) decodes the wire message, checks,
  calibrates and localises the frame, draws both overlays, measures the
  overlay error (``MasterVision.on_frame``) and encodes the overlaid image.
  It never reads the live :class:`~master.virtual_model.VirtualModel`:
  ``MasterVision`` sees a :class:`_ModelView` filled from the loop's
  snapshots, handed over with each frame.

Where the core runs (``mode``):

* ``"process"`` (the default): a spawned child process with its own
  interpreter lock, fed by a thread of the master that sends it the newest
  frame with the snapshots gathered since the previous one, and waits for the
  answer (a pipe read, without the lock). The ~3-8 ms of Python and OpenCV a
  frame costs then never holds the master's GIL;
* ``"thread"``: the same core in a thread of the master. Simpler, but that
  thread holds the GIL for the Python parts of the localisation, and the
  loop's wake-ups wait for it: measured here (``bench/bench_console.py
  --reference``) it makes the loop miss several times more periods at
  10 frames/s than the process does.

A bad frame (corrupt, wrong size, stale, not a valid wire message) is dropped
and counted; an unexpected error in the vision code is counted and logged
once, never raised; a child process that dies is started again.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

from common import wire
from common.jpeg import encode_jpeg
from common.shell import runtime as rt
from common.shell.zenoh_session import Oversize, take_payload
from master.fusion import MasterVision

__all__ = ["VisionWorker", "VisionCore", "FrameSummary", "MODES"]

MODES = ("process", "thread")


@dataclass(frozen=True)
class FrameSummary:
    """What the metrics need of one processed frame (``fusion.summarise`` reads these attributes)."""

    t_s: float
    capture_t_s: float
    capture_master_t_s: float | None
    error: dict
    corrected: bool

    def as_json(self) -> dict:
        return {"t_s": self.t_s, "capture_t_s": self.capture_t_s, "capture_master_t_s": self.capture_master_t_s,
                "error": dict(self.error), "corrected": self.corrected}


class _Ns:
    __slots__ = ("x_b", "offset_m", "samples")


class _ModelView:
    """The attributes of a VirtualModel that MasterVision reads, as of the loop's last snapshot.

    ``on_vision_position`` does not change the model: it checks what the real
    model would do and queues the position for the loop thread.
    """

    def __init__(self, uses_geometry: bool):
        self.physics = _Ns()
        self.geo = _Ns()
        self.physics.x_b = 0.0
        self.geo.offset_m = 0.0
        self.geo.samples = 0
        self.x_v = 0.0
        self.env_rest_m = 0.0
        self.contact_updates = 0
        self.uses_geometry = uses_geometry
        self.out: list[float] = []

    def load(self, snap) -> None:
        _t, self.x_v, self.physics.x_b, self.geo.offset_m, self.env_rest_m, self.contact_updates, \
            self.geo.samples, _contact = snap

    def on_vision_position(self, x_rest_m: float) -> bool:
        if not self.uses_geometry or self.contact_updates:
            return False
        if abs(x_rest_m - self.env_rest_m) < 1e-6:
            return False
        self.env_rest_m = float(x_rest_m)
        self.out.append(float(x_rest_m))
        return True


class VisionCore:
    """MasterVision fed with snapshots: one :meth:`process` per frame, a plain dict back (picklable)."""

    def __init__(self, uses_geometry: bool, *, horizon_s: float = 120.0, frame_shape=(480, 640),
                 max_age_s: float = 2.0, quality: int = 80, want_jpeg: bool = False, record_every: int = 0,
                 target=None):
        self.view = _ModelView(uses_geometry)
        self.vision = MasterVision(self.view, frame_shape=tuple(frame_shape), max_age_s=max_age_s,
                                   **({} if target is None else {"target": target}))
        self.vision.set_horizon(horizon_s)
        self.quality = int(quality)
        self.want_jpeg = bool(want_jpeg)
        self.record_every = int(record_every)  # 0: no recording
        self.latest = None
        self.rejects = wire.RejectCounter()
        self.wire_rejected = 0
        self.errors = 0
        self.results = 0

    def process(self, t_rx: float, payload: bytes, snaps, states) -> dict:
        v, view = self.vision, self.view
        for s in snaps:
            view.load(s)
            v.record(s[0])
            self.latest = s
        for slave_t, t_answer in states:
            v.on_state({"t": slave_t}, t_answer)
        if self.latest is not None:
            view.load(self.latest)
        view.out = []
        out = {"log": [], "frame": None, "jpeg": None, "keep": False}
        w0 = time.perf_counter()
        try:
            self._frame(t_rx, payload, out)
        except Exception as e:  # never let a frame stop the worker
            self.errors += 1
            if self.errors == 1:
                out["log"].append(f"vision: unexpected error on a frame ({type(e).__name__}: {e}); frame dropped, "
                                  f"further errors are only counted")
        out["work_ms"] = (time.perf_counter() - w0) * 1e3
        out["positions"] = view.out
        intake = v.intake
        out["counters"] = {
            "wire_rejected": self.wire_rejected, "errors": self.errors, "frames_ok": intake.frames_ok,
            "frames_dropped": dict(intake.dropped), "misses": dict(intake.misses), "overlays": self.results,
            "vision_estimate_m": intake.estimate_m, "first_correction_t_s": v.first_correction_t_s,
            "slave_now_s": v.slave_now_s,
        }
        return out

    def _frame(self, t_rx: float, payload: bytes, out: dict) -> None:
        try:
            msg = wire.decode(payload, "frame")
        except wire.WireError as e:
            self.wire_rejected += 1
            line = self.rejects.record("frame", e, t_rx)
            if line:
                out["log"].append(f"vision: {line}")
            return
        in_contact = bool(self.latest[7]) if self.latest is not None else False
        res = self.vision.on_frame(t_rx, msg, in_contact)
        if res is None:
            return
        self.results += 1
        out["frame"] = (res.t_s, res.capture_t_s, res.capture_master_t_s, dict(res.error), res.corrected)
        keep = self.record_every > 0 and (self.results - 1) % self.record_every == 0
        if keep or self.want_jpeg:
            out["jpeg"] = encode_jpeg(res.image_bgr, self.quality)
        out["keep"] = keep


def _child_main(conn, kwargs) -> None:  # pragma: no cover - runs in the child process
    rt.child_setup(5)  # the 1 kHz loops come first when the cores are busy; frames then queue (the newest wins)
    try:
        import cv2

        cv2.setNumThreads(1)
    except Exception:
        pass
    core = VisionCore(**kwargs)
    conn.send("ready")
    rt.serve_child(conn, lambda job: core.process(*job))


class VisionWorker:
    """Frames from a Zenoh subscriber, processed off the loop (see the module's docstring).

    ``on_result(frame, jpeg)`` (optional) is called in the worker's thread for
    every frame that gave an overlay, with a :class:`FrameSummary` and the
    overlaid frame as JPEG (``None`` unless ``want_jpeg`` or it was recorded).
    ``recorder`` (a ``common.shell.recording.Recorder``, which is thread-safe)
    receives every ``record_every``-th overlaid frame as
    ``foxglove.CompressedImage`` on ``topic``.
    """

    def __init__(self, vm, *, mode: str = "process", horizon_s: float = 120.0, frame_shape=(480, 640),
                 max_age_s: float = 2.0, recorder=None, topic: str = "teleop/overlay", record_every: int = 5,
                 quality: int = 80, on_result=None, want_jpeg: bool = False, log=None, max_records: int = 200_000,
                 clock=time.monotonic, target=None):
        if mode not in MODES:
            raise ValueError(f"vision mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        self._core_kwargs = dict(uses_geometry=vm.uses_geometry, horizon_s=horizon_s, frame_shape=tuple(frame_shape),
                                 max_age_s=max_age_s, quality=quality, want_jpeg=want_jpeg,
                                 record_every=max(1, int(record_every)) if recorder is not None else 0, target=target)
        self._positions: deque = deque()
        # what the loop hands over between two frames, bounded for a master that never gets a frame and a child
        # that is slow for a while: snapshots over the prediction history's span (the longest round trip) at
        # 200 Hz, which is what the child keeps anyway; states only for the slave-clock mapping, which uses the
        # newest 21 (vision.SlaveClockMap): 1 s of them at the highest state rate, 1 kHz
        self._snaps: deque = deque(maxlen=int(horizon_s * 200) + 1)
        self._states: deque = deque(maxlen=1000)
        self._last_snap_t = -math.inf
        self._cond = threading.Condition()
        self._slot: tuple | None = None
        self._stop = False
        self.recorder = recorder
        self.topic = topic
        self.on_result = on_result
        self._log = log
        self._clock = clock
        self._core: VisionCore | None = None
        self._proc = None
        self._conn = None
        self._started = False
        self.records: list[FrameSummary] = []
        self._max_records = int(max_records)
        # counters (each written by one thread, read by anyone)
        self.frames_rx = 0          # offered by the subscriber
        self.ring_dropped = 0       # overwritten in the ring before the worker took them
        self.oversize = 0           # over wire.MAX_PAYLOAD_BYTES["frame"]: refused by length, never copied
        self.frames_processed = 0   # handed to the core
        self.results = 0            # frames that gave an overlay
        self.restarts = 0           # child processes started again after one died
        self.handle_errors = 0      # overlays the console or the recorder could not take
        self.counters: dict = {}    # the core's, as of its last answer, plus those of vision processes that died
        self._base: dict = {}       # what the vision processes that died had counted
        self.last_rx_t: float | None = None       # node clock of the newest frame received
        self.last_result_t: float | None = None   # node clock of the newest overlay
        self.last_capture_t: float | None = None  # slave clock of the newest overlay's capture
        self.last_error: dict | None = None       # overlay_error of the newest overlay
        self.positions_applied = 0                # counted by the loop
        self.work_ms: deque = deque(maxlen=1000)
        self._thread = threading.Thread(target=self._run, name="vision", daemon=True)

    # ---- the subscriber's thread ------------------------------------------------------
    def callback(self, sample) -> None:
        """What to give ``declare_subscriber`` for ``teleop/<robot>/frame``: a payload over the frame limit is
        refused by its length (``ZBytes.__len__``, no copy) before anything copies it (issue 13)."""
        item = take_payload(sample.payload, wire.MAX_PAYLOAD_BYTES["frame"])
        if type(item) is Oversize:
            with self._cond:
                self.frames_rx += 1
                self.oversize += 1
            return
        self.offer(self._clock(), item)

    def offer(self, t_rx: float, payload: bytes) -> None:
        with self._cond:
            if self._slot is not None:
                self.ring_dropped += 1
            self._slot = (t_rx, payload)
            self.frames_rx += 1
            self.last_rx_t = t_rx
            self._cond.notify()

    # ---- the loop's thread (cheap) ------------------------------------------------------
    def record(self, t_s: float, vm, slave_in_contact: bool) -> None:
        """What the virtual model shows at t_s (call every period; kept every 5 ms)."""
        if t_s < self._last_snap_t + 0.005:
            return
        self._last_snap_t = t_s
        geo = vm.geo
        self._snaps.append((t_s, vm.x_v, vm.physics.x_b, geo.offset_m, vm.env_rest_m, vm.contact_updates,
                            geo.samples, slave_in_contact))

    def on_state(self, slave_t_s: float, t_answer_s: float | None) -> None:
        self._states.append((slave_t_s, t_answer_s))

    def positions(self):
        """Environment positions localised in the image, for ``vm.on_vision_position`` (loop thread)."""
        q = self._positions
        while q:
            yield q.popleft()

    # ---- lifetime ------------------------------------------------------------------------
    def start(self) -> "VisionWorker":
        self._thread.start()
        return self

    def __enter__(self) -> "VisionWorker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self, timeout_s: float = 3.0) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify()
        if self._thread.is_alive():  # it finishes the frame in hand (the child answers within milliseconds)
            self._thread.join(timeout=timeout_s)
        self._kill_child()

    def _start_child(self) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # never fork a process that runs Zenoh threads
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child_main, args=(child, self._core_kwargs), name="master-vision",
                                 daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent
        if not parent.poll(60.0) or parent.recv() != "ready":
            raise OSError("the vision process did not start")

    def _kill_child(self) -> None:
        if self._proc is not None and self.counters:  # a restarted child counts from 0: keep what this one counted
            self._base = dict(self.counters)
        p, c = self._proc, self._conn
        self._proc = self._conn = None
        rt.stop_child(p, c)

    def _say(self, line: str) -> None:
        if self._log is not None:
            self._log(line)

    # ---- the worker thread -----------------------------------------------------------------
    def _run(self) -> None:
        if self.mode == "thread":
            try:
                import cv2

                cv2.setNumThreads(1)  # OpenCV's own pool would compete with the 1 kHz loop for the cores
            except Exception:  # pragma: no cover
                pass
            self._core = VisionCore(**self._core_kwargs)
        while True:
            with self._cond:
                while self._slot is None and not self._stop:
                    self._cond.wait()
                if self._stop:
                    return
                t_rx, payload = self._slot
                self._slot = None
            snaps = _drain(self._snaps)
            states = _drain(self._states)
            self.frames_processed += 1
            if self._core is not None:
                out = self._core.process(t_rx, payload, snaps, states)
            else:
                out = self._remote(t_rx, payload, snaps, states)
                if out is None:
                    continue
            try:
                self._handle(out)
            except Exception as e:  # the console or the recorder: never stop the worker
                self.handle_errors += 1
                if self.handle_errors == 1:
                    self._say(f"vision: could not hand an overlay on ({type(e).__name__}: {e}); only counted now")

    def _remote(self, t_rx, payload, snaps, states):
        # the child starts with the first frame (a master without a camera never starts it); frames that arrive
        # during its ~1 s of imports supersede each other in the ring
        try:
            if self._proc is None or not self._proc.is_alive():
                if self._proc is not None:
                    self._say("vision: the vision process died; starting it again")
                    self._kill_child()
                if self._started:
                    self.restarts += 1
                self._start_child()
                self._started = True
            self._conn.send((t_rx, payload, snaps, states))
            return self._conn.recv()
        except Exception as e:  # EOF/OSError from a child that died; anything else: never stop the worker
            if not self._stop:
                self._say(f"vision: frame lost, the vision process failed ({type(e).__name__}: {e})")
            self._kill_child()
            return None

    def _handle(self, out: dict) -> None:
        for x in out["positions"]:
            self._positions.append(x)
        for line in out["log"]:
            self._say(line)
        self.counters = _merged(self._base, out["counters"])
        self.work_ms.append(out["work_ms"])
        fr = out["frame"]
        if fr is None:
            return
        self.results += 1
        summary = FrameSummary(*fr)
        self.last_result_t = summary.t_s
        self.last_capture_t = summary.capture_t_s
        self.last_error = summary.error
        if len(self.records) < self._max_records:
            self.records.append(summary)
        jpeg = out["jpeg"]
        if out["keep"] and self.recorder is not None and jpeg is not None:
            self.recorder.write_image(self.topic, summary.t_s, jpeg, "camera",
                                      extra={"capture_t": summary.capture_t_s, "corrected": summary.corrected,
                                             **{k: v for k, v in summary.error.items() if v is not None}})
        if self.on_result is not None:
            self.on_result(summary, jpeg)

    # ---- reporting ---------------------------------------------------------------------------
    @property
    def estimate_m(self) -> float | None:
        return self.counters.get("vision_estimate_m")

    @property
    def slave_now_s(self) -> float | None:
        return self.counters.get("slave_now_s")

    @property
    def frames_ok(self) -> int:
        return self.counters.get("frames_ok", 0)

    @property
    def wire_rejected(self) -> int:
        return self.counters.get("wire_rejected", 0)

    @property
    def frames_dropped(self) -> dict:
        return dict(self.counters.get("frames_dropped", {}))

    def summary(self) -> dict:
        c = self.counters
        w = sorted(self.work_ms)
        dropped = dict(c.get("frames_dropped", {}))
        return {
            "mode": self.mode, "frames_rx": self.frames_rx, "frames_processed": self.frames_processed,
            "ring_dropped": self.ring_dropped, "wire_rejected": c.get("wire_rejected", 0) + self.oversize,
            "oversize": self.oversize,
            "errors": c.get("errors", 0), "restarts": self.restarts,
            "frames_ok": c.get("frames_ok", 0), "frames_dropped": dropped,
            "frames_dropped_total": sum(dropped.values()) + c.get("wire_rejected", 0) + self.oversize,
            "misses": c.get("misses", {}), "overlays": self.results,
            "vision_estimate_m": c.get("vision_estimate_m"), "vision_updates": self.positions_applied,
            "first_correction_t_s": c.get("first_correction_t_s"),
            "work_ms_p50": round(w[len(w) // 2], 3) if w else None,
            "work_ms_p99": round(w[min(len(w) - 1, int(0.99 * len(w)))], 3) if w else None,
        }


_COUNTS = ("wire_rejected", "errors", "frames_ok", "overlays")
_COUNT_DICTS = ("frames_dropped", "misses")


def _merged(base: dict, cur: dict) -> dict:
    """A child's counters on top of those of the children before it (the estimates are the newest child's)."""
    if not base:
        return cur
    out = dict(cur)
    for k in _COUNTS:
        out[k] = base.get(k, 0) + cur.get(k, 0)
    for k in _COUNT_DICTS:
        d = dict(base.get(k, {}))
        for f, n in cur.get(k, {}).items():
            d[f] = d.get(f, 0) + n
        out[k] = d
    for k in ("vision_estimate_m", "first_correction_t_s", "slave_now_s"):
        if out.get(k) is None:
            out[k] = base.get(k)
    return out


def _drain(q: deque) -> list:
    out = []
    pop = q.popleft
    while q:
        try:
            out.append(pop())
        except IndexError:  # pragma: no cover
            break
    return out
