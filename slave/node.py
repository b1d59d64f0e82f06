"""The slave node: HAL, 1 kHz servo loop, SALS, state and params over Zenoh.

Imperative shell around :class:`slave.servo.SlaveController` (the decision
core) and a HAL back-end (simulated hardware by default, built from the
same scenario files as ``teleop sim``). One thread owns the hardware and the
loop; commands and models wait in Zenoh's own queues
(``common.shell.zenoh_session.PolledInbox``), which the loop empties at the
start of every period (no Python callback on Zenoh's threads for them).

Per period (1 kHz, ``common.shell.runtime.PeriodicLoop`` on the monotonic clock; with
simulated hardware a period the loop wakes up late for is caught up, not
skipped, since the simulated arm lives in tick time):
drain commands and model changes (decoded with ``wire.decode``; a bad one is
counted and dropped with a rate-limited log line) -> ``hw.read`` ->
``SlaveController.step`` (watchdog, PD, contact, SALS) -> ``hw.write`` ->
publish ``state`` every 1/state-rate s and ``params`` when the estimate
changed. SIGINT/SIGTERM or ``--duration`` stop it cleanly: the motor is
switched off (``hw.deactivate``), the recording closed, the liveliness token
withdrawn.

The node clock is monotonic seconds since the node started; every message's
``t`` and every recorded time is on it.
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing as mp
import threading
import time
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import zenoh

from common import wire
from common.shell import realtime
from common.shell import runtime as rt
from common.shell.recording import Recorder
from common.shell.zenoh_session import PolledInbox, LivelinessWatch, describe, publisher
from slave.camera import SimCamera, encode_jpeg
from slave.hal import Hardware, Lifecycle, SimulatorView
from slave import series as slave_series
from slave.series import SLAVE_LOG_COLUMNS, WATCHDOG_CODE
from slave.model_gate import ModelGate
from slave.servo import SlaveController

#: ``PolledInbox`` sizes: samples each key's queue holds inside Zenoh between two periods (the loop moves at most
#: 64 a key a period), and entries its backlog holds (each within ``wire.MAX_PAYLOAD_BYTES``: 100 MB of commands,
#: 82 MB of models at most), the oldest dropped and counted beyond
CMD_QUEUE, MODEL_QUEUE = 256, 16
CMD_BACKLOG, MODEL_BACKLOG = 100_000, 10_000



def _camera_main(conn, shared, stop, rate_hz: float, seed: int, quality: int, record_path: str | None,
                 topic: str, make_camera=None) -> None:
    """The camera process: render, encode, hand the wire message to the slave.

    Runs in its own process (own GIL): rendering a 640x480 frame and encoding
    it costs ~2 ms of Python and OpenCV, which in a thread of the servo
    process would delay the 1 kHz loop's wake-ups (measured: 8 % of periods
    missed at 30 fps). ``shared`` holds what the servo loop wrote last
    (t, x_arm, x_block, rest position, f_s); ``conn`` takes encoded ``frame``
    messages. Recording, if any, goes to its own MCAP file.
    """
    import signal as _signal

    _signal.signal(_signal.SIGINT, _signal.SIG_IGN)  # the slave stops us through ``stop``
    rec = None
    if record_path:
        rec = Recorder(record_path, node="slave-camera", clock="monotonic")
    # the back-end's camera (built here, in the child): the built-in renderer, or MuJoCo's for the mujoco back-end
    cam = make_camera() if make_camera is not None else SimCamera(fps=rate_hz, seed=seed)
    period = 1.0 / rate_hz
    next_t = time.monotonic()
    seq = 0
    try:
        while not stop.is_set():
            t, x_arm, x_block, rest, f_s = shared[:]
            jpeg = encode_jpeg(cam.render_image(t, x_arm, x_block, rest), quality)
            fields = dict(seq=seq, t=t, jpeg=jpeg, width=cam.width, height=cam.height, quality=quality,
                          capture_t=t, x_s=x_arm, f_s=f_s, px_per_m=None)
            conn.send_bytes(wire.encode("frame", **fields))
            if rec is not None:
                fields.pop("jpeg")
                fields.pop("px_per_m")
                rec.write_image(topic, t, jpeg, frame_id="camera", extra=fields)
            seq += 1
            next_t += period
            stop.wait(max(0.0, next_t - time.monotonic()))
    except (BrokenPipeError, EOFError, OSError):
        pass  # the slave is gone
    finally:
        if rec is not None:
            rec.close()


class _Camera:
    """The simulated camera in a child process, and the thread that publishes its frames."""

    def __init__(self, rate_hz: float, seed: int, record_path: str | None, topic: str, quality: int = 80,
                 make_camera=None):
        ctx = mp.get_context("spawn")  # never fork a process that runs Zenoh threads
        self.shared = ctx.Array("d", 5, lock=False)
        self._stop = ctx.Event()
        self._rx, tx = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(target=_camera_main, name="slave-camera", daemon=True,
                                args=(tx, self.shared, self._stop, rate_hz, seed, quality, record_path, topic,
                                      make_camera))
        self.proc.start()
        tx.close()
        self.sent = 0
        self._thread: threading.Thread | None = None

    def publish_with(self, pub) -> None:
        def pump():
            rx = self._rx
            while True:
                try:
                    payload = rx.recv_bytes()  # blocks without the GIL
                except (EOFError, OSError):
                    return
                try:
                    pub.put(payload)
                except Exception:  # pragma: no cover - session closing
                    return
                self.sent += 1

        self._thread = threading.Thread(target=pump, daemon=True, name="frames")
        self._thread.start()

    def __enter__(self) -> "_Camera":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        self.proc.join(timeout=3.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=2.0)
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._rx.close()


@dataclass
class SlaveOptions:
    """How ``serve`` runs (built by ``common.app.node_cmds`` from the flags and the scenario)."""

    robot: str = "r1"
    scenario: str = ""               # the scenario's name, for logs and the recording
    seed: int = 0                    # seed of the simulated camera
    dt_s: float = 0.001              # servo period
    state_rate_hz: float = 100.0
    watchdog_s: float = 0.1          # for the start-up line (the controller holds the value it uses)
    sals_window: int = 0             # written into the recording's npz
    duration_s: float | None = None  # None: until SIGINT/SIGTERM
    status_every_s: float = 1.0      # 0: no status lines
    spin_s: float = 0.00025
    catch_up: bool = False           # a back-end in tick time (simulated) has late periods caught up, not skipped
    frames_hz: float = 0.0           # camera frames from the simulator view (0: off)
    camera_quality: int = 80         # JPEG quality of those frames (the scenario's camera.quality)
    make_camera: object = None       # picklable () -> camera, built in the camera child; None: the built-in one
    record_dir: Path | None = None   # with ``rec``: the npz and stats go here at exit
    record_chunk_s: float = 60.0
    stats_path: Path | None = None
    realtime: realtime.RealtimePolicy = dataclasses.field(default_factory=realtime.RealtimePolicy)  # --realtime


def serve(hw: Hardware, slave: SlaveController, conf: zenoh.Config, opts: SlaveOptions, *, rec=None,
          view: SimulatorView | None = None) -> int:
    """The 1 kHz servo loop over Zenoh: ``hw`` driven by ``slave``, until a signal or ``opts.duration_s``.

    ``rec`` (an open ``Recorder``, or None) takes every message; ``view`` (a simulated back-end's world, or
    None for a real driver) adds the truth to the 1 kHz series and feeds the camera (``opts.frames_hz``).
    """
    robot = opts.robot
    dt = opts.dt_s
    if opts.frames_hz > 0 and view is None:
        raise ValueError("camera frames need a simulated back-end's view of its world")
    stop = rt.StopFlag().install()
    loop = rt.PeriodicLoop(dt, spin_s=opts.spin_s, catch_up=opts.catch_up)
    clock = loop.now
    series = rt.series_log(opts.record_dir if rec is not None else None, "slave", SLAVE_LOG_COLUMNS, 1.0 / dt,
                           chunk_s=opts.record_chunk_s)
    rejects = wire.RejectCounter()
    counts = {"cmd_rx": 0, "model_rx": 0, "model_refused": 0, "states_sent": 0, "params_sent": 0, "master_restarts": 0,
              "frames_sent": 0}
    k_cmd, k_model, k_state, k_params = (wire.key(robot, c) for c in ("cmd", "model", "state", "params"))
    model_gate = ModelGate()  # model changes: at most one a second (slave.model_gate)
    # oversize payloads are refused uncopied
    inbox = PolledInbox({"cmd": CMD_QUEUE, "model": MODEL_QUEUE}, clock=clock, limits=wire.MAX_PAYLOAD_BYTES,
                        backlog={"cmd": CMD_BACKLOG, "model": MODEL_BACKLOG})
    state_period = 1.0 / opts.state_rate_hz
    truth_sample = view.truth_sample if view is not None else None
    scene_sample = view.scene_sample if view is not None else None
    rc = 0
    with contextlib.ExitStack() as stack:
        # closed in reverse: the hardware first (motor off, whatever happened), then the camera, the
        # subscriptions and the token, the session, and the recording last
        if rec is not None:
            stack.enter_context(rec)
        session = stack.enter_context(zenoh.open(conf))
        token = session.liveliness().declare_token(wire.alive_key(robot, "slave"))
        stack.callback(token.undeclare)
        masters = stack.enter_context(LivelinessWatch(session, wire.alive_key(robot, "master"), clock=clock))
        stack.callback(lambda: [rt.log(f"slave {robot}: {line}") for line in rejects.flush()])
        pub_state = publisher(session, k_state, channel="state")
        pub_params = publisher(session, k_params, channel="params")
        frames = None
        if opts.frames_hz > 0:
            frames = stack.enter_context(_Camera(opts.frames_hz, opts.seed, str(Path(opts.record_dir) /
                                                                              "slave_camera.mcap")
                                                 if rec is not None else None, wire.key(robot, "frame"),
                                                 quality=opts.camera_quality, make_camera=opts.make_camera))
            frames.publish_with(publisher(session, wire.key(robot, "frame"), channel="frame"))
        stack.callback(hw.close)  # also when configure() itself fails
        hw.configure()
        stack.callback(hw.deactivate)  # motor off first, whatever happened
        hw.activate()
        rt.log(f"slave {robot}: running, scenario {opts.scenario}, state {opts.state_rate_hz:g} Hz, watchdog "
               f"{opts.watchdog_s * 1e3:g} ms, zenoh {describe(conf)}")
        # subscribed only now, just before the loop that empties the queues starts (a queue not emptied holds
        # its link back; past Zenoh's lease, 10 s, the link is closed), before the real-time set-up (which
        # promotes Zenoh's threads as they are then); undeclared first when the loop ends
        for k in (k_cmd, k_model):
            stack.callback(inbox.subscribe(session, k).undeclare)
        rt.prepare_process()
        rt_report = realtime.start(opts.realtime, loop, f"slave {robot}", rt.log)
        state_seq = params_seq = 0
        next_state_t = 0.0
        next_status_t = opts.status_every_s if opts.status_every_s > 0 else math.inf
        master_seen_gone = False
        who = f"slave {robot}"
        encode = wire.encode
        t = 0.0
        switches_seen = slave.model_switches
        for t in rt.ticks(loop, stop):
            # ---- the master's liveliness first: a restarted master's commands start at seq 0 ----
            for _t, _k, up in masters.drain():
                if up and master_seen_gone:
                    # a restarted master numbers its commands from 0 again (protocol §3)
                    slave.reset_commands()
                    counts["master_restarts"] += 1
                    rt.log(f"slave {robot}: master is back; accepting its command sequence from 0")
                if not up:
                    master_seen_gone = True
            # ---- messages in (arrival time t_rx on the node clock) ----
            for t_rx, key, payload in inbox.drain():
                if key == k_cmd:
                    msg = rt.decode_or_count(payload, "cmd", key, rejects, t, who)
                    if msg is None:
                        continue
                    counts["cmd_rx"] += 1
                    slave.on_command(t_rx, msg)
                else:
                    msg = rt.decode_or_count(payload, "model", key, rejects, t, who)
                    if msg is None:
                        continue
                    counts["model_rx"] += 1
                    model = slave.screen_model(t_rx, msg)  # the id guard and the terms, on every arrival
                    if model is not None:
                        # applied below, at most once a second (slave.model_gate)
                        # (renumbered: a restarted master's, or one that took the id guard over: applied though
                        # its id is not above the current one)
                        model_gate.offer(t_rx, {"model_id": int(msg["model_id"]), "model": model,
                                                "renumbered": slave.model_renumbered})
                    elif slave.model_error.startswith(f"model {int(msg['model_id'])} refused"):  # at most 1/s
                        counts["model_refused"] += 1  # a term this slave does not know: current model kept
                        rt.log(f"slave {robot}: {slave.model_error}")
                if rec is not None:
                    rec.write(key, t_rx, msg)
                for why in slave.drain_refusals():  # decoded but implausible (common/semantic.py)
                    line = rejects.record(key, why, t)
                    if line:
                        rt.log(f"{who}: {line}")
            model_msg = model_gate.take(t)
            if model_msg is not None and (model_msg["model_id"] > slave.model_id_target or model_msg["renumbered"]):
                slave.set_model(model_msg["model"], model_msg["model_id"])  # formed over the next periods
                model_gate.applied(t)
            # ---- one servo period ----
            reading = hw.read(t)
            motor = slave.step(t, reading)
            hw.write(t, motor)
            if slave.model_switches != switches_seen:  # a model change took effect in this period
                switches_seen = slave.model_switches
                rt.log(f"slave {robot}: model {slave.model_id}: {', '.join(slave.model.specs)}")
            # ---- messages out ----
            if t + 1e-9 >= next_state_t:
                st = slave.state_fields(t)
                payload = encode("state", seq=state_seq, t=t, **st)
                pub_state.put(payload)
                state_seq += 1
                next_state_t += state_period
                if next_state_t <= t:
                    next_state_t = t + state_period
                if rec is not None:
                    st["seq"], st["t"] = state_seq - 1, t
                    rec.write(k_state, t, st)
            pf = slave.params_fields(t)
            if pf is not None:
                pub_params.put(encode("params", seq=params_seq, t=t, **pf))
                params_seq += 1
                if rec is not None:
                    pf["seq"], pf["t"] = params_seq - 1, t
                    rec.write(k_params, t, pf)
            if series is not None:
                x_true, f_true = truth_sample() if truth_sample is not None else (math.nan, math.nan)
                series.add(*slave_series.row(t, slave, reading.position_m, motor, x_true, f_true),
                           WATCHDOG_CODE[slave.watchdog])
            if frames is not None:
                sh = frames.shared
                sh[0], (sh[1], sh[2], sh[3]), sh[4] = t, scene_sample(), slave.f
            if t >= next_status_t:
                next_status_t += opts.status_every_s
                rt.log(_status(robot, t, slave, counts, state_seq, rejects, loop.window_summary()))
            if opts.duration_s is not None and t >= opts.duration_s:
                break
    if frames is not None:
        counts["frames_sent"] = frames.sent
    counts["states_sent"], counts["params_sent"] = state_seq, params_seq
    final = slave.final_params()
    final_by_name = {n: v for n, v in zip(slave.model.param_names, final["theta"])}
    summary = {
        "node": "slave", "robot": robot, "scenario": opts.scenario, "seed": opts.seed, "t_end_s": t,
        "stopped_by": "signal %s" % stop.signal if stop.signal else "duration",
        "loop": loop.summary(), "realtime": realtime.finish(rt_report, loop), "cpu_s": rt.cpu_seconds(),
        "counts": counts,
        "rejected": {"total": rejects.total, "by_fault": rejects.by_fault()},
        "inbox_dropped": inbox.dropped, "inbox_held_back": inbox.held_back, "watchdog_trips": slave.watchdog_trips,
        "stale_commands": slave.stale_commands,
        "late_commands": slave.late_commands,
        "transit_rebases": slave.transit_rebases,
        "model_changes": {"deferred": model_gate.deferred, "superseded": model_gate.superseded},
        "contact_episodes": slave.contact.episodes, "sals_samples": slave.sals_samples,
        "sensor_faults": slave.sensor_faults, "force_saturated": slave.saturated, "force_outliers": slave.outliers,
        "servo_gaps": slave.gaps, "drive_trips": getattr(hw, "drive_trips", None),
        "final_params": final_by_name, "final_params_valid": bool(final["valid"]), "sals_reason": slave.sals.reason or "",
        "truth": view.nominal() if view is not None else {}, "hardware_state": hw.state.value,
        "recording": None if rec is None else {"failed": rec.failed, "dropped": rec.dropped,
                                               "messages": rec.message_count, "series_failed": series.failed,
                                               "series_dropped_rows": series.dropped},
    }
    if rec is not None:
        rec.close()
        d = Path(opts.record_dir)
        # a full disk (or a vanished directory) costs the recording, never the exit status or the --stats file
        rt.save_or_log("slave", d / "slave_log.npz", lambda path: series.save_npz(
            path, final_params=json.dumps(final_by_name), final_params_valid=bool(final["valid"]),
            truth=json.dumps(summary["truth"]), dt_s=dt, window=opts.sals_window))
        rt.save_or_log("slave", d / "slave_stats.json", lambda path: rt.write_json(path, summary))
    if opts.stats_path is not None:
        rt.save_or_log("slave", Path(opts.stats_path), lambda path: rt.write_json(path, summary))
    ls = summary["loop"]
    rt.log(f"slave {robot}: stopped at t={t:.1f} s ({summary['stopped_by']}), motor off (hardware "
           f"{summary['hardware_state']}); loop p50 {ls['p50_ms']} ms p99 {ls['p99_ms']} ms max {ls['max_ms']} ms, "
           f"missed {ls['missed']}; commands {counts['cmd_rx']}, rejected {rejects.total}")
    assert hw.state is not Lifecycle.ACTIVE
    return rc


def _status(robot, t, slave, counts, state_seq, rejects, win) -> str:
    c = slave.contact
    cp = c.contact_position_m
    s = slave.sals
    est = s.last_valid
    sals = "filling"
    if est is not None:
        sals = " ".join(f"{n}={v:.3g}" for n, v in zip(slave.model.param_names, est))
    age = 0.0 if slave.applied_t is None else t - slave.applied_t
    return (f"slave {robot} t={t:7.1f}s | watchdog {slave.watchdog} cmd {slave.applied_seq} age {age * 1e3:.0f} ms"
            f" | x {slave.x * 1e3:6.2f} mm f {slave.f:5.2f} N contact {'yes' if c.in_contact else 'no'}"
            f"{'' if cp is None else f' at {cp * 1e3:.1f} mm'} | SALS {sals} | rx cmd {counts['cmd_rx']} "
            f"rejected {rejects.total} | loop p99 {win.get('p99_ms', 0):.2f} ms max {win.get('max_ms', 0):.2f} ms "
            f"missed {win['missed']}")
