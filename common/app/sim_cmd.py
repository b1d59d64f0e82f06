"""Run master, link and slave in lock-step virtual time, deterministic for a seed.

Writes DIR/metrics.json, DIR/master.csv, DIR/slave.csv, DIR/aligned.csv,
DIR/fig5.png (force and position like the paper's Fig. 5), DIR/fig7.png
(virtual against actual force and the error, like Fig. 7) and DIR/index.html.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from common import metrics as metrics_mod
from common.app import build, run_report as report, scenario as scenario_mod
from common.shell import effects
from master.virtual_model import CORRECTIONS


def add_arguments(p) -> None:
    p.add_argument("--scenario", default="paper", help="scenario name (%s) or a TOML file" % ", ".join(scenario_mod.available()))
    p.add_argument("--delay", type=float, help="one-way delay in seconds (overrides the scenario)")
    p.add_argument("--duration", type=float, help="simulated seconds")
    p.add_argument("--correction", choices=CORRECTIONS, help="what the master corrects")
    p.add_argument("--hidden", action="append", metavar="EFFECT", help="hide an effect in the environment "
                   "(coulomb, hunt_crossley, cubic_stiffness, quadratic_damping); repeatable")
    p.add_argument("--seed", type=int)
    p.add_argument("--effects-file", metavar="FILE", action="append", default=[], help=effects.HELP)
    p.add_argument("--add-effect", action="append", metavar="EFFECT",
                   help="live diagnosis path: the master adds this term to the running model at --add-at; repeatable")
    p.add_argument("--add-at", type=float, metavar="S", help="master time of the model change (default: half the run)")
    p.add_argument("--out", help="output directory (default runs/sim-<scenario>-<correction>)")
    p.add_argument("--eq1-as-printed", action="store_true",
                   help="use eq. (1) with the paper's printed sign (to see why it is wrong)")
    p.add_argument("--camera", action="store_true",
                   help="render camera frames on the slave, localise the object and draw the overlays on the master "
                        "(the operator waits one delay for the first frames, as the paper sets the model up from the camera first)")
    p.add_argument("--no-plots", action="store_true", help="skip PNG plots and the HTML page")
    p.add_argument("--quiet", action="store_true")
    build.add_hardware_arguments(p)


def overrides_from(args) -> dict:
    o: dict = {}
    if args.delay is not None:
        o["link.delay_s"] = args.delay
    if args.duration is not None:
        o["duration_s"] = args.duration
    if args.correction is not None:
        o["correction"] = args.correction
    if args.hidden:
        o["environment.hidden"] = list(args.hidden)
    if args.seed is not None:
        o["seed"] = args.seed
    if getattr(args, "camera", False):
        o["camera.enabled"] = True
    o.update(build.hardware_overrides(args))
    if args.add_effect:
        o["model_change.add_effects"] = list(args.add_effect)
        if args.add_at is not None:
            o["model_change.at_s"] = args.add_at
    return o


def simulate(sc, out: Path | None, *, eq1_sign: float = -1.0, plots: bool = True, progress=None, result=None) -> dict:
    """Run one scenario and write its outputs to ``out``; returns metrics.

    ``result``: a ``lockstep.run(sc, eq1_sign=eq1_sign)`` already made for this very scenario (the tests read one
    run's metrics and its raw logs without simulating it twice); None runs it here.
    """
    from common.app.lockstep import run

    r = run(sc, progress=progress, eq1_sign=eq1_sign) if result is None else result
    m, aligned = metrics_mod.compute(
        delay_s=sc.link.delay_s, duration_s=sc.duration_s, correction=sc.correction, master=r.master, slave=r.slave,
        sent_t=r.sent_t, window_s=sc.sals.window * sc.dt_s, params=r.final_params, truth=r.truth,
        sim_speed=sc.duration_s / r.wall_s if r.wall_s > 0 else None,
        extra={"scenario": sc.name, "seed": sc.seed, "hidden": list(sc.environment.hidden),
               "params_valid": r.final_params_valid, "stats": r.stats,
               "eq1_sign": "corrected (minus)" if eq1_sign < 0 else "as printed (plus)"},
    )
    changes = r.stats.get("model_changes") or []
    if changes:
        t_change = changes[0][0]
        settle = 2.0 * sc.link.delay_s + sc.sals.window * sc.dt_s
        m["model_change"] = {"t_s": t_change, "terms": changes[0][1], "settle_s": settle,
                             "force_rms_error_before_N": metrics_mod.rms_between(aligned, m.get("warmup_end_t_cmd_s", 0.0), t_change),
                             "force_rms_error_after_N": metrics_mod.rms_between(aligned, t_change + settle)}
    if sc.camera.enabled:
        from master.fusion import summarise
        m.update(summarise(r.frames, m.get("warmup_end_t_cmd_s") or 0.0))
        est = r.vision.get("vision_estimate_m")
        m["vision"] = {**r.vision, "rest_position_error_m": None if est is None else abs(est - sc.environment.rest_position_m),
                       "apriori_rest_position_error_m": abs(sc.apriori.rest_position_m - sc.environment.rest_position_m)}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        # sim_speed depends on the machine; everything else is a pure function of the scenario
        images = _write_frames(out, r.frames) if r.frames else []
        title = f"{sc.name}: {sc.correction} correction, {sc.link.delay_s:g} s one way"
        report.write_run(out, m, r.master, r.slave, aligned, title=title, heading="teleop sim", images=images,
                         plots=plots, notes=[
                             "fig5: force and position of the master, the virtual arm and the slave (slave aligned to "
                             "command time)",
                             "fig7: virtual force against the slave's measured force for the same command, and the error"])
    return m


def _write_frames(out: Path, frames) -> list[str]:
    """The overlaid frames: an MCAP recording (foxglove.CompressedImage) and two stills for the page."""
    from common.shell.recording import Recorder

    kept = [f for f in frames if f.jpeg is not None]
    with Recorder(out / "overlay.mcap", node="sim-master", clock="virtual") as rec:
        for f in kept:
            rec.write_image("teleop/sim/overlay", f.t_s, f.jpeg, "camera",
                            extra={"capture_t": f.capture_t_s, "corrected": f.corrected,
                                   **{k: v for k, v in f.error.items() if v is not None}})
    names = []
    before = [f for f in kept if not f.corrected]
    after = [f for f in kept if f.corrected]
    for label, pick in (("overlay_before.jpg", before[-1] if before else None), ("overlay_after.jpg", after[-1] if after else None)):
        if pick is not None:
            (out / label).write_bytes(pick.jpeg)
            names.append(label)
    return names


def run(args) -> int:
    try:
        effects.load_effects_files(args.effects_file)
        ov = overrides_from(args)
        if args.add_effect and args.add_at is None:
            ov["model_change.at_s"] = 0.5 * scenario_mod.load(args.scenario, {k: v for k, v in ov.items() if not k.startswith("model_change")}).duration_s
        sc = scenario_mod.load(args.scenario, ov)
        if sc.camera.enabled and sc.operator.start_s < sc.link.delay_s + 2.0:
            sc = scenario_mod.load(args.scenario, {**ov, "operator.start_s": sc.link.delay_s + 2.0})
    except (scenario_mod.ScenarioError, effects.EffectsFileError) as e:
        print(f"teleop sim: error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path("runs") / f"sim-{sc.name}-{sc.correction}"
    t0 = time.perf_counter()
    last = [0.0]

    def progress(t, total):
        if args.quiet:
            return
        now = time.perf_counter()
        if now - last[0] > 1.0 or t == 0:
            last[0] = now
            print(f"\r  simulated {t:6.1f} / {total:.0f} s", end="", file=sys.stderr, flush=True)

    try:
        m = simulate(sc, out, eq1_sign=+1.0 if args.eq1_as_printed else -1.0, plots=not args.no_plots, progress=progress)
    except scenario_mod.ScenarioError as e:  # the back-end cannot be built (no mujoco, a bad scene or mapping)
        print(f"\rteleop sim: error: {e}", file=sys.stderr)
        return 2
    if not args.quiet:
        print("\r", end="", file=sys.stderr)
        print(f"scenario {sc.name}: correction {sc.correction}, delay {sc.link.delay_s:g} s one way, "
              f"{sc.duration_s:g} s simulated in {time.perf_counter() - t0:.1f} s (sim_speed {m.get('sim_speed', 0):.1f})")
        fe, pk = m.get("force_rms_error_N"), m.get("force_peak_N")
        if fe is not None and pk:
            print(f"  force_rms_error_N = {fe:.3f} N ({100 * fe / pk:.1f} % of the {pk:.2f} N peak); "
                  f"warm-up {m.get('force_rms_error_warmup_N') or float('nan'):.3f} N")
        if m.get("model_change"):
            c = m["model_change"]
            print(f"  model change at {c['t_s']:g} s -> {', '.join(c['terms'])}: force error "
                  f"{c['force_rms_error_before_N'] or float('nan'):.3f} N before, {c['force_rms_error_after_N'] or float('nan'):.3f} N after")
        if m.get("params"):
            print("  SALS estimate: " + ", ".join(f"{k} = {v:.4g}" for k, v in m["params"].items()))
            print("  truth:         " + ", ".join(f"{k} = {v:.4g}" for k, v in m["truth"].items()))
        print(f"  report: {out / 'index.html'}  (metrics.json, master.csv, slave.csv, aligned.csv)")
    return 0
