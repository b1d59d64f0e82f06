"""The master node: operator, virtual model, corrections, force reflection.

Imperative shell around :class:`master.core.MasterController` and an operator
(the scripted :class:`master.operator.SimulatedOperator` by default). The
local loop runs at 1 kHz on the monotonic clock and never waits on the
network: arriving ``state``/``params`` wait in Zenoh's own queues
(``common.shell.zenoh_session.PolledInbox``), which the loop empties at the
start of a period (arrival time: that period's), then the operator feels the
force of the virtual model (eq. 11)
computed in the same period, and a ``cmd`` goes out every 1/cmd-rate s.

Link status (round trip from the echoed command sequence number, loss from
gaps in the state sequence, age of the newest state, the slave's watchdog)
is printed in the periodic status lines and kept in the stats.

``--record DIR`` writes ``DIR/master.mcap`` (every message sent and received,
one channel per key), and at exit ``DIR/master_log.npz`` with the 1 kHz
series of ``master.series.MASTER_COLUMNS`` plus ``sent_t`` (the send time
of command k at index k), from which ``teleop demo`` computes the same
metrics as ``teleop sim``; plus ``DIR/master_stats.json``.

Camera frames (``teleop/<robot>/frame``, from ``slave --frames HZ``) are
decoded, localised and overlaid off the loop (``master.vision_worker``: by
default in a child process with its own GIL, ``--vision-worker thread`` in a
thread): the newest frame wins, bad frames are dropped and counted, and
the environment position the image gives goes back to the loop, which
applies it to the virtual model before the first contact
(``--wait-for-vision S`` holds the simulated operator until it has). With
``--record`` the overlaid frames go to ``DIR/master.mcap``
(``teleop/<robot>/overlay``, ``foxglove.CompressedImage``) and the per-frame
overlay errors to ``DIR/master_frames.json``.

``--console PORT`` serves the operator console (``master.console``) on
http://127.0.0.1:PORT/ from threads of this process that read snapshots the
loop publishes at 25 Hz; model changes and the page's operator commands come
back through queues that the loop drains.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import sys
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import zenoh

from common import terms as terms_mod
from common import wire
from common.shell import realtime
from common.shell import runtime as rt
from common.shell.zenoh_session import PolledInbox, LivelinessWatch, describe, publisher
from master import series as master_series
from master.console import Console, DrivenOperator, next_terms
from master.core import MasterController
from master.live_diagnosis import LiveDiagnosis
from master.series import MASTER_COLUMNS
from master.vision_worker import VisionWorker

#: ``PolledInbox`` sizes: samples each key's queue holds inside Zenoh between two periods (the loop moves at most
#: 64 a key a period), and entries its backlog holds (each within ``wire.MAX_PAYLOAD_BYTES``: 410 MB of states,
#: 164 MB of params at most), the oldest dropped and counted beyond
STATE_QUEUE, PARAMS_QUEUE = 128, 16
STATE_BACKLOG, PARAMS_BACKLOG = 100_000, 10_000

@dataclass
class MasterOptions:
    """How ``serve`` runs (built by ``common.app.node_cmds`` from the flags and the scenario)."""

    robot: str = "r1"
    scenario: str = ""                      # the scenario's name, for logs and the recording
    correction: str = "full"                # for logs and the recording (the controller holds the mode it runs)
    seed: int = 0
    dt_s: float = 0.001
    cmd_rate_hz: float = 100.0
    delay_s: float = 0.0                    # the scenario's one-way delay, written into the recording
    max_round_trip_s: float = 200.0         # sizes the camera's prediction history (and names the limit in logs)
    apriori_rest_m: float = 0.0             # for the log line when the camera first localises the object
    camera_record_every: int = 1
    camera_quality: int = 80
    vision: bool = True                     # localise and overlay camera frames off the loop
    vision_worker: str = "process"          # "process" or "thread"
    frame_shape: tuple = (480, 640)         # the slave's camera frames (rows, columns)
    camera_target: object = None            # its calibration target (master.vision.CalibrationTarget; None: default)
    wait_for_vision_s: float | None = None  # hold the simulated operator until the camera has set the model up
    console_port: int | None = None         # serve the operator console (0: any free port)
    console_bind: str = "127.0.0.1"
    console_allow_hosts: tuple = ()         # Host names the console is reached by besides its bind address
    diagnose_every_s: float = 5.0
    diagnose_window_s: float = 60.0
    duration_s: float | None = None         # None: until SIGINT/SIGTERM
    status_every_s: float = 1.0
    spin_s: float = 0.00025
    record_dir: Path | None = None          # with ``rec``: the npz, stats and frames go here at exit
    record_chunk_s: float = 60.0
    stats_path: Path | None = None
    effects_files: tuple = ()               # user effect files, loaded by the live-diagnosis child as here
    realtime: realtime.RealtimePolicy = dataclasses.field(default_factory=realtime.RealtimePolicy)  # --realtime


def serve(master: MasterController, operator, conf: zenoh.Config, opts: MasterOptions, *, rec=None,
          model_msg: dict | None = None) -> int:
    """The master's 1 kHz local loop over Zenoh until a signal or ``opts.duration_s``.

    ``operator`` is stepped with the loop's time (``SimulatedOperator``, or a device driver with the same
    ``step(t_s, f_felt_N)``); ``rec`` (an open ``Recorder``, or None) takes every message; ``model_msg`` (from
    ``master.change_model``, or ``master.announced_model()``: the CLI always passes one) asks the slave for a model
    and is re-published every second.
    """
    robot = opts.robot
    dt = opts.dt_s
    stop = rt.StopFlag().install()
    # the simulated operator and the virtual model advance one fixed period per tick: catch up late periods
    loop = rt.PeriodicLoop(dt, spin_s=opts.spin_s, catch_up=True)
    clock = loop.now
    record_dir = opts.record_dir if rec is not None else None
    series = rt.series_log(record_dir, "master", MASTER_COLUMNS + ("rtt_s",), 1.0 / dt, chunk_s=opts.record_chunk_s)
    sent_t = rt.series_log(record_dir, "master", ("t",), opts.cmd_rate_hz, chunk_s=opts.record_chunk_s,
                           suffix="sent")
    rejects = wire.RejectCounter()
    counts = {"cmd_sent": 0, "state_rx": 0, "params_rx": 0, "model_sent": 0, "slave_restarts": 0}
    k_cmd, k_model, k_state, k_params = (wire.key(robot, c) for c in ("cmd", "model", "state", "params"))
    # oversize payloads are refused uncopied
    inbox = PolledInbox({"state": STATE_QUEUE, "params": PARAMS_QUEUE}, clock=clock, limits=wire.MAX_PAYLOAD_BYTES,
                        backlog={"state": STATE_BACKLOG, "params": PARAMS_BACKLOG})
    vm = master.vm
    link = master.link
    t = 0.0
    vw = console = diag = None
    # every resource goes on one stack, closed in reverse whatever happens: the recording last; the console and
    # the vision worker after the session (their subscriptions, entered later, are undeclared first)
    stack = contextlib.ExitStack()
    if rec is not None:
        stack.enter_context(rec)
    if opts.vision:
        vw = VisionWorker(vm, mode=opts.vision_worker, recorder=rec, topic=f"teleop/{robot}/overlay",
                          record_every=opts.camera_record_every, quality=opts.camera_quality,
                          want_jpeg=opts.console_port is not None, clock=clock, horizon_s=opts.max_round_trip_s,
                          log=lambda line: rt.log(f"master {robot}: {line}"), frame_shape=opts.frame_shape,
                          target=opts.camera_target)
        stack.enter_context(vw)
    vision_hold = vw is not None and opts.wait_for_vision_s is not None and opts.wait_for_vision_s > 0
    scripted_start_s = operator.p.start_s
    if vision_hold:
        operator.p.start_s = max(scripted_start_s, opts.wait_for_vision_s)
    if opts.console_port is not None:
        operator = DrivenOperator(operator)
        info = {"robot": robot, "scenario": opts.scenario, "correction": opts.correction, "dt_s": dt,
                "terms_available": terms_mod.available_terms(),
                "diagnosis": {"every_s": opts.diagnose_every_s, "window_s": opts.diagnose_window_s}}
        for port in (opts.console_port, 0):  # the console is an aid: a port already taken costs its number, not the run
            try:
                console = Console(port, bind=opts.console_bind, master=master, operator=operator, loop=loop,
                                  vision=vw, log=rt.log, diag_window_s=opts.diagnose_window_s,
                                  loop_summary=loop.summary, info=info, allow_hosts=opts.console_allow_hosts)
                stack.enter_context(console)
                break
            except ValueError as e:  # a bind or allow-list the guard refuses (master.console_guard)
                print(f"teleop master: error: {e}", file=sys.stderr)
                stack.close()
                return 2
            except OSError as e:
                if port != 0 and e.errno == errno.EADDRINUSE:
                    rt.log(f"master {robot}: console: port {port} is taken; serving on a free port instead")
                    continue
                print(f"teleop master: error: --console {opts.console_bind}:{port}: {e}", file=sys.stderr)
                stack.close()
                return 2
        if vw is not None:
            vw.on_result = console.on_frame
    with stack:
        session = stack.enter_context(zenoh.open(conf))
        token = session.liveliness().declare_token(wire.alive_key(robot, "master"))
        stack.callback(token.undeclare)
        if vw is not None:
            stack.callback(session.declare_subscriber(wire.key(robot, "frame"), vw.callback).undeclare)
        slaves = stack.enter_context(LivelinessWatch(session, wire.alive_key(robot, "slave"), clock=clock))
        stack.callback(lambda: [rt.log(f"master {robot}: {line}") for line in rejects.flush()])
        if vw is not None:
            vw.start()
        if console is not None:
            console.liveliness = slaves
            console.start()
            rt.log(f"master {robot}: console on {console.url}")
            if opts.diagnose_every_s > 0:
                diag = stack.enter_context(LiveDiagnosis(
                    console.diagnosis_data, console.on_diagnosis, every_s=opts.diagnose_every_s,
                    log=lambda line: rt.log(f"master {robot}: {line}"), effects_files=opts.effects_files).start())
        pub_cmd = publisher(session, k_cmd, channel="cmd")
        pub_model = publisher(session, k_model, channel="model")
        rt.log(f"master {robot}: running, scenario {opts.scenario}, correction {opts.correction}, commands "
               f"{opts.cmd_rate_hz:g} Hz, zenoh {describe(conf)}")
        # subscribed only now, just before the loop that empties the queues starts (a queue not emptied holds
        # its link back; past Zenoh's lease, 10 s, the link is closed), before the real-time set-up (which
        # promotes Zenoh's threads as they are then); undeclared first when the loop ends
        for k in (k_state, k_params):
            stack.callback(inbox.subscribe(session, k).undeclare)
        rt.prepare_process()
        rt_report = realtime.start(opts.realtime, loop, f"master {robot}", rt.log)
        f_felt = 0.0
        model_seq = 0
        next_model_t = 0.0
        next_status_t = opts.status_every_s if opts.status_every_s > 0 else math.inf
        warned_round_trip = False
        slave_seen_gone = False
        encode = wire.encode
        for t in rt.ticks(loop, stop):
            # ---- the slave's liveliness first, then its messages ----
            for _t, _k, up in slaves.drain():
                if up and slave_seen_gone:
                    master.on_slave_back(_t)  # its state sequence starts at 0 again (protocol §3); resync
                    counts["slave_restarts"] += 1
                    rt.log(f"master {robot}: slave is back at t={_t:.3f} s; accepting its state sequence from 0")
                if not up:
                    slave_seen_gone = True
                    master.on_slave_lost(_t)  # model data stale, force from the virtual model (master/core.py)
                    rt.log(f"master {robot}: slave lost (liveliness) at t={_t:.3f} s; {master.safety_flag()}")
            # ---- messages in ----
            for t_rx, key, payload in inbox.drain():
                kind = "state" if key == k_state else "params"
                msg = rt.decode_or_count(payload, kind, key, rejects, t, f"master {robot}")
                if msg is None:
                    continue
                if kind == "state":
                    counts["state_rx"] += 1
                    n_states = link.states
                    master.on_state(t_rx, msg)
                    if link.states != n_states:  # accepted (not a duplicate or reordered)
                        if vw is not None:
                            vw.on_state(msg["t"], master.last_answer_t)
                        if console is not None:
                            console.on_state(t_rx, msg, master.last_answer_t)
                else:
                    counts["params_rx"] += 1
                    master.on_params(t_rx, msg)
                    if console is not None:
                        console.on_params(t_rx, msg)
                if rec is not None:
                    rec.write(key, t_rx, msg)
            for ch, why in master.drain_refusals():  # decoded but implausible (common/semantic.py): counted, logged
                line = rejects.record(k_state if ch == "state" else k_params, why, t)
                if line:
                    rt.log(f"master {robot}: {line}")
            # ---- one local period: operator, virtual model, reflection ----
            x_m, xd_m = operator.step(t, f_felt)
            f_felt, cmd = master.step(t, x_m, xd_m)
            if vw is not None:  # vision: snapshots out, environment positions from the image back in
                vw.record(t + dt, vm, master.slave_in_contact)
                for x_img in vw.positions():
                    if vm.on_vision_position(x_img):
                        vw.positions_applied += 1
                        if vw.positions_applied == 1:
                            rt.log(f"master {robot}: t={t:.2f} s: environment at {x_img * 1e3:.2f} mm from the "
                                   f"camera (a priori {opts.apriori_rest_m * 1e3:.2f} mm)")
                            if console is not None:
                                console.on_event(t, "vision", f"object localised in the image at "
                                                              f"{x_img * 1e3:.2f} mm")
                            if vision_hold:  # the model is set up from the camera: the operator may start
                                operator.p.start_s = max(scripted_start_s, min(operator.p.start_s, t + 1.0))
            if console is not None:
                console.on_tick(t, x_m, f_felt)
                for req in console.requests():  # model changes asked for on the page: applied here
                    model_msg, next_model_t = _console_model_change(robot, t, master, console, model_msg,
                                                                    next_model_t, req)
            if cmd is not None:
                payload = encode("cmd", t=t, **cmd)
                pub_cmd.put(payload)
                counts["cmd_sent"] += 1
                if sent_t is not None:
                    sent_t.add(t)
                if rec is not None:
                    cmd["t"] = t
                    rec.write(k_cmd, t, cmd)
            if model_msg is not None and t >= next_model_t:
                pub_model.put(encode("model", seq=model_seq, t=t, **model_msg))
                if rec is not None:
                    rec.write(k_model, t, dict(model_msg, seq=model_seq, t=t))
                model_seq += 1
                next_model_t = t + 1.0
            if series is not None:
                series.add(*master_series.row(t, x_m, xd_m, f_felt, master, operator.target_N),
                           math.nan if link.rtt_s is None else link.rtt_s)
            if link.unanswerable and not warned_round_trip:
                warned_round_trip = True
                rt.log(f"master {robot}: t={t:.2f} s: the round trip is longer than --max-round-trip "
                       f"{opts.max_round_trip_s:g} s: states answer commands no longer in the table, so the "
                       f"model is not corrected from them (counted as unanswerable; raise --max-round-trip)")
            if t >= next_status_t:
                next_status_t += opts.status_every_s
                rt.log(_status(robot, t, master, x_m, rejects, loop.window_summary()))
            if opts.duration_s is not None and t >= opts.duration_s:
                break
    counts["model_sent"] = model_seq
    vision_summary = vw.summary() if vw is not None else None
    summary = {
        "node": "master", "robot": robot, "scenario": opts.scenario, "correction": opts.correction, "seed": opts.seed,
        "t_end_s": t, "stopped_by": "signal %s" % stop.signal if stop.signal else "duration",
        "loop": loop.summary(), "realtime": realtime.finish(rt_report, loop), "cpu_s": rt.cpu_seconds(),
        "counts": counts,
        "rejected": {"total": rejects.total, "by_fault": rejects.by_fault()}, "inbox_dropped": inbox.dropped,
        "inbox_held_back": inbox.held_back,
        "link": {"rtt_s": link.rtt_s, "states": link.states, "states_lost": link.states_lost, "params": link.params,
                 "slave_watchdog": link.slave_watchdog, "state_age_s": link.state_age_s,
                 "unanswerable": link.unanswerable, "max_round_trip_s": opts.max_round_trip_s,
                 "refused_states": link.refused_states, "foreign_answers": link.foreign_answers},
        "params_used": vm.params_updates, "params_rejected": master.params_rejected,
        "haptic": master.haptic.summary(), "bad_commands": master.bad_commands,
        "contact_updates": vm.contact_updates, "slave_link": master.slave_link_summary(),
        "recording": None if rec is None else {"failed": rec.failed, "dropped": rec.dropped,
                                               "messages": rec.message_count, "series_failed": series.failed,
                                               "series_dropped_rows": series.dropped},
        "vision": vision_summary,
        "console": None if console is None else {
            "url": console.base_url, "token_required": console.guard.token is not None,  # never the token itself
            "requests": console.requests_served, "model_requests": console.model_requests,
            "drive_requests": console.drive_requests, "page_takeovers": operator.takeovers,
            "diagnoses": None if diag is None else diag.runs},
    }
    if rec is not None:
        rec.close()
        d = Path(opts.record_dir)
        # a full disk costs these files (one line each), never the exit status; the series are written from
        # their spill folders one column at a time
        sent = sent_t.arrays()["t"]  # 100 Hz: small
        sent_t.close()
        rt.save_or_log("master", d / "master_log.npz", lambda path: series.save_npz(
            path, sent_t=sent, dt_s=dt, delay_s=opts.delay_s, correction=opts.correction,
            scenario=json.dumps(opts.scenario)))
        rt.save_or_log("master", d / "master_stats.json", lambda path: rt.write_json(path, summary))
        if vw is not None:  # per-frame overlay errors, for the demo's overlay_error_px (fusion.summarise)
            frames = {"frames": [r.as_json() for r in vw.records], "vision": vision_summary}
            rt.save_or_log("master", d / "master_frames.json", lambda path: rt.write_json(path, frames))
    if opts.stats_path is not None:
        rt.save_or_log("master", Path(opts.stats_path), lambda path: rt.write_json(path, summary))
    ls = summary["loop"]
    rtt = link.rtt_s
    rt.log(f"master {robot}: stopped at t={t:.1f} s ({summary['stopped_by']}); loop p50 {ls['p50_ms']} ms p99 "
           f"{ls['p99_ms']} ms max {ls['max_ms']} ms, missed {ls['missed']}; states {link.states} "
           f"(lost {link.states_lost}), rtt {'-' if rtt is None else f'{rtt:.4f} s'}")
    return 0


def _console_model_change(robot, t, master, console, model_msg, next_model_t, req):
    """A model change the console asked for, applied on the loop thread: (model message, when to publish it).

    ``add``/``replaces`` edit the model this master announces (its expected terms: what the slave estimates once
    it follows), never the terms a slave last reported (before the master announced from its start, those of a
    slave still on an earlier master's model could be built on)."""
    current = list((model_msg if model_msg is not None else master.announced_model())["terms"])
    try:
        terms = list(req[1]) if req[0] == "set" else next_terms(current, req[1], req[2])
        new = master.change_model(terms)
    except ValueError as e:
        rt.log(f"master {robot}: console: model change refused: {e}")
        console.on_event(t, "refused", f"model change refused: {e}")
        return model_msg, next_model_t
    added = req[1] if req[0] == "add" else ""
    console.requested_terms = list(new["terms"])
    console.on_event(t, "model", f"model {new['model_id']}: {', '.join(new['terms'])}", model_id=new["model_id"],
                     terms=list(new["terms"]), added=added)
    rt.log(f"master {robot}: t={t:.2f} s: console: model {new['model_id']} -> {', '.join(new['terms'])}")
    return new, t  # published in this period, then once a second


def _status(robot, t, master, x_m, rejects, win) -> str:
    link = master.link
    vm = master.vm
    if link.states == 0:
        ln = "link: no state yet"
    else:
        n = link.states + link.states_lost
        loss = 100.0 * link.states_lost / n if n else 0.0
        rtt = "-" if link.rtt_s is None else f"{link.rtt_s:.3f} s"
        age = "-" if link.state_age_s is None else f"{link.state_age_s * 1e3:.0f} ms"
        ln = f"link: rtt {rtt} loss {loss:.1f} % state age {age} slave {link.slave_watchdog}"
    return (f"master {robot} t={t:7.1f}s | {ln} | x_m {x_m * 1e3:6.2f} mm x_v {vm.x_v * 1e3:6.2f} mm "
            f"f_v {master.reflected_N:5.2f} N contact {'yes' if vm.in_contact else 'no'} | params used "
            f"{vm.params_updates} | rejected {rejects.total} | loop p99 {win.get('p99_ms', 0):.2f} ms max "
            f"{win.get('max_ms', 0):.2f} ms missed {win['missed']}"
            + (f" | {flag}" if (flag := master.safety_flag()) else ""))
