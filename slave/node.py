"""The slave node: HAL, 1 kHz servo loop, SALS, state and params over Zenoh.

Imperative shell around :class:`slave.servo.SlaveController` (the decision
core) and a HAL back-end (simulated hardware by default, built from the
same scenario files as ``teleop sim``). One thread owns the hardware and the
loop; Zenoh callbacks only put the received bytes into an inbox that the loop
drains at the start of every period.

Per period (1 kHz, ``common.rt.PeriodicLoop`` on the monotonic clock; with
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

import json
import math
import sys
import threading
import time
from pathlib import Path

from common import rt, wire
from common import scenario as scenario_mod
from common.shell import realtime
from common.zenoh_util import Inbox, LivelinessWatch, add_zenoh_arguments, config_from_args, describe, publisher

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"

SLAVE_LOG_COLUMNS = ("t", "x", "f", "motor_N", "x_ref", "in_contact", "contact_position_m", "cmd_seq", "cmd_age_s",
                     "x_true", "f_true", "watchdog")
WATCHDOG_CODE = {"idle": 0.0, "ok": 1.0, "hold": 2.0}


def add_arguments(p) -> None:
    rt.add_common_node_arguments(p, role="slave")
    realtime.add_arguments(p)
    add_zenoh_arguments(p, defaults=f" (default: listen on {DEFAULT_LISTEN})")
    p.add_argument("--scenario", default="paper",
                   help="scenario for the simulated hardware and environment (%s, or a TOML file)"
                        % ", ".join(scenario_mod.available()))
    p.add_argument("--hidden", action="append", metavar="EFFECT",
                   help="hide an effect in the simulated environment (repeatable)")
    p.add_argument("--seed", type=int, help="seed of the simulated sensors (default: the scenario's)")
    p.add_argument("--state-rate", type=float, metavar="HZ",
                   help="state messages per second (default: the scenario's link.state_rate_hz, 100; at most 1000)")
    p.add_argument("--watchdog", type=float, metavar="S",
                   help="hold when no command arrived for S seconds (default: the scenario's slave.watchdog_s, 0.1)")
    p.add_argument("--stale-after", type=float, metavar="S",
                   help="refuse a command that arrives more than S later than the best transit seen from its master "
                        "(a backlog released after a link cut; default: the watchdog gap)")
    p.add_argument("--frames", type=float, default=0.0, metavar="HZ",
                   help="publish camera frames of the simulated side-view camera at HZ on teleop/<robot>/frame "
                        "(0: off, the default); rendered and encoded in a child process, recorded (with --record) "
                        "to DIR/slave_camera.mcap")


def _overrides(args) -> dict:
    o: dict = {}
    if args.hidden:
        o["environment.hidden"] = list(args.hidden)
    if args.seed is not None:
        o["seed"] = args.seed
    if args.state_rate is not None:
        o["link.state_rate_hz"] = float(args.state_rate)
    if args.watchdog is not None:
        o["slave.watchdog_s"] = float(args.watchdog)
    return o


def _camera_main(conn, shared, stop, rate_hz: float, seed: int, quality: int, record_path: str | None,
                 topic: str) -> None:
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
    from slave.camera import SimCamera, encode_jpeg

    rec = None
    if record_path:
        from common.recording import Recorder

        rec = Recorder(record_path, node="slave-camera", clock="monotonic")
    cam = SimCamera(fps=rate_hz, seed=seed)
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

    def __init__(self, rate_hz: float, seed: int, record_path: str | None, topic: str, quality: int = 80):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # never fork a process that runs Zenoh threads
        self.shared = ctx.Array("d", 5, lock=False)
        self._stop = ctx.Event()
        self._rx, tx = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(target=_camera_main, name="slave-camera", daemon=True,
                                args=(tx, self.shared, self._stop, rate_hz, seed, quality, record_path, topic))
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

    def close(self) -> None:
        self._stop.set()
        self.proc.join(timeout=3.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=2.0)
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._rx.close()


def run(args) -> int:
    import zenoh

    from common.simulation import build
    from slave.hal import Lifecycle
    from slave.simulated import SimulatedHardware  # the default back-end

    loaded = scenario_mod.load_for_node("slave", args.robot, args.scenario, _overrides(args))
    if loaded is None:
        return 2
    robot, sc = loaded
    if sc.link.state_rate_hz > 1000.0:
        print("teleop slave: error: --state-rate must be at most 1000 Hz", file=sys.stderr)
        return 2
    dt = sc.dt_s
    hw, slave, _master, _op = build(sc)
    if args.stale_after is not None:
        if not args.stale_after > 0:
            print("teleop slave: error: --stale-after must be > 0", file=sys.stderr)
            return 2
        slave.p.stale_after_s = float(args.stale_after)
    stop = rt.StopFlag().install()
    # simulated hardware lives in tick time: late periods are caught up, not skipped (see common.rt)
    loop = rt.PeriodicLoop(dt, spin_s=max(0.0, args.spin_us) * 1e-6, catch_up=isinstance(hw, SimulatedHardware))
    clock = loop.now
    conf = config_from_args(args, default_listen=[DEFAULT_LISTEN])
    rec = rt.open_recorder(args, "slave", metadata={"robot": robot, "scenario": sc.name, "seed": str(sc.seed)})
    series = rt.series_log(args, "slave", SLAVE_LOG_COLUMNS, 1.0 / dt)
    rejects = wire.RejectCounter()
    counts = {"cmd_rx": 0, "model_rx": 0, "model_refused": 0, "states_sent": 0, "params_sent": 0, "master_restarts": 0,
              "frames_sent": 0}
    k_cmd, k_model, k_state, k_params = (wire.key(robot, c) for c in ("cmd", "model", "state", "params"))
    inbox = Inbox(clock=clock)
    state_period = 1.0 / sc.link.state_rate_hz
    phys = getattr(hw, "physics", None)
    frames = None
    if args.frames > 0:
        if phys is None:
            print("teleop slave: error: --frames needs the simulated hardware's camera", file=sys.stderr)
            return 2
        frames = _Camera(args.frames, sc.seed, str(Path(args.record) / "slave_camera.mcap") if args.record else None,
                         wire.key(robot, "frame"))
    rc = 0
    with zenoh.open(conf) as session:
        token = session.liveliness().declare_token(wire.alive_key(robot, "slave"))
        subs = [session.declare_subscriber(k_cmd, inbox.callback), session.declare_subscriber(k_model, inbox.callback)]
        masters = LivelinessWatch(session, wire.alive_key(robot, "master"), clock=clock)
        pub_state = publisher(session, k_state, channel="state")
        pub_params = publisher(session, k_params, channel="params")
        if frames is not None:
            frames.publish_with(publisher(session, wire.key(robot, "frame"), channel="frame"))
        hw.configure()
        hw.activate()
        rt.log(f"slave {robot}: running, scenario {sc.name}, state {sc.link.state_rate_hz:g} Hz, watchdog "
               f"{sc.slave.watchdog_s * 1e3:g} ms, zenoh {describe(conf)}")
        rt.prepare_process()
        rt_report = realtime.start(args, loop, f"slave {robot}", sc.realtime, rt.log)
        state_seq = params_seq = 0
        next_state_t = 0.0
        next_status_t = args.status_every if args.status_every > 0 else math.inf
        master_seen_gone = False
        who = f"slave {robot}"
        encode = wire.encode
        t = 0.0
        try:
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
                        before = slave.model_id
                        if slave.on_model(t_rx, msg):
                            rt.log(f"slave {robot}: model {slave.model_id}: {', '.join(slave.model.specs)}")
                        elif int(msg["model_id"]) > before and getattr(slave, "model_error", ""):
                            counts["model_refused"] += 1  # a term this slave does not know: current model kept
                            rt.log(f"slave {robot}: {slave.model_error}")
                    if rec is not None:
                        rec.write(key, t_rx, msg)
                # ---- one servo period ----
                reading = hw.read(t)
                motor = slave.step(t, reading)
                hw.write(t, motor)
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
                    c = slave.contact
                    cp = c.contact_position_m
                    series.add(t, reading.position_m, slave.f, motor, slave.servo.x_ref, 1.0 if c.in_contact else 0.0,
                               math.nan if cp is None else cp, float(slave.applied_seq),
                               0.0 if slave.applied_t is None else t - slave.applied_t,
                               phys.x_a if phys is not None else math.nan,
                               phys.contact_force_N if phys is not None else math.nan,
                               WATCHDOG_CODE[slave.watchdog])
                if frames is not None:
                    sh = frames.shared
                    sh[0], sh[1], sh[2], sh[3], sh[4] = t, phys.x_a, phys.x_b, phys.rest_position_m, slave.f
                if t >= next_status_t:
                    next_status_t += args.status_every
                    rt.log(_status(robot, t, slave, counts, state_seq, rejects, loop.window_summary()))
                if args.duration is not None and t >= args.duration:
                    break
        finally:
            hw.deactivate()  # motor off first, whatever happened
            if frames is not None:
                frames.close()
                counts["frames_sent"] = frames.sent
            for line in rejects.flush():
                rt.log(f"slave {robot}: {line}")
            masters.undeclare()
            for s in subs:
                s.undeclare()
            token.undeclare()
    counts["states_sent"], counts["params_sent"] = state_seq, params_seq
    hw.close()
    final = slave.final_params()
    final_by_name = {n: v for n, v in zip(slave.model.param_names, final["theta"])}
    summary = {
        "node": "slave", "robot": robot, "scenario": sc.name, "seed": sc.seed, "t_end_s": t,
        "stopped_by": "signal %s" % stop.signal if stop.signal else "duration",
        "loop": loop.summary(), "realtime": realtime.finish(rt_report, loop), "cpu_s": rt.cpu_seconds(), "counts": counts,
        "rejected": {"total": rejects.total, "by_fault": rejects.by_fault()},
        "inbox_dropped": inbox.dropped, "watchdog_trips": slave.watchdog_trips, "stale_commands": slave.stale_commands,
        "late_commands": slave.late_commands, "transit_rebases": slave.transit_rebases,
        "contact_episodes": slave.contact.episodes, "sals_samples": slave.sals_samples,
        "sensor_faults": slave.sensor_faults, "force_saturated": slave.saturated, "force_outliers": slave.outliers,
        "servo_gaps": slave.gaps, "drive_trips": getattr(hw, "drive_trips", None),
        "final_params": final_by_name, "final_params_valid": bool(final["valid"]), "sals_reason": slave.sals.reason or "",
        "truth": hw.truth() if hasattr(hw, "truth") else {}, "hardware_state": hw.state.value,
        "recording": None if rec is None else {"failed": rec.failed, "dropped": rec.dropped,
                                               "messages": rec.message_count, "series_failed": series.failed,
                                               "series_dropped_rows": series.dropped},
    }
    if rec is not None:
        rec.close()
        d = Path(args.record)
        # a full disk (or a vanished directory) costs the recording, never the exit status or the --stats file
        rt.save_or_log("slave", d / "slave_log.npz", lambda path: series.save_npz(
            path, final_params=json.dumps(final_by_name), final_params_valid=bool(final["valid"]),
            truth=json.dumps(summary["truth"]), dt_s=dt, window=sc.sals.window))
        rt.save_or_log("slave", d / "slave_stats.json", lambda path: rt.write_json(path, summary))
    if args.stats:
        rt.save_or_log("slave", Path(args.stats), lambda path: rt.write_json(path, summary))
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
