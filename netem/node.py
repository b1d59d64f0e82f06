"""The link emulator: forwards a robot's keys between two Zenoh networks, shaped.

``teleop netem`` opens two Zenoh sessions, one on the *master side* network
(``--master-connect/--master-listen``) and one on the *slave side*
(``--slave-connect/--slave-listen``). The two networks are never joined: both
sessions have multicast scouting off and meet their peers only through the
explicit endpoints, so the master and the slave can reach each other only
through this process (``tests/nodes/test_nodes.py`` checks that with netem stopped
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

import contextlib
import dataclasses
import math
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import zenoh

from common import wire
from common.shell import realtime
from common.shell import runtime as rt
from common.shell.recording import Recorder
from common.shell.zenoh_session import Inbox, LivelinessWatch, describe, publisher
from netem.config import tc_command
from netem.faults import LinkFaults
from netem.shaper import CHANNELS, ChannelShaper, Link, ShapeConfig


MAX_HELD_MIB = 32.0  # byte budget per channel: 60 s of 1 kHz state (~300 B) or of 10 Hz frames (~40 kB) fits
DIRECTION_OF = {"cmd": "m2s", "model": "m2s", "state": "s2m", "params": "s2m", "frame": "s2m"}


def tc_lines(iface: str, cfg) -> list[str]:
    """tc netem commands per direction (tc shapes a whole interface, egress)."""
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


@dataclass
class NetemOptions:
    """How ``serve`` runs (built by ``common.app.node_cmds`` from the flags)."""

    robot: str = "r1"                 # robot id whose keys are forwarded, or "*"
    seed: int = 0
    duration_s: float | None = None   # None: until SIGINT/SIGTERM
    status_every_s: float = 1.0       # 0: no status lines
    spin_s: float = 0.0002            # busy-wait before a due time
    control_path: str | None = None   # run-time faults: a file, a FIFO or "-" (stdin)
    record_dir: Path | None = None    # DIR/netem.mcap and DIR/netem_stats.json
    stats_path: Path | None = None
    max_held_bytes: int = int(MAX_HELD_MIB * 2**20)  # byte budget of the arrivals not yet offered (and of each
    #                                                  delay line, given to ``Link``): issue 13, item 9
    realtime: realtime.RealtimePolicy = dataclasses.field(default_factory=realtime.RealtimePolicy)  # --realtime


def serve(link: Link, conf_m: zenoh.Config, conf_s: zenoh.Config, opts: NetemOptions) -> int:
    """Forward ``opts.robot``'s keys between the master-side and the slave-side session, shaped by ``link``."""
    robot = opts.robot
    cfg = link.config
    shapers = {(d, c): s for d, c, s in link}
    token_delay = {"m2s": cfg.resolve("m2s", "cmd").delay_s, "s2m": cfg.resolve("s2m", "state").delay_s}
    token_lines = {d: ChannelShaper(ShapeConfig(delay_s=token_delay[d]), seed=0) for d in ("m2s", "s2m")}
    stop = rt.StopFlag().install()
    t0 = time.monotonic()

    def clock() -> float:
        return time.monotonic() - t0

    wake = threading.Event()
    budget = opts.max_held_bytes
    inbox = Inbox(maxlen=1_000_000, clock=clock, event=wake, max_bytes=budget)
    rec = None
    if opts.record_dir is not None:
        Path(opts.record_dir).mkdir(parents=True, exist_ok=True)
        rec = Recorder(Path(opts.record_dir) / "netem.mcap", node="netem", clock="monotonic",
                       metadata={"robot": robot, "seed": str(opts.seed)})
    spin = opts.spin_s
    late = rt.LatenessStats()  # publish time minus due time, per forwarded message
    counts = {"received": 0, "forwarded": 0, "unknown_key": 0, "tokens_mirrored": 0}
    faults = LinkFaults()  # run-time faults (--control)
    ctl_q = _start_control(opts.control_path, wake) if opts.control_path else None
    with contextlib.ExitStack() as stack:
        if rec is not None:
            stack.enter_context(rec)  # closed last, whatever happens
        sm = stack.enter_context(zenoh.open(conf_m))
        ss = stack.enter_context(zenoh.open(conf_s))
        other = {"m2s": ss, "s2m": sm}
        pubs: dict[str, object] = {}
        subs = [sm.declare_subscriber(f"teleop/{robot}/{c}", inbox.callback) for c in ("cmd", "model")]
        subs += [ss.declare_subscriber(f"teleop/{robot}/{c}", inbox.callback) for c in ("state", "params", "frame")]
        for sub in subs:
            stack.callback(sub.undeclare)
        watches = {"m2s": stack.enter_context(LivelinessWatch(sm, f"teleop/{robot}/alive/master", clock=clock)),
                   "s2m": stack.enter_context(LivelinessWatch(ss, f"teleop/{robot}/alive/slave", clock=clock))}
        mirrored: dict[tuple[str, str], object] = {}  # robot may be "*": keys by pattern, not wire.key
        stack.callback(lambda: [tok.undeclare() for tok in mirrored.values()])
        rt.log(f"netem {robot}: running; master side {describe(conf_m)}; slave side {describe(conf_s)}")
        for d in ("m2s", "s2m"):
            for c in (("cmd", "model") if d == "m2s" else ("state", "params", "frame")):
                rt.log(f"netem {robot}: {d}.{c}: {_describe_shape(cfg.resolve(d, c))}")
        rt.prepare_process()
        rt_report = realtime.start(opts.realtime, None, f"netem {robot}", rt.log)
        pace = realtime.GcPacer(0.0005) if rt_report.gc == "paced" else None  # collect in waits of 0.5 ms or more
        next_status = opts.status_every_s if opts.status_every_s > 0 else math.inf
        last_counts = {k: 0 for k in shapers}
        last_status_t = 0.0
        now = 0.0
        while not stop:
            wake.clear()
            now = clock()
            # ---- run-time faults (--control) ----
            while ctl_q:
                line = ctl_q.popleft()
                change = faults.apply(now, line)
                if change is None:
                    rt.log(f"netem {robot}: control: cannot read {line!r} (expected cut|hold|pass [m2s|s2m])")
                    continue
                what, dirs = change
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
                    if faults.held(d):
                        continue  # store and forward: the backlog waits for 'pass'
                    if faults.cut(d):
                        faults.dropped(d, len(sh.pop_due(now)))
                        continue
                    for due, (key, payload) in sh.pop_due_timed(now):
                        pub = pubs.get(key)
                        if pub is None:
                            pub = pubs[key] = publisher(other[d], key, channel=chan, block=True)  # no loss but the configured
                        pub.put(payload)
                        if faults.counts_lateness(d, due):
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
                next_status += opts.status_every_s
                span = now - last_status_t
                last_status_t = now
                rt.log(_status(robot, now, shapers, last_counts, span, mirrored, faults.mode))
                if rec is not None:
                    rec.write("netem/stats", now, {f"{d}.{c}": s.stats.as_dict() for (d, c), s in shapers.items()})
            if opts.duration_s is not None and now >= opts.duration_s:
                break
            # ---- wait for the next due time or the next arrival ----
            due = None
            for (d, _c), sh in shapers.items():
                td = sh.next_due_time() if not faults.held(d) else None  # a held line has nothing due
                if td is not None and (due is None or td < due):
                    due = td
            for line in token_lines.values():
                td = line.next_due_time()
                if td is not None and (due is None or td < due):
                    due = td
            horizon = min(next_status, opts.duration_s if opts.duration_s is not None else math.inf)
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
    stats = {f"{d}.{c}": s.stats.as_dict() for (d, c), s in shapers.items()}
    summary = {"node": "netem", "robot": robot, "t_end_s": now, "stopped_by": "signal %s" % stop.signal if stop.signal
               else "duration", "config": {f"{d}.{c}": _shape_dict(cfg.resolve(d, c)) for d, c in shapers},
               "shapers": stats, "counts": counts, "inbox_dropped": inbox.dropped,
               "inbox_over_budget": inbox.over_budget, "max_held_bytes": budget,
               "forward_lateness": late.summary(0.0), "realtime": realtime.finish(rt_report, pace),
               "cpu_s": rt.cpu_seconds(),
               "control": faults.summary(),
               "recording": None if rec is None else {"failed": rec.failed, "dropped": rec.dropped,
                                                      "messages": rec.message_count}}
    if rec is not None:
        rec.close()
        rt.save_or_log("netem", Path(opts.record_dir) / "netem_stats.json", lambda path: rt.write_json(path, summary))
    if opts.stats_path is not None:
        rt.save_or_log("netem", Path(opts.stats_path), lambda path: rt.write_json(path, summary))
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
