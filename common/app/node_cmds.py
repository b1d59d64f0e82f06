"""``teleop slave``, ``teleop master``, ``teleop netem``: flags -> scenario / link config -> built objects ->
``<side>.node.serve(...)``.

The sides' ``serve`` functions take built objects (the cores, a ``zenoh.Config``, an options dataclass) and
never see argparse; this module is where the flags live, where the scenario is read and the hardware
back-end picked by name (``common.app.build``), and where the recording folder is chosen.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

from common import wire
from common.app import build, scenario
from common.app.scenario import ScenarioError
from common.app.zenoh_flags import add_zenoh_arguments, config_from_args
from common.shell import effects, realtime
from common.shell import runtime as rt
from common.shell.recording import Recorder
from common.shell.zenoh_session import make_config
from master import node as master_node
from master.virtual_model import CORRECTIONS
from netem import node as netem_node
from netem.config import ConfigError, load_link_config, parse_flags
from netem.shaper import Link
from slave import node as slave_node

SLAVE_DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
MASTER_DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
NETEM_DEFAULT_MASTER_LISTEN = "tcp/127.0.0.1:7448"
NETEM_DEFAULT_SLAVE_CONNECT = "tcp/127.0.0.1:7447"


# ---------------------------------------------------------------------------------------------------------
# shared by the slave and the master

def add_common_node_arguments(p, *, role: str) -> None:
    """Flags every node (slave, master) shares."""
    p.add_argument("--robot", default="r1", help="robot id, the key prefix teleop/<robot>/... (default r1)")
    p.add_argument("--record", metavar="DIR",
                   help=f"record what the node sends and receives to DIR/{role}.mcap (one channel per key) and "
                        f"write DIR/{role}_log.npz (the 1 kHz series metrics use) and DIR/{role}_stats.json at exit "
                        f"(default: runs/{role}-<robot>-<date>-<time>, under $TELEOP_RUNS_DIR if set)")
    p.add_argument("--no-record", action="store_true", help="leave no recording of this run")
    p.add_argument("--record-chunk-s", type=float, default=60.0, metavar="S",
                   help=f"with --record: keep at most S s of the 1 kHz series in memory; older ones wait in "
                        f"DIR/{role}_log.spill/ until the npz is written at exit (default 60)")
    p.add_argument("--duration", type=float, metavar="S", help="run S seconds, then stop cleanly (default: until "
                   "SIGINT/SIGTERM)")
    p.add_argument("--stats", metavar="FILE", help="write a JSON summary (loop lateness, counters) to FILE at exit")
    p.add_argument("--status-every", type=float, default=1.0, metavar="S",
                   help="status line to stderr every S seconds (0: none; default 1)")
    p.add_argument("--effects-file", metavar="FILE", action="append", default=[], help=effects.HELP)
    p.add_argument("--spin-us", type=float, default=250.0, metavar="US",
                   help="busy-wait the last US microseconds before each deadline (default 250; 0: sleep only)")



def open_recording(args, role: str, metadata: dict | None = None):
    """``(folder, Recorder)`` for the node's recording, or ``(None, None)`` with ``--no-record``.

    Every run leaves a recording unless told not to: without ``--record DIR`` it goes to
    ``runs/<role>-<robot>-<YYYYmmdd-HHMMSS>`` (``$TELEOP_RUNS_DIR`` instead of ``runs``). A default folder that
    cannot be made costs the recording (one line), not the run; a ``--record DIR`` that cannot be made is an
    error (exit 2).
    """
    if getattr(args, "no_record", False):
        return None, None
    explicit = bool(args.record)
    if explicit:
        d = Path(args.record)
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        d = Path(os.environ.get("TELEOP_RUNS_DIR") or "runs") / f"{role}-{args.robot}-{stamp}"
    try:
        d.mkdir(parents=True, exist_ok=True)
        rec = Recorder(d / f"{role}.mcap", node=role, clock="monotonic", metadata=metadata or {})
    except OSError as e:
        reason = e.strerror or str(e)
        if explicit:
            print(f"teleop {role}: error: --record {d}: {reason}", file=sys.stderr)
            raise SystemExit(2)
        rt.log(f"{role}: cannot record to {d}: {reason} (running without a recording; give --record DIR)")
        return None, None
    if not explicit:
        rt.log(f"{role}: recording to {d} (--no-record: none)")
    return d, rec


def _stats_path(args):
    return Path(args.stats) if args.stats else None


# ---------------------------------------------------------------------------------------------------------
# teleop slave

def realtime_arguments(p) -> None:
    """``--realtime``, ``--rt-priority``, ``--cpu`` (every node that runs a loop; common.shell.realtime)."""
    p.add_argument("--realtime", action="store_true", default=None,
                   help="run the loop under SCHED_FIFO with locked memory and a paced garbage collector (needs root "
                        "or CAP_SYS_NICE; refused: one line and a normal run; default: the scenario's "
                        "[realtime] enabled, off)")
    p.add_argument("--rt-priority", type=int, metavar="P", help=f"SCHED_FIFO priority 1..99 of the loop (default "
                   f"{realtime.DEFAULT_PRIORITY}; the node's other threads run at P-1)")
    p.add_argument("--cpu", type=int, metavar="N", help="with --realtime: pin the loop's thread to CPU N")


def realtime_policy(args, section=None) -> realtime.RealtimePolicy:
    return realtime.policy_from(args.realtime, args.rt_priority, args.cpu, section)


def slave_arguments(p) -> None:
    add_common_node_arguments(p, role="slave")
    realtime_arguments(p)
    add_zenoh_arguments(p, defaults=f" (default: listen on {SLAVE_DEFAULT_LISTEN})")
    p.add_argument("--scenario", default="paper",
                   help="scenario for the simulated hardware and environment (%s, or a TOML file)"
                        % ", ".join(scenario.available()))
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
    build.add_hardware_arguments(p)


def _slave_overrides(args) -> dict:
    o: dict = build.hardware_overrides(args)
    if args.hidden:
        o["environment.hidden"] = list(args.hidden)
    if args.seed is not None:
        o["seed"] = args.seed
    if args.state_rate is not None:
        o["link.state_rate_hz"] = float(args.state_rate)
    if args.watchdog is not None:
        o["slave.watchdog_s"] = float(args.watchdog)
    return o



def _load_effects(role: str, args) -> bool:
    try:
        effects.load_effects_files(args.effects_file)
        return True
    except effects.EffectsFileError as e:
        print(f"teleop {role}: error: {e}", file=sys.stderr)
        return False


def slave_run(args) -> int:
    if not _load_effects("slave", args):
        return 2
    loaded = scenario.load_for_node("slave", args.robot, args.scenario, _slave_overrides(args))
    if loaded is None:
        return 2
    robot, sc = loaded
    if sc.link.state_rate_hz > 1000.0:
        print("teleop slave: error: --state-rate must be at most 1000 Hz", file=sys.stderr)
        return 2
    if args.stale_after is not None and not args.stale_after > 0:
        print("teleop slave: error: --stale-after must be > 0", file=sys.stderr)
        return 2
    try:
        backend = build.hardware_from(sc)
    except ScenarioError as e:
        print(f"teleop slave: error: {e}", file=sys.stderr)
        return 2
    if args.frames > 0 and backend.view is None:
        print(f"teleop slave: error: --frames needs a simulated back-end's camera (hardware backend "
              f"{sc.hardware.backend!r} has none)", file=sys.stderr)
        return 2
    slave = build.slave_from(sc)
    if args.stale_after is not None:
        slave.p.stale_after_s = float(args.stale_after)
    conf = config_from_args(args, default_listen=[SLAVE_DEFAULT_LISTEN])
    record_dir, rec = open_recording(args, "slave", metadata={"robot": robot, "scenario": sc.name,
                                                                "seed": str(sc.seed)})
    opts = slave_node.SlaveOptions(
        robot=robot, scenario=sc.name, seed=sc.seed, dt_s=sc.dt_s, state_rate_hz=sc.link.state_rate_hz,
        watchdog_s=sc.slave.watchdog_s, sals_window=sc.sals.window, duration_s=args.duration,
        status_every_s=args.status_every, spin_s=max(0.0, args.spin_us) * 1e-6, catch_up=backend.catch_up,
        frames_hz=args.frames, camera_quality=sc.camera.quality, make_camera=build.camera_factory(sc, args.frames) if args.frames > 0 else None,
        record_dir=record_dir, record_chunk_s=args.record_chunk_s,
        stats_path=_stats_path(args), realtime=realtime_policy(args, sc.realtime))
    return slave_node.serve(backend.hw, slave, conf, opts, rec=rec, view=backend.view)


# ---------------------------------------------------------------------------------------------------------
# teleop master

def master_arguments(p) -> None:
    add_common_node_arguments(p, role="master")
    realtime_arguments(p)
    add_zenoh_arguments(p, defaults=f" (default: connect to {MASTER_DEFAULT_CONNECT})")
    p.add_argument("--scenario", default="paper",
                   help="scenario for the a-priori beliefs and the operator's script (%s, or a TOML file)"
                        % ", ".join(scenario.available()))
    p.add_argument("--correction", choices=CORRECTIONS,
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
                   help="address the console listens on (default 127.0.0.1, this machine only). Beyond loopback "
                        "every request needs the console's token ($TELEOP_CONSOLE_TOKEN, or one made at start; the "
                        "URL printed at start carries it) and a Host named by --console-allow-host")
    p.add_argument("--console-allow-host", action="append", default=[], metavar="NAME[:PORT]",
                   help="a host name (or address) the console is reached by, besides its bind address "
                        "(repeatable; needed with --console-bind 0.0.0.0): any other Host header is refused")
    p.add_argument("--diagnose-every", type=float, default=5.0, metavar="S",
                   help="with --console: run the diagnosis every S s (default 5; 0: never)")
    p.add_argument("--diagnose-window", type=float, default=60.0, metavar="S",
                   help="with --console: diagnose the last S s of slave state received (default 60)")
    p.add_argument("--max-feedback-force", type=float, metavar="N",
                   help="the most force sent to the operator's haptic device, whatever the model or the link says "
                        "(default: the scenario's master.max_feedback_force_N, 12 N: the continuous force of an "
                        "omega.3-class desktop device; set your device's continuous force)")
    p.add_argument("--max-feedback-rate", type=float, metavar="N_PER_S",
                   help="the fastest change of that force (default: the scenario's master.max_feedback_rate_N_s, "
                        "12000 N/s: full scale in one 1 kHz period)")
    p.add_argument("--max-round-trip", type=float, metavar="S",
                   help="the longest round trip the master can answer (default: the scenario's "
                        "link.max_round_trip_s, 200 s): the tables of commands sent, of the model's history and of "
                        "the camera's prediction history hold S s each, so memory is S x their rates")
    build.add_hardware_arguments(p)  # the slave site's back-end: what its camera sends


def _master_overrides(args) -> dict:
    o: dict = build.hardware_overrides(args)  # the slave site's back-end: its camera's frame size and target
    if args.correction is not None:
        o["correction"] = args.correction
    if args.seed is not None:
        o["seed"] = args.seed
    if args.cmd_rate is not None:
        o["link.cmd_rate_hz"] = float(args.cmd_rate)
    if args.max_round_trip is not None:
        o["link.max_round_trip_s"] = float(args.max_round_trip)
    if args.max_feedback_force is not None:
        o["master.max_feedback_force_N"] = float(args.max_feedback_force)
    if args.max_feedback_rate is not None:
        o["master.max_feedback_rate_N_s"] = float(args.max_feedback_rate)
    return o



def master_run(args) -> int:
    if not _load_effects("master", args):
        return 2
    loaded = scenario.load_for_node("master", args.robot, args.scenario, _master_overrides(args))
    if loaded is None:
        return 2
    robot, sc = loaded
    master, operator = build.master_from(sc)
    model_msg = None
    if args.model:
        try:
            model_msg = master.change_model([s.strip() for s in args.model.split(",") if s.strip()])
        except ValueError as e:
            print(f"teleop master: error: --model: {e}", file=sys.stderr)
            return 2
    if model_msg is None:
        model_msg = master.announced_model()  # its own model, announced all the same (master_node.serve)
    if args.console is not None and not 0 <= args.console <= 65535:
        print(f"teleop master: error: --console must be a port 0..65535, got {args.console}", file=sys.stderr)
        return 2
    conf = config_from_args(args, default_connect=[MASTER_DEFAULT_CONNECT])
    record_dir, rec = open_recording(args, "master", metadata={"robot": robot, "scenario": sc.name,
                                                                  "correction": sc.correction})
    frame_shape, target = build.master_view(sc)
    opts = master_node.MasterOptions(
        frame_shape=frame_shape, camera_target=target, robot=robot, scenario=sc.name, correction=sc.correction, seed=sc.seed, dt_s=sc.dt_s,
        cmd_rate_hz=sc.link.cmd_rate_hz, delay_s=sc.link.delay_s, max_round_trip_s=sc.link.max_round_trip_s,
        apriori_rest_m=sc.apriori.rest_position_m, camera_record_every=sc.camera.record_every,
        camera_quality=sc.camera.quality, vision=not args.no_vision, vision_worker=args.vision_worker,
        wait_for_vision_s=args.wait_for_vision, console_port=args.console, console_bind=args.console_bind,
        console_allow_hosts=tuple(args.console_allow_host),
        diagnose_every_s=args.diagnose_every, diagnose_window_s=args.diagnose_window, duration_s=args.duration,
        status_every_s=args.status_every, spin_s=max(0.0, args.spin_us) * 1e-6, record_dir=record_dir,
        record_chunk_s=args.record_chunk_s, stats_path=_stats_path(args), effects_files=tuple(args.effects_file),
        realtime=realtime_policy(args, sc.realtime))
    return master_node.serve(master, operator, conf, opts, rec=rec, model_msg=model_msg)


# ---------------------------------------------------------------------------------------------------------
# teleop netem

def netem_arguments(p) -> None:
    p.add_argument("--robot", default="r1", help="robot id whose keys are forwarded (default r1; '*' for every robot)")
    add_zenoh_arguments(p, prefix="master-", what="master",
                        defaults=f" (default: listen on {NETEM_DEFAULT_MASTER_LISTEN})")
    add_zenoh_arguments(p, prefix="slave-", what="slave",
                        defaults=f" (default: connect to {NETEM_DEFAULT_SLAVE_CONNECT})")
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
    p.add_argument("--max-held-mib", type=float, default=netem_node.MAX_HELD_MIB, metavar="MIB",
                   help=f"byte budget of each channel's delay line and of the arrivals not yet offered (default "
                        f"{netem_node.MAX_HELD_MIB:g} MiB each): a message beyond it is dropped and counted "
                        "(over_budget)")
    p.add_argument("--tc", metavar="IFACE", help="print the equivalent Linux tc netem commands for IFACE and exit")
    p.add_argument("--record", metavar="DIR", help="record every forwarded message to DIR/netem.mcap "
                   "(delivery time, one channel per key) and write DIR/netem_stats.json at exit")
    p.add_argument("--duration", type=float, metavar="S", help="run S seconds, then stop cleanly")
    p.add_argument("--stats", metavar="FILE", help="write a JSON summary (shaper counters, forwarding lateness) at exit")
    p.add_argument("--status-every", type=float, default=1.0, metavar="S", help="status line every S s (0: none)")
    p.add_argument("--control", metavar="FILE",
                   help="read link faults at run time from FILE ('-': stdin; a FIFO is reopened after each writer): "
                        "lines 'cut', 'hold' or 'pass', optionally followed by m2s or s2m (default both)")
    realtime_arguments(p)
    p.add_argument("--spin-us", type=float, default=200.0, metavar="US",
                   help="busy-wait the last US microseconds before a due time (default 200)")


def _netem_overrides(args) -> dict:
    o: dict = {}
    for flag, name in (("delay", "delay_s"), ("jitter", "jitter"), ("jitter_s", "jitter_s"), ("loss", "loss"),
                       ("duplicate", "duplicate"), ("reorder", "reorder"), ("rate_bps", "rate_bps")):
        v = getattr(args, flag)
        if v is not None:
            o[name] = v
    o.update(parse_flags(args.set))
    return o



def netem_run(args) -> int:
    robot = args.robot
    if robot != "*" and not wire.is_valid_robot_id(robot):
        print(f"teleop netem: error: robot id {robot!r} must be 1..64 characters of [A-Za-z0-9_-], or '*'",
              file=sys.stderr)
        return 2
    try:
        cfg = load_link_config(args.config, _netem_overrides(args))
    except ConfigError as e:
        print(f"teleop netem: error: {e}", file=sys.stderr)
        return 2
    if args.tc:
        try:
            print("\n".join(netem_node.tc_lines(args.tc, cfg)))
        except ConfigError as e:
            print(f"teleop netem: error: {e}", file=sys.stderr)
            return 2
        return 0
    if not (math.isfinite(args.max_held_mib) and args.max_held_mib > 0):
        print(f"teleop netem: error: --max-held-mib must be > 0, got {args.max_held_mib:g}", file=sys.stderr)
        return 2
    budget = int(args.max_held_mib * 2**20)

    def side_conf(prefix, default_connect, default_listen, side_file):
        d = prefix.replace("-", "_")
        connect = getattr(args, f"{d}connect") or []
        listen = getattr(args, f"{d}listen") or []
        zfile = side_file or args.zenoh_config
        if not connect and not listen and not zfile:
            connect, listen = list(default_connect), list(default_listen)
        return make_config(connect, listen, mode=args.mode, zenoh_config=zfile, scout=args.scout)

    conf_m = side_conf("master-", [], [NETEM_DEFAULT_MASTER_LISTEN], args.master_zenoh_config)
    conf_s = side_conf("slave-", [NETEM_DEFAULT_SLAVE_CONNECT], [], args.slave_zenoh_config)
    opts = netem_node.NetemOptions(
        robot=robot, seed=args.seed, duration_s=args.duration, status_every_s=args.status_every,
        spin_s=max(0.0, args.spin_us) * 1e-6, control_path=args.control,
        record_dir=Path(args.record) if args.record else None, stats_path=_stats_path(args), max_held_bytes=budget,
        realtime=realtime_policy(args))
    return netem_node.serve(Link(cfg, seed=args.seed, byte_limit=budget), conf_m, conf_s, opts)
