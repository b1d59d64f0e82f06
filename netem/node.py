"""The link emulator: forwards a robot's keys between two Zenoh networks, shaped.

``teleop netem`` opens two Zenoh sessions, one on the *master side* network
(``--master-connect/--master-listen``) and one on the *slave side*
(``--slave-connect/--slave-listen``). The two networks are never joined: both
sessions have multicast scouting off and meet their peers only through the
explicit endpoints, so the master and the slave can reach each other only
through this process (``tests/test_nodes.py`` checks that with netem stopped
the master side receives nothing from the slave).

Forwarding: subscriber callbacks (Zenoh threads) stamp each sample with its
arrival time and push ``(t_rx, key, bytes)`` into an inbox and wake the loop.
The loop offers each message to the :class:`netem.shaper.Link` shaper of its
direction and channel (m2s: cmd, model; s2m: state, params, frame) at t_rx,
publishes whatever ``pop_due`` returns on the other session, and sleeps until
the next due time or the next arrival, spinning the last ``--spin-us`` before
a due time so that a 30 s delay is delivered as precisely as a zero delay.

Liveliness: the master's token ``teleop/<robot>/alive/master`` seen on the
master side is re-declared by netem on the slave side, and the slave's on the
master side, each after the base delay of its direction (``delay_s`` of cmd
for m2s, of state for s2m) without loss or jitter: a token appears on the far
side when the first message could have arrived and disappears after the last
one did, as over a real link with that delay.

Faults at run time (``--control FILE``, ``-`` for stdin; a FIFO is reopened
after each writer): one command per line, ``cut``, ``hold`` or ``pass``, with
an optional direction (``m2s``, ``s2m``; both when omitted). ``cut``: the link
is down at its far end; every message that falls due is dropped (counted in
``control.cut_dropped``), messages still in flight keep going. ``hold``: the
link stores and forwards; nothing is delivered, what falls due waits in the
delay line (bounded by its queue limit), and ``pass`` releases the backlog at
once, oldest first (the queue a real link may release after an outage).
``pass``: normal shaping again. Liveliness tokens are not affected (a cut
shorter than a Zenoh lease).

Configuration: ``--config FILE`` (TOML, see ``netem.config``) then the flags
(``--delay``, ``--jitter``, ``--loss`` ... for every channel, ``--set
DIR.CHANNEL.FIELD=VALUE`` for one). ``--tc IFACE`` prints the equivalent Linux
``tc qdisc ... netem`` lines and exits.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path

from common import rt, wire
from common.shell import realtime
from common.zenoh_util import Inbox, LivelinessWatch, add_zenoh_arguments, describe, make_config, publisher

DEFAULT_MASTER_LISTEN = "tcp/127.0.0.1:7448"
DEFAULT_SLAVE_CONNECT = "tcp/127.0.0.1:7447"

DIRECTION_OF = {"cmd": "m2s", "model": "m2s", "state": "s2m", "params": "s2m", "frame": "s2m"}


def add_arguments(p) -> None:
    p.add_argument("--robot", default="r1", help="robot id whose keys are forwarded (default r1; '*' for every robot)")
    add_zenoh_arguments(p, prefix="master-", what="master",
                        defaults=f" (default: listen on {DEFAULT_MASTER_LISTEN})")
    add_zenoh_arguments(p, prefix="slave-", what="slave", defaults=f" (default: connect to {DEFAULT_SLAVE_CONNECT})")
    p.add_argument("--mode", choices=["peer", "client"], default=None, help="Zenoh mode of both sessions (default peer)")
    p.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 file for both sessions (flags override it)")
    p.add_argument("--master-zenoh-config", metavar="FILE", help="Zenoh JSON5 file for the master-side session")
    p.add_argument("--slave-zenoh-config", metavar="FILE", help="Zenoh JSON5 file for the slave-side session")
    p.add_argument("--scout", action="store_true", help="enable multicast scouting on both sessions (not "
                   "recommended: the two sides could then find each other directly and bypass netem)")
    p.add_argument("--config", metavar="FILE", help="link configuration, TOML ([default], [m2s], [s2m.frame], ...)")
    p.add_argument("--delay", type=float, metavar="S", help="one-way delay of every channel, s (constant; 60 s and more "
                   "are fine)")
    p.add_argument("--jitter", choices=["none", "uniform", "normal", "pareto"], help="jitter distribution")
    p.add_argument("--jitter-s", type=float, metavar="S", help="jitter scale, s (uniform: +-S; normal, pareto: std)")
    p.add_argument("--loss", type=float, metavar="P", help="loss probability of every channel")
    p.add_argument("--duplicate", type=float, metavar="P", help="duplication probability")
    p.add_argument("--reorder", type=float, metavar="P", help="probability a message skips the delay (overtakes)")
    p.add_argument("--rate-bps", type=float, metavar="BITS", help="rate cap per channel, bit/s (0: none)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any shaper field at any scope, e.g. s2m.frame.rate_bps=8e6, m2s.cmd.loss=0.01 (repeatable)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random effects (default 0)")
    p.add_argument("--tc", metavar="IFACE", help="print the equivalent Linux tc netem commands for IFACE and exit")
    p.add_argument("--record", metavar="DIR", help="record every forwarded message to DIR/netem.mcap "
                   "(delivery time, one channel per key) and write DIR/netem_stats.json at exit")
    p.add_argument("--duration", type=float, metavar="S", help="run S seconds, then stop cleanly")
    p.add_argument("--stats", metavar="FILE", help="write a JSON summary (shaper counters, forwarding lateness) at exit")
    p.add_argument("--status-every", type=float, default=1.0, metavar="S", help="status line every S s (0: none)")
    p.add_argument("--control", metavar="FILE",
                   help="read link faults at run time from FILE ('-': stdin; a FIFO is reopened after each writer): "
                        "lines 'cut', 'hold' or 'pass', optionally followed by m2s or s2m (default both)")
    realtime.add_arguments(p)
    p.add_argument("--spin-us", type=float, default=200.0, metavar="US",
                   help="busy-wait the last US microseconds before a due time (default 200)")


def _overrides(args) -> dict:
    from netem.config import parse_flags

    o: dict = {}
    for flag, name in (("delay", "delay_s"), ("jitter", "jitter"), ("jitter_s", "jitter_s"), ("loss", "loss"),
                       ("duplicate", "duplicate"), ("reorder", "reorder"), ("rate_bps", "rate_bps")):
        v = getattr(args, flag)
        if v is not None:
            o[name] = v
    o.update(parse_flags(args.set))
    return o


def tc_lines(iface: str, cfg) -> list[str]:
    """tc netem commands per direction (tc shapes a whole interface, egress)."""
    from netem.config import tc_command
    from netem.shaper import CHANNELS

    out = []
    for d, what in (("m2s", "master -> slave: on the master host's (or netem host's) egress toward the slave"),
                    ("s2m", "slave -> master: on the slave host's egress toward the master")):
        chans = CHANNELS[d]
        cfgs = [cfg.resolve(d, c) for c in chans]
        out.append(f"# {d}, {what}")
        if any(c != cfgs[0] for c in cfgs[1:]):
            out.append(f"# note: channels {', '.join(chans)} differ; tc shapes the interface, this uses {chans[0]}'s "
                       "settings (per-channel shaping needs tc filters, not generated)")
        out.append(tc_command(iface, cfgs[0]))
    return out


def run(args) -> int:
    import zenoh

    from netem.config import ConfigError, load_link_config
    from netem.shaper import ChannelShaper, Link, ShapeConfig

    robot = args.robot
    if robot != "*" and not wire.is_valid_robot_id(robot):
        print(f"teleop netem: error: robot id {robot!r} must be 1..64 characters of [A-Za-z0-9_-], or '*'",
              file=sys.stderr)
        return 2
    try:
        cfg = load_link_config(args.config, _overrides(args))
    except ConfigError as e:
        print(f"teleop netem: error: {e}", file=sys.stderr)
        return 2
    if args.tc:
        try:
            print("\n".join(tc_lines(args.tc, cfg)))
        except ConfigError as e:
            print(f"teleop netem: error: {e}", file=sys.stderr)
            return 2
        return 0
    link = Link(cfg, seed=args.seed)
    shapers = {(d, c): s for d, c, s in link}
    token_delay = {"m2s": cfg.resolve("m2s", "cmd").delay_s, "s2m": cfg.resolve("s2m", "state").delay_s}
    token_lines = {d: ChannelShaper(ShapeConfig(delay_s=token_delay[d]), seed=0) for d in ("m2s", "s2m")}

    def side_conf(prefix, default_connect, default_listen, side_file):
        d = prefix.replace("-", "_")
        connect = getattr(args, f"{d}connect") or []
        listen = getattr(args, f"{d}listen") or []
        zfile = side_file or args.zenoh_config
        if not connect and not listen and not zfile:
            connect, listen = list(default_connect), list(default_listen)
        return make_config(connect, listen, mode=args.mode, zenoh_config=zfile, scout=args.scout)

    conf_m = side_conf("master-", [], [DEFAULT_MASTER_LISTEN], args.master_zenoh_config)
    conf_s = side_conf("slave-", [DEFAULT_SLAVE_CONNECT], [], args.slave_zenoh_config)
    stop = rt.StopFlag().install()
    t0 = time.monotonic()

    def clock() -> float:
        return time.monotonic() - t0

    wake = threading.Event()
    inbox = Inbox(maxlen=1_000_000, clock=clock, event=wake)
    rec = None
    if args.record:
        from common.recording import Recorder

        Path(args.record).mkdir(parents=True, exist_ok=True)
        rec = Recorder(Path(args.record) / "netem.mcap", node="netem", clock="monotonic",
                       metadata={"robot": robot, "seed": str(args.seed)})
    spin = max(0.0, args.spin_us) * 1e-6
    late = rt.LatenessStats()  # publish time minus due time, per forwarded message
    counts = {"received": 0, "forwarded": 0, "unknown_key": 0, "tokens_mirrored": 0}
    mode = {"m2s": "pass", "s2m": "pass"}  # run-time faults (--control)
    control = {"cut_dropped": {"m2s": 0, "s2m": 0}, "events": []}
    ctl_q = _start_control(args.control, wake) if args.control else None
    released_at = {"m2s": -math.inf, "s2m": -math.inf}
    with zenoh.open(conf_m) as sm, zenoh.open(conf_s) as ss:
        other = {"m2s": ss, "s2m": sm}
        pubs: dict[str, object] = {}
        subs = [sm.declare_subscriber(f"teleop/{robot}/{c}", inbox.callback) for c in ("cmd", "model")]
        subs += [ss.declare_subscriber(f"teleop/{robot}/{c}", inbox.callback) for c in ("state", "params", "frame")]
        watches = {"m2s": LivelinessWatch(sm, f"teleop/{robot}/alive/master", clock=clock),
                   "s2m": LivelinessWatch(ss, f"teleop/{robot}/alive/slave", clock=clock)}
        mirrored: dict[tuple[str, str], object] = {}
        rt.log(f"netem {robot}: running; master side {describe(conf_m)}; slave side {describe(conf_s)}")
        for d in ("m2s", "s2m"):
            for c in (("cmd", "model") if d == "m2s" else ("state", "params", "frame")):
                rt.log(f"netem {robot}: {d}.{c}: {_describe_shape(cfg.resolve(d, c))}")
        rt.prepare_process()
        rt_report = realtime.start(args, None, f"netem {robot}", log=rt.log)
        pace = realtime.GcPacer(0.0005) if rt_report.gc == "paced" else None  # collect in waits of 0.5 ms or more
        next_status = args.status_every if args.status_every > 0 else math.inf
        last_counts = {k: 0 for k in shapers}
        last_status_t = 0.0
        now = 0.0
        try:
            while not stop:
                wake.clear()
                now = clock()
                # ---- run-time faults (--control) ----
                while ctl_q:
                    line = ctl_q.popleft()
                    change = _parse_control(line)
                    if change is None:
                        rt.log(f"netem {robot}: control: cannot read {line!r} (expected cut|hold|pass [m2s|s2m])")
                        continue
                    what, dirs = change
                    for d in dirs:
                        if mode[d] == "hold" and what != "hold":
                            released_at[d] = now  # the backlog goes out now: its lateness is the fault's, not ours
                        mode[d] = what
                    control["events"].append({"t_s": round(now, 6), "mode": what, "directions": list(dirs)})
                    if len(control["events"]) > 1000:
                        del control["events"][:500]
                    rt.log(f"netem {robot}: control: {'+'.join(dirs)} {what} at t={now:.3f} s")
                # ---- arrivals: offer to the shaper of their direction and channel ----
                for t_rx, key, payload in inbox.drain():
                    counts["received"] += 1
                    chan = key.rsplit("/", 1)[-1]
                    d = DIRECTION_OF.get(chan)
                    if d is None:
                        counts["unknown_key"] += 1
                        continue
                    shapers[(d, chan)].offer(t_rx, (key, payload), len(payload))
                for d, w in watches.items():
                    for t_ev, key, up in w.drain():
                        token_lines[d].offer(t_ev, (key, up))
                # ---- deliveries due ----
                now = clock()
                for (d, chan), sh in shapers.items():
                    nd = sh.next_due_time()
                    if nd is not None and nd <= now + 1e-6:
                        if mode[d] == "hold":
                            continue  # store and forward: the backlog waits for 'pass'
                        if mode[d] == "cut":
                            control["cut_dropped"][d] += len(sh.pop_due(now))
                            continue
                        for due, (key, payload) in sh.pop_due_timed(now):
                            pub = pubs.get(key)
                            if pub is None:
                                pub = pubs[key] = publisher(other[d], key, channel=chan, block=True)  # no loss but the configured
                            pub.put(payload)
                            if due >= released_at[d]:
                                late.add(max(0.0, clock() - due))
                            counts["forwarded"] += 1
                            if rec is not None:
                                _record(rec, key, chan, now, payload)
                for d, line in token_lines.items():
                    for key, up in line.pop_due(now):
                        sess = other[d]
                        if up and (d, key) not in mirrored:
                            mirrored[(d, key)] = sess.liveliness().declare_token(key)
                            counts["tokens_mirrored"] += 1
                        elif not up and (d, key) in mirrored:
                            mirrored.pop((d, key)).undeclare()
                if now >= next_status:
                    next_status += args.status_every
                    span = now - last_status_t
                    last_status_t = now
                    rt.log(_status(robot, now, shapers, last_counts, span, mirrored, mode))
                    if rec is not None:
                        rec.write("netem/stats", now, {f"{d}.{c}": s.stats.as_dict() for (d, c), s in shapers.items()})
                if args.duration is not None and now >= args.duration:
                    break
                # ---- wait for the next due time or the next arrival ----
                due = None
                for (d, _c), sh in shapers.items():
                    td = sh.next_due_time() if mode[d] != "hold" else None  # a held line has nothing due
                    if td is not None and (due is None or td < due):
                        due = td
                for line in token_lines.values():
                    td = line.next_due_time()
                    if td is not None and (due is None or td < due):
                        due = td
                horizon = min(next_status, args.duration if args.duration is not None else math.inf)
                target = horizon if due is None else min(due, horizon)
                if inbox.q:
                    continue
                wait_s = target - clock() - spin
                if wait_s > 0 and pace is not None:
                    pace(wait_s)
                    wait_s = target - clock() - spin
                if wait_s > 0:
                    if wake.wait(min(wait_s, 0.5)):
                        continue  # something arrived: offer it first
                    if target - clock() > spin:
                        continue  # the capped wait ended before the target: go round
                if due is not None and due <= target:
                    while clock() < due and not inbox.q:
                        pass
        finally:
            for w in watches.values():
                w.undeclare()
            for s in subs:
                s.undeclare()
            for tok in mirrored.values():
                tok.undeclare()
    stats = {f"{d}.{c}": s.stats.as_dict() for (d, c), s in shapers.items()}
    summary = {"node": "netem", "robot": robot, "t_end_s": now, "stopped_by": "signal %s" % stop.signal if stop.signal
               else "duration", "config": {f"{d}.{c}": _shape_dict(cfg.resolve(d, c)) for d, c in shapers},
               "shapers": stats, "counts": counts, "inbox_dropped": inbox.dropped,
               "forward_lateness": late.summary(0.0), "realtime": realtime.finish(rt_report, pace),
               "cpu_s": rt.cpu_seconds(),
               "control": {"mode": dict(mode), **control},
               "recording": None if rec is None else {"failed": rec.failed, "dropped": rec.dropped,
                                                      "messages": rec.message_count}}
    if rec is not None:
        rec.close()
        rt.save_or_log("netem", Path(args.record) / "netem_stats.json", lambda path: rt.write_json(path, summary))
    if args.stats:
        rt.write_json(Path(args.stats), summary)
    fl = summary["forward_lateness"]
    rt.log(f"netem {robot}: stopped at t={now:.1f} s ({summary['stopped_by']}); forwarded {counts['forwarded']}, "
           f"held at exit {sum(s['held'] for s in stats.values())}; forwarding lateness p50 {fl['p50_ms']} ms "
           f"p99 {fl['p99_ms']} ms max {fl['max_ms']} ms")
    return 0


def _record(rec, key: str, chan: str, t: float, payload: bytes) -> None:
    try:
        msg = wire.decode(payload, chan)
    except wire.WireError as e:
        rec.write(key, t, {"rejected": e.fault, "size": len(payload)})
        return
    if chan == "frame":
        jpeg = msg.pop("jpeg")
        rec.write_image(key, t, jpeg, frame_id="camera", extra=msg)
    else:
        rec.write(key, t, msg)


def _shape_dict(c) -> dict:
    import dataclasses

    return dataclasses.asdict(c)


def _describe_shape(c) -> str:
    parts = [f"delay {c.delay_s:g} s"]
    if c.jitter != "none":
        parts.append(f"jitter {c.jitter} {c.jitter_s * 1e3:g} ms")
    for name in ("loss", "duplicate", "reorder"):
        v = getattr(c, name)
        if v:
            parts.append(f"{name} {100 * v:g} %")
    if c.loss_correlation:
        parts.append(f"loss correlation {c.loss_correlation:g}")
    if c.rate_bps:
        parts.append(f"rate {c.rate_bps:g} bit/s")
    parts.append(f"queue limit {c.effective_queue_limit}")
    return ", ".join(parts)


def _start_control(path: str, wake: threading.Event):
    """A thread reading control lines from ``path`` ('-': stdin) into a deque; wakes the loop per line."""
    from collections import deque

    q: deque = deque()

    def read_lines(f) -> None:
        for line in f:
            line = line.strip()
            if line and not line.startswith("#"):
                q.append(line)
                wake.set()

    def reader() -> None:
        try:
            if path == "-":
                read_lines(sys.stdin)
                return
            while True:  # a FIFO ends at each writer's close: open it again
                with open(path) as f:
                    read_lines(f)
                if not Path(path).is_fifo():
                    return
        except OSError as e:
            rt.log(f"netem: control: {path}: {e.strerror or e}")

    threading.Thread(target=reader, daemon=True, name="netem-control").start()
    return q


def _parse_control(line: str):
    """'cut', 'hold m2s', 'pass s2m' ... -> (mode, directions) or None."""
    parts = line.lower().split()
    aliases = {"restore": "pass", "up": "pass", "down": "cut", "drop": "cut"}
    if not parts or len(parts) > 2:
        return None
    what = aliases.get(parts[0], parts[0])
    if what not in ("cut", "hold", "pass"):
        return None
    if len(parts) == 1 or parts[1] == "both":
        return what, ("m2s", "s2m")
    if parts[1] in ("m2s", "s2m"):
        return what, (parts[1],)
    return None


def _status(robot, now, shapers, last, span, mirrored, mode=None) -> str:
    parts = []
    for (d, c), s in shapers.items():
        st = s.stats
        if st.offered == 0:
            continue
        rate = (st.delivered - last[(d, c)]) / span if span > 0 else 0.0
        last[(d, c)] = st.delivered
        parts.append(f"{d}.{c} in {st.offered} out {st.delivered} ({rate:.0f}/s) held {st.held} lost {st.lost}"
                     + (f" dup {st.duplicated}" if st.duplicated else "") + (f" reord {st.reordered}" if st.reordered
                                                                            else "")
                     + (f" overflow {st.overflow}" if st.overflow else ""))
    toks = ",".join(sorted(k.rsplit("/", 1)[-1] + ("->slave side" if d == "m2s" else "->master side")
                           for d, k in mirrored)) or "none"
    faults = "".join(f" | {d} {m.upper()}" for d, m in (mode or {}).items() if m != "pass")
    return (f"netem {robot} t={now:7.1f}s | " + (" | ".join(parts) or "nothing offered yet") + f" | tokens {toks}"
            + faults)
