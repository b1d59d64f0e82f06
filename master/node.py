"""The master node: operator, virtual model, corrections, force reflection.

Imperative shell around :class:`master.core.MasterController` and an operator
(the scripted :class:`master.operator.SimulatedOperator` by default). The
local loop runs at 1 kHz on the monotonic clock and never waits on the
network: Zenoh callbacks put arriving ``state``/``params`` bytes into an inbox
that the loop drains at the start of a period (arrival times stamped in the
callback), then the operator feels the force of the virtual model (eq. 11)
computed in the same period, and a ``cmd`` goes out every 1/cmd-rate s.

Link status (round trip from the echoed command sequence number, loss from
gaps in the state sequence, age of the newest state, the slave's watchdog)
is printed in the periodic status lines and kept in the stats.

``--record DIR`` writes ``DIR/master.mcap`` (every message sent and received,
one channel per key), and at exit ``DIR/master_log.npz`` with the 1 kHz
series of ``common.simulation.MASTER_COLUMNS`` plus ``sent_t`` (the send time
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

import errno
import math
import sys
from pathlib import Path

from common import rt, wire
from common import scenario as scenario_mod
from common.shell import realtime
from common.zenoh_util import Inbox, LivelinessWatch, add_zenoh_arguments, config_from_args, describe, publisher

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def add_arguments(p) -> None:
    rt.add_common_node_arguments(p, role="master")
    realtime.add_arguments(p)
    add_zenoh_arguments(p, defaults=f" (default: connect to {DEFAULT_CONNECT})")
    p.add_argument("--scenario", default="paper",
                   help="scenario for the a-priori beliefs and the operator's script (%s, or a TOML file)"
                        % ", ".join(scenario_mod.available()))
    p.add_argument("--correction", choices=["none", "geometric", "full", "direct"],
                   help="what the master corrects (default: the scenario's, full)")
    p.add_argument("--seed", type=int, help="seed of the simulated operator (default: the scenario's)")
    p.add_argument("--cmd-rate", type=float, metavar="HZ",
                   help="commands per second (default: the scenario's link.cmd_rate_hz, 100; at most 1000)")
    p.add_argument("--model", metavar="TERMS",
                   help="ask the slave to estimate these environment terms, comma-separated "
                        "(e.g. mass,damping,stiffness,coulomb); re-published every second")
    p.add_argument("--no-vision", action="store_true",
                   help="ignore camera frames (by default frames on teleop/<robot>/frame are localised and overlaid "
                        "off the loop, see --vision-worker)")
    p.add_argument("--vision-worker", choices=["process", "thread"], default="process",
                   help="where frames are processed: a child process (default: its own interpreter lock, so the "
                        "1 kHz loop never waits for it) or a thread of the master")
    p.add_argument("--wait-for-vision", type=float, metavar="S",
                   help="hold the simulated operator until the camera has set up the environment's position "
                        "(the paper's first step) or S seconds have passed")
    p.add_argument("--console", type=int, metavar="PORT",
                   help="serve the operator console on http://127.0.0.1:PORT/ (0: any free port)")
    p.add_argument("--console-bind", metavar="ADDR", default="127.0.0.1",
                   help="address the console listens on (default 127.0.0.1, this machine only; the console has "
                        "no authentication: bind elsewhere only on a trusted network)")
    p.add_argument("--diagnose-every", type=float, default=5.0, metavar="S",
                   help="with --console: run the diagnosis every S s (default 5; 0: never)")
    p.add_argument("--diagnose-window", type=float, default=60.0, metavar="S",
                   help="with --console: diagnose the last S s of slave state received (default 60)")
    p.add_argument("--max-round-trip", type=float, metavar="S",
                   help="the longest round trip the master can answer (default: the scenario's "
                        "link.max_round_trip_s, 200 s): the tables of commands sent, of the model's history and of "
                        "the camera's prediction history hold S s each, so memory is S x their rates")


def _overrides(args) -> dict:
    o: dict = {}
    if args.correction is not None:
        o["correction"] = args.correction
    if args.seed is not None:
        o["seed"] = args.seed
    if args.cmd_rate is not None:
        o["link.cmd_rate_hz"] = float(args.cmd_rate)
    if args.max_round_trip is not None:
        o["link.max_round_trip_s"] = float(args.max_round_trip)
    return o


def run(args) -> int:
    import zenoh

    from common.simulation import MASTER_COLUMNS, _stiffness_of, build

    loaded = scenario_mod.load_for_node("master", args.robot, args.scenario, _overrides(args))
    if loaded is None:
        return 2
    robot, sc = loaded
    _hw, _slave, master, operator = build(sc)
    model_msg = None
    if args.model:
        try:
            model_msg = master.change_model([s.strip() for s in args.model.split(",") if s.strip()])
        except ValueError as e:
            print(f"teleop master: error: --model: {e}", file=sys.stderr)
            return 2
    if args.console is not None and not 0 <= args.console <= 65535:
        print(f"teleop master: error: --console must be a port 0..65535, got {args.console}", file=sys.stderr)
        return 2
    stop = rt.StopFlag().install()
    # the simulated operator and the virtual model advance one fixed period per tick: catch up late periods
    loop = rt.PeriodicLoop(sc.dt_s, spin_s=max(0.0, args.spin_us) * 1e-6, catch_up=True)
    clock = loop.now
    conf = config_from_args(args, default_connect=[DEFAULT_CONNECT])
    rec = rt.open_recorder(args, "master", metadata={"robot": robot, "scenario": sc.name, "correction": sc.correction})
    series = rt.series_log(args, "master", MASTER_COLUMNS + ("rtt_s",), 1.0 / sc.dt_s)
    sent_t = rt.series_log(args, "master", ("t",), sc.link.cmd_rate_hz, suffix="sent")
    rejects = wire.RejectCounter()
    counts = {"cmd_sent": 0, "state_rx": 0, "params_rx": 0, "model_sent": 0, "slave_restarts": 0}
    k_cmd, k_model, k_state, k_params = (wire.key(robot, c) for c in ("cmd", "model", "state", "params"))
    inbox = Inbox(clock=clock)
    vm = master.vm
    link = master.link
    t = 0.0
    vw = console = diag = None
    if not args.no_vision:
        from .vision_worker import VisionWorker

        vw = VisionWorker(vm, mode=args.vision_worker, recorder=rec, topic=f"teleop/{robot}/overlay",
                          record_every=sc.camera.record_every, quality=sc.camera.quality,
                          want_jpeg=args.console is not None, clock=clock, horizon_s=sc.link.max_round_trip_s,
                          log=lambda line: rt.log(f"master {robot}: {line}"))
    vision_hold = vw is not None and args.wait_for_vision is not None and args.wait_for_vision > 0
    scripted_start_s = operator.p.start_s
    if vision_hold:
        operator.p.start_s = max(scripted_start_s, args.wait_for_vision)
    if args.console is not None:
        from common import terms as terms_mod

        from .console import Console, DrivenOperator

        operator = DrivenOperator(operator)
        info = {"robot": robot, "scenario": sc.name, "correction": sc.correction, "dt_s": sc.dt_s,
                "terms_available": terms_mod.available_terms(),
                "diagnosis": {"every_s": args.diagnose_every, "window_s": args.diagnose_window}}
        for port in (args.console, 0):  # the console is an aid: a port already taken costs its number, not the run
            try:
                console = Console(port, bind=args.console_bind, master=master, operator=operator, loop=loop,
                                  vision=vw, log=rt.log, diag_window_s=args.diagnose_window,
                                  loop_summary=loop.summary, info=info)
                break
            except OSError as e:
                if port != 0 and e.errno == errno.EADDRINUSE:
                    rt.log(f"master {robot}: console: port {port} is taken; serving on a free port instead")
                    continue
                print(f"teleop master: error: --console {args.console_bind}:{port}: {e}", file=sys.stderr)
                if rec is not None:
                    rec.close()
                return 2
        if vw is not None:
            vw.on_result = console.on_frame
    with zenoh.open(conf) as session:
        token = session.liveliness().declare_token(wire.alive_key(robot, "master"))
        subs = [session.declare_subscriber(k_state, inbox.callback),
                session.declare_subscriber(k_params, inbox.callback)]
        if vw is not None:
            subs.append(session.declare_subscriber(wire.key(robot, "frame"), vw.callback))
            vw.start()
        slaves = LivelinessWatch(session, wire.alive_key(robot, "slave"), clock=clock)
        if console is not None:
            console.liveliness = slaves
            console.start()
            rt.log(f"master {robot}: console on {console.url}")
            if args.diagnose_every > 0:
                from .live_diagnosis import LiveDiagnosis

                diag = LiveDiagnosis(console.diagnosis_data, console.on_diagnosis, every_s=args.diagnose_every,
                                     log=lambda line: rt.log(f"master {robot}: {line}")).start()
        pub_cmd = publisher(session, k_cmd, channel="cmd")
        pub_model = publisher(session, k_model, channel="model")
        rt.log(f"master {robot}: running, scenario {sc.name}, correction {sc.correction}, commands "
               f"{sc.link.cmd_rate_hz:g} Hz, zenoh {describe(conf)}")
        rt.prepare_process()
        rt_report = realtime.start(args, loop, f"master {robot}", sc.realtime, rt.log)
        f_felt = 0.0
        model_seq = 0
        next_model_t = 0.0
        next_status_t = args.status_every if args.status_every > 0 else math.inf
        warned_round_trip = False
        slave_seen_gone = False
        encode = wire.encode
        try:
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
                # ---- one local period: operator, virtual model, reflection ----
                x_m, xd_m = operator.step(t, f_felt)
                f_felt, cmd = master.step(t, x_m, xd_m)
                if vw is not None:  # vision: snapshots out, environment positions from the image back in
                    vw.record(t + sc.dt_s, vm, master.slave_in_contact)
                    for x_img in vw.positions():
                        if vm.on_vision_position(x_img):
                            vw.positions_applied += 1
                            if vw.positions_applied == 1:
                                rt.log(f"master {robot}: t={t:.2f} s: environment at {x_img * 1e3:.2f} mm from the "
                                       f"camera (a priori {sc.apriori.rest_position_m * 1e3:.2f} mm)")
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
                    series.add(t, x_m, xd_m, vm.x_v, vm.virtual_force_N, f_felt, 1.0 if vm.in_contact else 0.0,
                               float(master.seq), operator.target_N, vm.geo.offset_m, vm.env_rest_m,
                               _stiffness_of(vm), math.nan if link.rtt_s is None else link.rtt_s)
                if link.unanswerable and not warned_round_trip:
                    warned_round_trip = True
                    rt.log(f"master {robot}: t={t:.2f} s: the round trip is longer than --max-round-trip "
                           f"{sc.link.max_round_trip_s:g} s: states answer commands no longer in the table, so the "
                           f"model is not corrected from them (counted as unanswerable; raise --max-round-trip)")
                if t >= next_status_t:
                    next_status_t += args.status_every
                    rt.log(_status(robot, t, master, x_m, rejects, loop.window_summary()))
                if args.duration is not None and t >= args.duration:
                    break
        finally:
            if diag is not None:
                diag.close()
            if console is not None:
                console.close()
            if vw is not None:
                vw.close()
            for line in rejects.flush():
                rt.log(f"master {robot}: {line}")
            slaves.undeclare()
            for s in subs:
                s.undeclare()
            token.undeclare()
    counts["model_sent"] = model_seq
    vision_summary = vw.summary() if vw is not None else None
    summary = {
        "node": "master", "robot": robot, "scenario": sc.name, "correction": sc.correction, "seed": sc.seed,
        "t_end_s": t, "stopped_by": "signal %s" % stop.signal if stop.signal else "duration",
        "loop": loop.summary(), "realtime": realtime.finish(rt_report, loop), "cpu_s": rt.cpu_seconds(), "counts": counts,
        "rejected": {"total": rejects.total, "by_fault": rejects.by_fault()}, "inbox_dropped": inbox.dropped,
        "link": {"rtt_s": link.rtt_s, "states": link.states, "states_lost": link.states_lost, "params": link.params,
                 "slave_watchdog": link.slave_watchdog, "state_age_s": link.state_age_s,
                 "unanswerable": link.unanswerable, "max_round_trip_s": sc.link.max_round_trip_s},
        "params_used": vm.params_updates, "params_rejected": master.params_rejected,
        "contact_updates": vm.contact_updates, "slave_link": master.slave_link_summary(),
        "recording": None if rec is None else {"failed": rec.failed, "dropped": rec.dropped,
                                               "messages": rec.message_count, "series_failed": series.failed,
                                               "series_dropped_rows": series.dropped},
        "vision": vision_summary,
        "console": None if console is None else {
            "url": console.url, "requests": console.requests_served, "model_requests": console.model_requests,
            "drive_requests": console.drive_requests, "page_takeovers": operator.takeovers,
            "diagnoses": None if diag is None else diag.runs},
    }
    if rec is not None:
        rec.close()
        import json

        d = Path(args.record)
        # a full disk costs these files (one line each), never the exit status; the series are written from
        # their spill folders one column at a time
        sent = sent_t.arrays()["t"]  # 100 Hz: small
        sent_t.close()
        rt.save_or_log("master", d / "master_log.npz", lambda path: series.save_npz(
            path, sent_t=sent, dt_s=sc.dt_s, delay_s=sc.link.delay_s, correction=sc.correction,
            scenario=json.dumps(sc.name)))
        rt.save_or_log("master", d / "master_stats.json", lambda path: rt.write_json(path, summary))
        if vw is not None:  # per-frame overlay errors, for the demo's overlay_error_px (fusion.summarise)
            frames = {"frames": [r.as_json() for r in vw.records], "vision": vision_summary}
            rt.save_or_log("master", d / "master_frames.json", lambda path: rt.write_json(path, frames))
    if args.stats:
        rt.save_or_log("master", Path(args.stats), lambda path: rt.write_json(path, summary))
    ls = summary["loop"]
    rtt = link.rtt_s
    rt.log(f"master {robot}: stopped at t={t:.1f} s ({summary['stopped_by']}); loop p50 {ls['p50_ms']} ms p99 "
           f"{ls['p99_ms']} ms max {ls['max_ms']} ms, missed {ls['missed']}; states {link.states} "
           f"(lost {link.states_lost}), rtt {'-' if rtt is None else f'{rtt:.4f} s'}")
    return 0


def _console_model_change(robot, t, master, console, model_msg, next_model_t, req):
    """A model change the console asked for, applied on the loop thread: (model message, when to publish it)."""
    from .console import next_terms

    if model_msg is not None:
        current = list(model_msg["terms"])
    elif master.slave_params is not None:
        current = list(master.slave_params["terms"])
    else:
        current = list(master.vm.env_model.specs)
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
