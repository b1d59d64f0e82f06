"""Start slave, netem and master as separate processes on loopback and write a report.

Embedded defaults, nothing to set up: three processes of this same program
(``teleop slave``, ``teleop netem``, ``teleop master``) in Zenoh peer mode,
multicast scouting off, joined by explicit loopback endpoints on two free
ports: the slave listens on A, netem connects to A (slave side) and listens
on B (master side), the master connects to B. So every message crosses netem
and its delay (``--delay``, default 3 s one way; ``--delay 15`` is the
paper's setting).

The run lasts ``--duration`` seconds of the master's clock (default 60),
with a progress line; Ctrl-C stops it early (the report then covers what ran).
The nodes are then stopped in order (master, then netem and slave) with
SIGINT, which each handles by stopping cleanly (the slave switches the motor
off). ``--out DIR`` then holds:

* ``recording/{slave,netem,master}.mcap`` -- every message each node sent and
  received, one channel per key (opens in Foxglove; ``teleop export DIR --csv``);
* ``recording/{slave,master}_log.npz`` -- the 1 kHz series of each node;
* ``metrics.json`` -- the same keys and definitions as ``teleop sim``
  (``common.metrics.compute`` on the master and slave series, aligned by the
  echoed command sequence number, no clock synchronisation), plus ``demo``:
  link and loop figures;
* ``master.csv``, ``slave.csv``, ``aligned.csv``, ``fig5.png``, ``fig7.png``,
  ``index.html``; ``logs/*.log`` -- each node's stderr.

The slave publishes camera frames (``--frames``, 10 per second by default),
the master localises the object in them before the first contact, draws the
overlays (recorded in ``recording/master.mcap``; ``overlay_error_px``,
``vision_position_error_m`` and ``vision`` in ``metrics.json``, as
``teleop sim --camera``) and holds the simulated operator until the camera has
set the environment up. The operator console is served on
http://127.0.0.1:8765/ (``--console PORT``; a free port if that one is taken;
``--no-console`` for none).
"""

from __future__ import annotations

import json
import signal
import socket
import sys
import time
from pathlib import Path

from common.app import build, scenario as scenario_mod
from common.app.processes import NodeProcess, free_ports
from master.virtual_model import CORRECTIONS


def add_arguments(p) -> None:
    p.add_argument("--out", default="runs/demo", help="output directory (default runs/demo)")
    p.add_argument("--delay", type=float, default=3.0, help="one-way delay through netem, s (default 3; the paper: 15)")
    p.add_argument("--duration", type=float, default=60.0, help="seconds the master runs (default 60)")
    p.add_argument("--scenario", default="paper", help="scenario (%s, or a TOML file)" % ", ".join(scenario_mod.available()))
    p.add_argument("--correction", choices=CORRECTIONS, help="what the master corrects")
    p.add_argument("--seed", type=int, help="seed (default: the scenario's)")
    p.add_argument("--robot", default="r1", help="robot id (default r1)")
    p.add_argument("--ports", metavar="A,B", help="loopback ports for the slave side and the master side "
                   "(default: two free ports)")
    p.add_argument("--netem", action="append", default=[], metavar="KEY=VALUE",
                   help="extra netem shaper setting (as teleop netem --set), e.g. s2m.state.loss=0.01; repeatable")
    p.add_argument("--state-rate", type=float, metavar="HZ", help="slave state rate (default: the scenario's, 100)")
    p.add_argument("--frames", type=float, default=10.0, metavar="HZ",
                   help="camera frames per second from the slave (default 10; 0: no camera)")
    p.add_argument("--console", type=int, default=8765, metavar="PORT",
                   help="serve the operator console on http://127.0.0.1:PORT/ (default 8765, or a free port if it is "
                        "taken; 0: a free port)")
    p.add_argument("--console-bind", metavar="ADDR", default=None,
                   help="address the console listens on (default 127.0.0.1 only; beyond loopback the console asks "
                        "for the token in the URL the master prints, and --console-allow-host names the Host)")
    p.add_argument("--console-allow-host", action="append", default=[], metavar="NAME[:PORT]",
                   help="passed to the master (teleop master --console-allow-host): a Host name the console may be "
                        "reached by; repeatable")
    p.add_argument("--no-console", action="store_true", help="no operator console")
    p.add_argument("--realtime", action="store_true", help="slave, netem and master run their loops with --realtime "
                   "(SCHED_FIFO, locked memory; needs root or CAP_SYS_NICE, else each says so and runs normally)")
    p.add_argument("--no-plots", action="store_true", help="skip PNG plots and the HTML page")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    build.add_hardware_arguments(p)
    p.add_argument("--report-only", action="store_true",
                   help="start nothing: write the report from the recording already in OUT/recording (e.g. a "
                        "docker compose run); the delay is read from netem's stats there")


class Node(NodeProcess):
    """One node of the demo: dies with the demo, in its own session (the demo stops the nodes in order)."""

    def __init__(self, role: str, argv: list[str], log_path: Path):
        super().__init__(role, argv, log_path, die_with_parent=True, new_session=True)


def console_port(want: int, bind: str = "127.0.0.1") -> int:
    """``want`` if it can be bound now, else a free port (0: a free port)."""
    if want:
        s = socket.socket(socket.AF_INET6 if ":" in bind else socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the console's server: TIME_WAIT is no conflict
        try:
            s.bind((bind, want))
            return want
        except OSError:
            pass
        finally:
            s.close()
    return free_ports(1)[0]


def start_nodes(*, out: Path, delay_s: float, duration_s: float, scenario: str, robot: str = "r1",
                correction: str | None = None, seed: int | None = None, ports: tuple[int, int] | None = None,
                netem_set: list[str] = (), state_rate: float | None = None, progress=None, frames_hz: float = 0.0,
                console: int | None = None, console_bind: str | None = None, console_allow_host=(),
                on_master_up=None,
                slave_args: list[str] = (), realtime: bool = False) -> dict:
    """Run slave, netem and master until the master ends; returns {role: returncode}.

    ``frames_hz`` > 0: the slave publishes camera frames and the master holds
    its operator until they have set up the environment. ``console``: the
    master serves its console on that port. ``on_master_up(node)`` is called
    once the master runs. Raises ``RuntimeError`` when a node does not come up.
    """
    rec = out / "recording"
    logs = out / "logs"
    rec.mkdir(parents=True, exist_ok=True)
    logs.mkdir(parents=True, exist_ok=True)
    for old in list(rec.glob("*")):
        old.unlink()
    pa, pb = ports or free_ports(2)
    ep_a, ep_b = f"tcp/127.0.0.1:{pa}", f"tcp/127.0.0.1:{pb}"
    common = ["--robot", robot, "--status-every", "1"] + (["--realtime"] if realtime else [])
    sc_args = ["--scenario", scenario] + (["--seed", str(seed)] if seed is not None else [])
    backstop = f"{duration_s + 2 * delay_s + 60:g}"  # each node also stops by itself, should the demo vanish
    nodes: dict[str, Node] = {}
    codes: dict[str, int | None] = {}
    try:
        nodes["slave"] = Node("slave", common + sc_args + ["--listen", ep_a, "--record", str(rec), "--duration", backstop]
                              + (["--state-rate", f"{state_rate:g}"] if state_rate else [])
                              + (["--frames", f"{frames_hz:g}"] if frames_hz > 0 else []) + list(slave_args),
                              logs / "slave.log")
        if not nodes["slave"].wait_for_line("running", 30):
            raise RuntimeError(f"the slave did not start; see {logs / 'slave.log'}")
        netem_args = (["--realtime"] if realtime else []) + ["--slave-connect", ep_a, "--master-listen", ep_b, "--delay", f"{delay_s:g}", "--record", str(rec),
                      "--duration", backstop, "--robot", robot, "--status-every", "1"]
        for s in netem_set:
            netem_args += ["--set", s]
        nodes["netem"] = Node("netem", netem_args, logs / "netem.log")
        if not nodes["netem"].wait_for_line("running", 30):
            raise RuntimeError(f"netem did not start; see {logs / 'netem.log'}")
        margs = common + sc_args + ["--connect", ep_b, "--record", str(rec), "--duration", f"{duration_s:g}"]
        if correction:
            margs += ["--correction", correction]
        if frames_hz > 0:  # the paper sets the model up from the camera first: the operator waits for it
            margs += ["--wait-for-vision", f"{2 * delay_s + 10:g}"]
        else:
            margs += ["--no-vision"]
        if console is not None:
            margs += ["--console", str(console)] + (["--console-bind", console_bind] if console_bind else [])
            for h in console_allow_host:
                margs += ["--console-allow-host", h]
        nodes["master"] = Node("master", margs + list(slave_args), logs / "master.log")  # the site's back-end too
        m = nodes["master"]
        if on_master_up is not None:
            if not m.wait_for_line("running", 30):
                raise RuntimeError(f"the master did not start; see {logs / 'master.log'}")
            on_master_up(m)
        interrupted = False
        try:
            while m.proc.poll() is None:
                for role in ("slave", "netem"):
                    if nodes[role].proc.poll() is not None:
                        raise RuntimeError(f"{role} exited early (status {nodes[role].proc.returncode}); "
                                           f"see {logs / (role + '.log')}")
                if progress is not None:
                    progress(nodes)
                time.sleep(0.5)
        except KeyboardInterrupt:
            interrupted = True
        codes["master"] = m.stop(timeout_s=15)
        # the slave runs on until the master's last commands have crossed netem
        for role in ("slave", "netem"):
            codes[role] = nodes[role].stop(timeout_s=15)
        if interrupted:
            codes["interrupted"] = True  # type: ignore[assignment]
        return codes
    finally:
        for role in ("master", "netem", "slave"):  # whatever still runs (start-up failed or interrupted)
            n = nodes.get(role)
            if n is not None and n.proc.poll() is None:
                try:
                    n.stop(timeout_s=10)
                except BaseException:
                    n.kill()
                    raise
            elif n is not None:
                n.kill()


def report(out: Path, *, delay_s: float, scenario: str, plots: bool = True, wall_s: float | None = None) -> dict:
    """metrics.json + CSV + plots from the recorded node logs (same definitions as teleop sim)."""
    import numpy as np

    from common import metrics as metrics_mod
    from common.app import run_report as report_mod
    from master.series import MASTER_COLUMNS
    from slave.series import SLAVE_COLUMNS

    rec = out / "recording"
    ml = np.load(rec / "master_log.npz")
    sl = np.load(rec / "slave_log.npz")
    master = {c: ml[c] for c in MASTER_COLUMNS}
    slave = {c: sl[c] for c in SLAVE_COLUMNS}
    sent_t = ml["sent_t"]
    stats = {}
    for role in ("master", "slave", "netem"):
        p = rec / f"{role}_stats.json"
        if p.exists():
            stats[role] = json.loads(p.read_text())
    sc = scenario_mod.load(scenario, {"link.delay_s": delay_s})
    correction = str(ml["correction"])
    duration = float(master["t"][-1]) if len(master["t"]) else 0.0
    final = json.loads(str(sl["final_params"]))
    truth = json.loads(str(sl["truth"]))
    rtt = ml["rtt_s"][np.isfinite(ml["rtt_s"])]
    ms = stats.get("master", {})
    ss = stats.get("slave", {})
    ns = stats.get("netem", {})
    demo = {
        "rtt_s_median": float(np.median(rtt)) if len(rtt) else None,
        "rtt_s_p99": float(np.percentile(rtt, 99)) if len(rtt) else None,
        "master_loop": ms.get("loop"), "slave_loop": ss.get("loop"),
        "netem_forward_lateness": ns.get("forward_lateness"), "netem_shapers": ns.get("shapers"),
        "states_received": ms.get("link", {}).get("states"), "states_lost": ms.get("link", {}).get("states_lost"),
        "commands_sent": ms.get("counts", {}).get("cmd_sent"), "commands_received": ss.get("counts", {}).get("cmd_rx"),
        "rejected_messages": (ms.get("rejected", {}).get("total", 0) or 0) + (ss.get("rejected", {}).get("total", 0) or 0),
        "watchdog_trips": ss.get("watchdog_trips"),
    }
    run_stats = dict(
        commands_sent=demo["commands_sent"], states_sent=ss.get("counts", {}).get("states_sent"),
        params_sent=ss.get("counts", {}).get("params_sent"), stale_commands=ss.get("stale_commands"),
        watchdog_trips=ss.get("watchdog_trips"), contact_episodes=ss.get("contact_episodes"),
        sals_samples=ss.get("sals_samples"), master_params_used=ms.get("params_used"),
        master_params_rejected=ms.get("params_rejected"), contact_updates=ms.get("contact_updates"),
        rejected_messages=demo["rejected_messages"], sals_reason=ss.get("sals_reason", ""),
    )
    m, aligned = metrics_mod.compute(
        delay_s=delay_s, duration_s=duration, correction=correction, master=master, slave=slave, sent_t=sent_t,
        window_s=int(sl["window"]) * float(sl["dt_s"]), params=final, truth=truth,
        sim_speed=(duration / wall_s) if wall_s else 1.0,
        extra={"scenario": sc.name, "seed": ss.get("seed", sc.seed), "hidden": list(sc.environment.hidden),
               "params_valid": bool(sl["final_params_valid"]), "stats": run_stats,
               "eq1_sign": "corrected (minus)", "demo": demo},
    )
    vision = _vision_metrics(rec, m, sc)
    images = []
    if vision is not None:
        m.update(vision)
        images = _overlay_stills(rec, out, robot=(ms.get("robot") or "r1"))
    title = f"demo over Zenoh: {correction} correction, {delay_s:g} s one way through teleop netem"
    report_mod.write_run(out, m, master, slave, aligned, title=title, heading="teleop demo", images=images, plots=plots,
                         notes=["three processes (slave, netem, master) over Zenoh on loopback; slave time aligned to "
                                "master time by the echoed command sequence number",
                                "recording/*.mcap: every message each node sent and received (Foxglove opens them; "
                                "`teleop export DIR --csv` writes CSV)"])
    return m


def _vision_metrics(rec: Path, m: dict, sc) -> dict | None:
    """overlay_error_px, vision_position_error_m and vision, as teleop sim --camera writes them."""
    from types import SimpleNamespace

    p = rec / "master_frames.json"
    try:
        d = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    v = d.get("vision") or {}
    if not v.get("frames_rx"):
        return None
    from master.fusion import summarise

    frames = [SimpleNamespace(**f) for f in d.get("frames", [])]
    out = summarise(frames, m.get("warmup_end_t_cmd_s") or 0.0)
    est = v.get("vision_estimate_m")
    truth = sc.environment.rest_position_m
    out["vision"] = {**v, "rest_position_error_m": None if est is None else abs(est - truth),
                     "apriori_rest_position_error_m": abs(sc.apriori.rest_position_m - truth)}
    return out


def _overlay_stills(rec: Path, out: Path, robot: str) -> list[str]:
    """overlay_before.jpg / overlay_after.jpg from the overlaid frames in master.mcap (as teleop sim --camera)."""
    try:
        from common.shell.recording import read_recording

        before = after = None
        for r in read_recording(rec / "master.mcap", [f"teleop/{robot}/overlay"]):
            if r.msg.get("corrected"):
                after = r
            elif after is None:
                before = r
    except Exception:  # a damaged recording costs the stills, not the report
        return []
    names = []
    for name, r in (("overlay_before.jpg", before), ("overlay_after.jpg", after)):
        if r is not None and r.jpeg:
            (out / name).write_bytes(r.jpeg)
            names.append(name)
    return names


def _px(v) -> str:
    return "-" if v is None else f"{v:.2f} px"


def _recorded_delay(rec: Path) -> float | None:
    p = rec / "netem_stats.json"
    try:
        return float(json.loads(p.read_text())["config"]["m2s.cmd"]["delay_s"])
    except (OSError, KeyError, ValueError, TypeError):
        return None


def run(args) -> int:
    if args.report_only:
        out = Path(args.out)
        delay = _recorded_delay(out / "recording")
        delay = args.delay if delay is None else delay
        try:
            m = report(out, delay_s=delay, scenario=args.scenario, plots=not args.no_plots)
        except (OSError, KeyError, ValueError) as e:
            print(f"teleop demo: error: no report from {out / 'recording'}: {e}", file=sys.stderr)
            return 1
        print(f"demo report: force_rms_error_N = {m.get('force_rms_error_N')}; {out / 'metrics.json'}")
        return 0
    try:
        sc = scenario_mod.load(args.scenario, {"link.delay_s": args.delay})
    except scenario_mod.ScenarioError as e:
        print(f"teleop demo: error: {e}", file=sys.stderr)
        return 2
    if not args.duration > 0 or not args.delay >= 0:
        print("teleop demo: error: --duration must be > 0 and --delay >= 0", file=sys.stderr)
        return 2
    ports = None
    if args.ports:
        try:
            a, b = (int(x) for x in args.ports.split(","))
            ports = (a, b)
        except ValueError:
            print(f"teleop demo: error: --ports must be A,B, got {args.ports!r}", file=sys.stderr)
            return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    quiet = args.quiet

    def interrupt(_signum, _frame):
        raise KeyboardInterrupt

    # Ctrl-C, `kill -INT` or SIGTERM: stop the nodes cleanly and report what ran (also when started in the
    # background, where a shell leaves SIGINT ignored)
    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)
    t_start = time.monotonic()
    if not quiet:
        print(f"teleop demo: slave, netem ({args.delay:g} s one way) and master on loopback for {args.duration:g} s; "
              f"Ctrl-C stops early", file=sys.stderr)

    def progress(nodes):
        if quiet:
            return
        el = time.monotonic() - t_start
        line = nodes["master"].last_line("master ")
        short = line.split("|")[1].strip() if "|" in line else "starting"
        tail = line.split("|")[2].strip() if line.count("|") >= 2 else ""
        print(f"\r  [{min(el, args.duration):5.0f}/{args.duration:.0f} s] {short} | {tail}"[:150].ljust(150),
              end="", file=sys.stderr, flush=True)

    cport = None if args.no_console else console_port(args.console, args.console_bind or "127.0.0.1")

    def master_up(node):
        if cport is None:
            return
        url = ""
        if node.wait_for_line("console on ", 10):
            for ln in node.log_path.read_text(errors="replace").splitlines():
                if "console on " in ln:
                    url = ln.split("console on ", 1)[1].strip()
        print(f"\nteleop demo: operator console on {url or f'port {cport}'}", file=sys.stderr, flush=True)

    try:
        codes = start_nodes(out=out, delay_s=args.delay, duration_s=args.duration, scenario=args.scenario,
                            robot=args.robot, correction=args.correction, seed=args.seed, ports=ports,
                            netem_set=args.netem, state_rate=args.state_rate, progress=progress,
                            frames_hz=max(0.0, args.frames), console=cport, console_bind=args.console_bind,
                            console_allow_host=args.console_allow_host,
                            on_master_up=master_up, slave_args=build.hardware_args(args),
                            realtime=args.realtime)
    except RuntimeError as e:
        print(f"\nteleop demo: error: {e}", file=sys.stderr)
        return 1
    wall = time.monotonic() - t_start
    if not quiet:
        print("", file=sys.stderr)
    bad = {r: c for r, c in codes.items() if r != "interrupted" and c not in (0, None)}
    if bad:
        print(f"teleop demo: a node failed: {bad}; see {out / 'logs'}", file=sys.stderr)
        return 1
    try:
        m = report(out, delay_s=args.delay, scenario=args.scenario, plots=not args.no_plots,
                   wall_s=wall if wall > 0 else None)
    except (OSError, KeyError, ValueError) as e:
        print(f"teleop demo: error: no report ({e}); see {out / 'logs'}", file=sys.stderr)
        return 1
    fe, pk = m.get("force_rms_error_N"), m.get("force_peak_N")
    d = m.get("demo", {})
    print(f"demo: {m['correction']} correction, {args.delay:g} s one way through netem, {m['duration_s']:.0f} s"
          f"{' (interrupted)' if codes.get('interrupted') else ''}; round trip measured "
          f"{(d.get('rtt_s_median') or float('nan')):.3f} s")
    if fe is not None and pk:
        print(f"  force_rms_error_N = {fe:.3f} N ({100 * fe / pk:.1f} % of the {pk:.2f} N peak)")
    else:
        print("  no contact evaluated (run longer: contact + one round trip + one SALS window)")
    if m.get("params"):
        print("  SALS estimate: " + ", ".join(f"{k} = {v:.4g}" for k, v in m["params"].items()))
        print("  truth:         " + ", ".join(f"{k} = {v:.4g}" for k, v in m["truth"].items()))
    v = m.get("vision")
    if v:
        ov = m.get("overlay_error_px") or {}
        err = v.get("rest_position_error_m")
        print(f"  vision: {v.get('frames_ok')} frames, object localised {'-' if err is None else f'{err * 1e3:.2f} mm'}"
              f" from the truth (a priori {v['apriori_rest_position_error_m'] * 1e3:.1f} mm); overlay error "
              f"{_px(ov.get('before'))} before correction, {_px(ov.get('after'))} after")
    print(f"  report: {out / 'index.html'}  (metrics.json, recording/*.mcap, logs/)")
    return 0
