"""The diagnosis as JSON (``result_json``) and as text (``format_text``), for ``teleop diagnose`` and the console."""

from __future__ import annotations

import math

import numpy as np

from common import terms as T

from .records import PHASE_LABELS, PHASES, Candidate, Diagnosis, Fit

__all__ = ["result_json", "format_text"]


def _f(v):
    v = float(v)
    return v if math.isfinite(v) else None


def _cand_json(c: Candidate) -> dict:
    return {
        "effect": c.effect, "spec": c.spec, "variant": c.variant, "replaces": c.replaces,
        "rms_error_N": _f(c.rms_error_N), "reduction": _f(c.reduction),
        "parameters": {k: _f(v) for k, v in c.parameters.items()}, "units": c.units,
        "plausible": bool(c.plausible), "implausible": c.implausible, "significant": bool(c.significant),
        "z": _f(c.z), "extra_parameters": c.n_extra,
        "evidence": {k: {"before_N": _f(b), "after_N": _f(a)} for k, (b, a) in c.evidence.items()},
        "evidence_text": c.evidence_text, "notes": c.notes, "equation": c.equation,
        "with_contact_position": None if not c.with_contact else {
            "rms_error_N": _f(c.with_contact["rms_error_N"]), "contact_position_m": _f(c.with_contact["contact_position_m"]),
            "plausible": bool(c.with_contact["plausible"])},
        "other_variant": None if c.other_variant is None else {
            "variant": c.other_variant["variant"], "rms_error_N": _f(c.other_variant["rms_error_N"]),
            "reduction": _f(c.other_variant["reduction"]),
            "parameters": {k: _f(v) for k, v in c.other_variant["parameters"].items()}},
    }


def _fit_json(fit: Fit) -> dict:
    return {
        "model": fit.state.names(), "specs": list(fit.state.specs), "equation": fit.equation,
        "parameters": {k: _f(v) for k, v in zip(fit.param_names, fit.theta)},
        "rms_error_N": _f(fit.rms_error_N), "fit_rms_error_N": _f(fit.fit_rms_error_N),
        "phases": {k: _f(v) for k, v in fit.phase_rms.items()},
    }


def result_json(dg: Diagnosis, data_path: str, report: str | None, timings: dict) -> dict:
    fit = dg.fit
    p = dg.prepared
    st = fit.state
    params = {k: _f(v) for k, v in zip(fit.param_names, fit.theta)}
    if st.force_delay_s:
        params["force_delay_s"] = _f(st.force_delay_s)
    shift = np.asarray(st.contact_shift_m, dtype=float)
    if st.rest_position_m is not None:
        params["contact_position_m"] = _f(st.rest_position_m)
    elif np.any(shift != 0):
        params["contact_shift_m"] = _f(np.median(shift))
    return {
        "data": str(data_path),
        "samples": int(p.n), "dt_s": _f(p.dt_s), "duration_s": _f(p.t[-1] - p.t[0]),
        "model": st.names(), "specs": list(st.specs), "equation": fit.equation,
        "parameters": params, "units": fit.units, "implausible": fit.implausible,
        "rms_error_N": _f(fit.rms_error_N), "fit_rms_error_N": _f(fit.fit_rms_error_N), "nrmse": _f(fit.nrmse),
        "noise_floor_N": _f(dg.noise_floor_N), "noise_floor_source": p.noise_floor_source,
        "force_offset_N": _f(p.f_offset_N), "derivatives": p.derivative_source,
        "contact_episodes": len(p.episodes), "contact_samples": int(len(p.contact_idx)),
        "contact_positions_m": [_f(e.contact_position_m) for e in p.episodes],
        "phases": [{"name": s["name"], "t0": _f(s["t0"]), "t1": _f(s["t1"]), "rms_error_N": _f(s["rms_error_N"])}
                   for s in dg.phase_spans],
        "phase_summary": [{k: (_f(v) if isinstance(v, float) else v) for k, v in s.items()} for s in dg.phase_summary],
        "findings": dg.findings,
        "largest_errors": [{k: (_f(v) if isinstance(v, float) else v) for k, v in s.items()} for s in dg.largest_spans],
        "candidates": [_cand_json(c) for c in dg.candidates],
        "recommendation": dg.recommendation, "recommendation_text": dg.recommendation_text,
        "recommended_set": list(dg.recommended_set),
        "selection": [{k: (_f(v) if isinstance(v, float) else v) for k, v in s.items()} for s in dg.selection],
        "selected_model": None if dg.selected_fit is None else _fit_json(dg.selected_fit),
        "impact_transient": {"contacts": sum(1 for d in p.impact_ms if d > 0), "median_ms": _f(
            np.median([d for d in p.impact_ms if d > 0])) if any(d > 0 for d in p.impact_ms) else None,
            "rms_N": _f(p.impact_rms_N)},
        "indistinguishable": [{"a": i.a, "b": i.b, "rms_a_N": _f(i.rms_a_N), "rms_b_N": _f(i.rms_b_N),
                               "z": _f(i.z), "correlation": _f(i.correlation), "advice": i.advice}
                              for i in dg.indistinguishable],
        "steps": [{"effect": s.effect, "spec": s.candidate.spec, "variant": s.candidate.variant,
                   "before": _fit_json(s.before), "after": _fit_json(s.after)} for s in dg.steps],
        "notes": p.notes + list(dg.notes), "report": report, "timings_s": {k: round(v, 4) for k, v in timings.items()},
    }


# ---------------------------------------------------------------------------
# text


def _pct(v):
    return f"{100 * v:5.1f} %"


def _params_text(c: Candidate) -> str:
    out = []
    for k, v in c.parameters.items():
        u = c.units.get(k, "")
        if k == "contact_shift_m":
            out.append(f"contact shift {v * 1e3:+.3f} mm")
        elif k == "contact_position_m":
            out.append(f"rest position {v * 1e3:.3f} mm")
        elif k == "force_delay_s":
            out.append(f"d = {v * 1e3:.2f} ms")
        elif k == "n":
            out.append(f"n = {v:.3f}")
        else:
            out.append(f"{k} = {T.format_value(v)} {u}")
    return ", ".join(out)


def format_text(dg: Diagnosis, data_path: str, report: str | None) -> str:
    p = dg.prepared
    fit = dg.fit
    L = []
    dur = p.t[-1] - p.t[0]
    L.append(f"teleop diagnose {data_path}: {p.n} samples at {1 / p.dt_s:.4g} Hz ({dur:.1f} s), "
             f"{len(p.episodes)} contact episodes, {len(p.contact_idx)} contact samples")
    L.append(f"  derivatives: {p.derivative_source}")
    L.append(f"  force sensor: offset {p.f_offset_N:.4g} N (tared), noise floor {dg.noise_floor_N:.3g} N "
             f"({p.noise_floor_source})")
    for n in p.notes + list(dg.notes):
        L.append(f"  note: {n}")
    if dg.steps:
        L.append("")
        L.append(f"start model: {dg.base_fit.state.label()}")
        L.append(f"  {dg.base_fit.equation}")
        for s in dg.steps:
            L.append("")
            L.append(f"--add {s.effect}: {s.candidate.spec} ({s.candidate.variant})  {_params_text(s.candidate)}")
            for note in s.candidate.notes:
                L.append(f"  note: {note}")
            L.append(f"  {'phase':<20s} {'before':>10s}    {'after':>10s}")
            for name in PHASES:
                if name in s.before.phase_rms and name in s.after.phase_rms:
                    b, a = s.before.phase_rms[name], s.after.phase_rms[name]
                    arrow = "↓" if a < 0.95 * b else ("↑" if a > 1.05 * b else "=")
                    L.append(f"  {PHASE_LABELS[name]:<20s} {b:>8.4g} N  {arrow} {a:>8.4g} N")
            L.append(f"  {'all contact':<20s} {s.before.rms_error_N:>8.4g} N  → {s.after.rms_error_N:>8.4g} N "
                     f"({1 - s.after.rms_error_N / s.before.rms_error_N:+.0%} of the error removed)".replace("+", ""))
    L.append("")
    L.append(f"model: {fit.state.label()}")
    L.append(f"  {fit.equation}" + (f"   [implausible: {', '.join(fit.implausible)}]" if fit.implausible else ""))
    ratio = fit.rms_error_N / dg.noise_floor_N if dg.noise_floor_N > 0 else float("inf")
    L.append(f"  error (held out, {dg.folds} contiguous folds): RMS {fit.rms_error_N:.4g} N, "
             f"normalised {100 * fit.nrmse:.2f} % of the force range, {ratio:.2g}x the noise floor")
    L.append("")
    L.append("where it fails")
    L.append(f"  {'phase':<20s} {'time':>9s} {'RMS error':>11s}")
    for s in dg.phase_summary:
        L.append(f"  {s['label']:<20s} {s['duration_s']:>7.1f} s {s['rms_error_N']:>9.4g} N")
    for f in dg.findings:
        L.append(f"  * {f}")
    if dg.largest_spans:
        L.append("  largest errors: " + "; ".join(
            f"{s['t0']:.2f}–{s['t1']:.2f} s ({PHASE_LABELS[s['phase']]}) {s['rms_error_N']:.3g} N"
            for s in dg.largest_spans[:3]))
    L.append("")
    L.append("which effect is missing (held-out RMS error with the effect added)")
    if not dg.candidates:
        L.append("  (no candidates left in the library)")
    else:
        L.append(f"  {'#':>2s}  {'effect':<20s} {'RMS error':>10s} {'reduction':>9s}  plausible  parameters")
        for i, c in enumerate(dg.candidates, 1):
            name = c.effect + (" *" if c.replaces else "")
            L.append(f"  {i:>2d}  {name:<20s} {c.rms_error_N:>8.4g} N {_pct(c.reduction):>9s}  "
                     f"{'yes' if c.plausible else 'NO ':<9s}  {_params_text(c)}")
            if i <= 3 and c.reduction > 0.02:
                L.append(f"      {c.variant}; {c.evidence_text}")
            if c.with_contact:
                L.append(f"      with contact_position as well: {c.with_contact['rms_error_N']:.4g} N")
                for note in c.notes:
                    L.append(f"      note: {note}")
            if not c.plausible and i <= 3:
                L.append(f"      implausible: {', '.join(c.implausible)} outside the physical bounds")
        if any(c.replaces for c in dg.candidates):
            L.append("      * replaces " + ", ".join(sorted({r for c in dg.candidates for r in c.replaces})))
    for w in dg.indistinguishable:
        L.append(f"  ! {w.a} and {w.b} can't be told apart with this data (held-out {w.rms_a_N:.4g} vs "
                 f"{w.rms_b_N:.4g} N, effects correlated {w.correlation:.3f}): {w.advice}")
    L.append("")
    L.append(f"recommendation: {dg.recommendation_text}")
    if report:
        L.append(f"report: {report}")
    return "\n".join(L)
