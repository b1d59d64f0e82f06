"""HTML page and PNG plots for ``teleop diagnose`` (matplotlib, Agg backend).

``write_report(diagnosis, out_dir, data_name)`` writes ``index.html`` and the
plots next to it and returns the page's path:

* ``compare.png``   measured against predicted force over time and the error,
                    with the noise floor (like the paper's Fig. 7);
* ``zoom.png``      the same around the stretch with the largest error;
* ``phases.png``    RMS error per phase, and the error over time coloured by phase;
* ``residuals.png`` held-out residual against deflection x and velocity ẋ, with
                    what the top candidates would explain;
* ``candidates.png`` held-out error with each candidate added;
* ``add.png``       (with ``--add``) the error per phase before and after each step.

Long records are drawn as min/max envelopes per pixel column, so a 10-minute
1 kHz record plots as fast as a short one.
"""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

from . import records as D

__all__ = ["write_report"]

PHASE_COLORS = {
    "free_motion": "#bbbbbb", "contact_onset": "#d62728", "loading": "#1f77b4", "hold": "#2ca02c",
    "unloading": "#9467bd", "release": "#ff7f0e", "velocity_reversal": "#8c564b",
    "impact": "#e377c2",
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _envelope(t, y, bins=3000):
    """(t_mid, min, max) per bin, ignoring NaN; plain arrays when short."""
    n = len(t)
    if n <= 2 * bins:
        return t, y, y
    edges = np.linspace(0, n, bins + 1).astype(int)
    yy = np.where(np.isfinite(y), y, np.nan)
    lo = np.full(bins, np.nan)
    hi = np.full(bins, np.nan)
    # reshape trick on the common length, remainder ignored (< 1 bin)
    m = (n // bins) * bins
    blk = yy[:m].reshape(bins, -1)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            lo = np.nanmin(blk, axis=1)
            hi = np.nanmax(blk, axis=1)
    tm = t[:m].reshape(bins, -1).mean(axis=1)
    return tm, lo, hi


def _series(dg: D.Diagnosis):
    p = dg.prepared
    n = p.n
    pred = np.full(n, np.nan)
    res = np.full(n, np.nan)
    pred[p.free_mask] = 0.0
    res[p.free_mask] = p.f[p.free_mask]
    i = p.contact_idx
    pred[i] = dg.fit.predicted
    res[i] = dg.fit.residual
    return pred, res


def _plot_compare(plt, dg, path, sl=None, title=""):
    p = dg.prepared
    pred, res = _series(dg)
    t, f, xe = p.t, (p.f_raw if p.f_raw is not None else p.f), p.x_e * 1e3
    if sl is not None:
        t, f, pred, res, xe = t[sl], f[sl], pred[sl], res[sl], xe[sl]
    fig, ax = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True, gridspec_kw={"height_ratios": [3, 2, 1.3]})
    long = len(t) > 6000
    if long:
        tm, lo, hi = _envelope(t, f)
        ax[0].fill_between(tm, lo, hi, color="0.55", lw=0, label="measured force (envelope)")
        tm, lo, hi = _envelope(t, pred)
        ax[0].fill_between(tm, lo, hi, color="k", alpha=0.6, lw=0, label="model (envelope)")
        tm, lo, hi = _envelope(t, res)
        ax[1].fill_between(tm, lo, hi, color="C3", lw=0)
        tm, lo, hi = _envelope(t, xe)
        ax[2].fill_between(tm, lo, hi, color="C0", lw=0)
    else:
        ax[0].plot(t, f, "-", color="0.5", lw=0.8, label="measured force")
        ax[0].plot(t, pred, "--", color="k", lw=1.2, label="model")
        ax[1].plot(t, res, "-", color="C3", lw=0.7)
        ax[2].plot(t, xe, "-", color="C0", lw=0.9)
    nf = dg.noise_floor_N
    ax[1].axhspan(-nf, nf, color="C2", alpha=0.25, label=f"±noise floor ({nf:.3g} N)")
    ax[1].axhline(0, color="k", lw=0.5)
    ax[0].set_ylabel("force (N)")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[0].set_title(title or f"model vs measurement: held-out RMS error {dg.fit.rms_error_N:.3g} N, "
                    f"noise floor {nf:.3g} N", fontsize=10)
    ax[1].set_ylabel("error (N)\nmeasured − model")
    ax[1].legend(loc="upper right", fontsize=8)
    ax[2].set_ylabel("x − contact\n(mm)")
    ax[2].set_xlabel("time (s)")
    for a in ax:
        a.grid(alpha=0.3)
    # fixed margins, not tight_layout (a third of the plot's time): the widest that tight_layout chose on the test
    # records (left 0.077-0.098, hspace 0.10-0.12), with room for a digit more
    fig.subplots_adjust(left=0.105, right=0.986, bottom=0.078, top=0.954, hspace=0.13)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_phases(plt, dg, path):
    p = dg.prepared
    fig, ax = plt.subplots(1, 2, figsize=(12, 4), gridspec_kw={"width_ratios": [1, 2.2]})
    names = [s["name"] for s in dg.phase_summary]
    vals = [s["rms_error_N"] for s in dg.phase_summary]
    ax[0].barh(range(len(names)), vals, color=[PHASE_COLORS[n] for n in names])
    ax[0].set_yticks(range(len(names)), [D.PHASE_LABELS[n] for n in names], fontsize=8)
    ax[0].invert_yaxis()
    ax[0].axvline(dg.noise_floor_N, color="k", ls="--", lw=1, label="noise floor")
    ax[0].set_xlabel("RMS error (N)")
    ax[0].legend(fontsize=8)
    ax[0].grid(alpha=0.3, axis="x")
    _, res = _series(dg)
    lab = p.labels
    step = max(1, p.n // 60000)
    for code, name in enumerate(D.PHASES):
        m = (lab == code)
        m[::step] &= True
        idx = np.flatnonzero(m)[::step]
        if len(idx):
            ax[1].plot(p.t[idx], res[idx], ".", ms=1.2, color=PHASE_COLORS[name], label=D.PHASE_LABELS[name])
    ax[1].axhline(0, color="k", lw=0.5)
    ax[1].set_xlabel("time (s)")
    ax[1].set_ylabel("error (N)")
    ax[1].legend(fontsize=7, markerscale=6, ncol=4, loc="upper right")
    ax[1].grid(alpha=0.3)
    fig.suptitle("where it fails: error per phase", fontsize=10)
    fig.subplots_adjust(left=0.105, right=0.982, bottom=0.146, top=0.878, wspace=0.2)   # as tight_layout's, fixed
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _binned(xv, yv, bins=30):
    ok = np.isfinite(xv) & np.isfinite(yv)
    xv, yv = xv[ok], yv[ok]
    if len(xv) < 10:
        return np.array([]), np.array([])
    edges = np.quantile(xv, np.linspace(0, 1, bins + 1))
    edges = np.unique(edges)
    k = np.clip(np.searchsorted(edges, xv, side="right") - 1, 0, len(edges) - 2)
    cnt = np.bincount(k, minlength=len(edges) - 1)
    s = np.bincount(k, weights=yv, minlength=len(edges) - 1)
    xm = np.bincount(k, weights=xv, minlength=len(edges) - 1)
    ok = cnt > 0
    return xm[ok] / cnt[ok], s[ok] / cnt[ok]


def _plot_residuals(plt, dg, path):
    p = dg.prepared
    i = p.contact_idx
    xe = p.x_e[i] * 1e3
    xd = p.xd[i] * 1e3
    r = dg.fit.residual
    step = max(1, len(i) // 20000)
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.3), sharey=True)
    for a, v, lab in ((ax[0], xe, "deflection x − contact position (mm)"), (ax[1], xd, "velocity ẋ (mm/s)")):
        a.plot(v[::step], r[::step], ".", ms=1.5, color="0.6", alpha=0.5, label="held-out residual")
        bx, by = _binned(v, r)
        a.plot(bx, by, "-", color="k", lw=2, label="residual, binned mean")
        for k, c in enumerate(dg.candidates[:3]):
            if c.contribution is None or c.reduction <= 0:
                continue
            cx, cy = _binned(v, c.contribution)
            a.plot(cx, cy, "--", lw=1.5, color=f"C{k}", label=f"{c.effect} would explain")
        a.axhline(0, color="k", lw=0.5)
        a.set_xlabel(lab)
        a.grid(alpha=0.3)
    ax[0].set_ylabel("measured − model (N)")
    ax[0].legend(fontsize=8)
    fig.suptitle("residual of the current model against the state (contact samples)", fontsize=10)
    fig.subplots_adjust(left=0.08, right=0.984, bottom=0.136, top=0.887, wspace=0.07)   # as tight_layout's, fixed
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_candidates(plt, dg, path):
    cs = dg.candidates
    fig, ax = plt.subplots(figsize=(11, 0.45 * max(len(cs), 3) + 1.4))
    if cs:
        names = [c.effect + ("" if c.plausible else " (implausible)") for c in cs]
        vals = [c.rms_error_N for c in cs]
        colors = ["C2" if c.effect == dg.recommendation else ("0.6" if c.plausible else "C3") for c in cs]
        ax.barh(range(len(cs)), vals, color=colors)
        ax.set_yticks(range(len(cs)), names, fontsize=8)
        ax.invert_yaxis()
    ax.axvline(dg.fit.rms_error_N, color="k", lw=1.5, label=f"current model {dg.fit.rms_error_N:.3g} N")
    ax.axvline(dg.noise_floor_N, color="C0", ls="--", lw=1, label=f"noise floor {dg.noise_floor_N:.3g} N")
    ax.axvline(1.2 * dg.noise_floor_N, color="C0", ls=":", lw=1, label="1.2 × noise floor")
    ax.set_xlabel("held-out RMS error with the effect added (N)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3, axis="x")
    ax.set_title("which effect is missing", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_add(plt, dg, path):
    fits = [dg.base_fit] + [s.after for s in dg.steps]
    labels = ["start"] + [f"+ {s.effect}" for s in dg.steps]
    names = [n for n in D.PHASES if all(n in f.phase_rms for f in fits)]
    fig, ax = plt.subplots(figsize=(11, 4))
    w = 0.8 / len(fits)
    for k, (f, lab) in enumerate(zip(fits, labels)):
        ax.bar(np.arange(len(names)) + k * w, [f.phase_rms[n] for n in names], w, label=f"{lab}: {f.rms_error_N:.3g} N")
    ax.set_xticks(np.arange(len(names)) + 0.4 - w / 2, [D.PHASE_LABELS[n] for n in names], fontsize=8)
    ax.axhline(dg.noise_floor_N, color="k", ls="--", lw=1, label="noise floor")
    ax.set_yscale("log")
    ax.set_ylabel("held-out RMS error (N)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    ax.set_title("--add: error per phase before and after", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _table(rows, head):
    h = "".join(f"<th>{html.escape(str(c))}</th>" for c in head)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{b}</table>"


def _fmt(v, unit="N"):
    return "—" if v is None or not math.isfinite(v) else f"{v:.4g} {unit}"


def write_report(dg: D.Diagnosis, out_dir, data_name: str = "") -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plt = _plt()
    p = dg.prepared
    _plot_compare(plt, dg, out / "compare.png")
    figs = ["compare.png"]
    if dg.largest_spans:
        s = dg.largest_spans[0]
        i0 = int(np.searchsorted(p.t, s["t0"] - 1.0))
        i1 = int(np.searchsorted(p.t, s["t1"] + 1.0))
        _plot_compare(plt, dg, out / "zoom.png", slice(i0, i1),
                      title=f"largest error: {s['t0']:.2f}–{s['t1']:.2f} s ({D.PHASE_LABELS[s['phase']]}), "
                            f"{s['rms_error_N']:.3g} N RMS")
        figs.append("zoom.png")
    _plot_phases(plt, dg, out / "phases.png")
    _plot_residuals(plt, dg, out / "residuals.png")
    _plot_candidates(plt, dg, out / "candidates.png")
    if dg.steps:
        _plot_add(plt, dg, out / "add.png")
    fit = dg.fit
    e = html.escape
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>teleop diagnose</title>",
        "<style>body{font-family:sans-serif;max-width:1150px;margin:1em auto;color:#222}"
        "table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 8px;font-size:90%}"
        "th{background:#eee}code{background:#f4f4f4;padding:1px 3px}.warn{color:#a40}.rec{background:#efe;"
        "padding:.5em;border:1px solid #9c9}img{max-width:100%}</style></head><body>",
        f"<h1>teleop diagnose: {e(str(data_name))}</h1>",
        f"<p>{p.n} samples at {1 / p.dt_s:.4g} Hz ({p.t[-1] - p.t[0]:.1f} s), {len(p.episodes)} contact episodes, "
        f"{len(p.contact_idx)} contact samples. Derivatives: {e(p.derivative_source)}. Force offset "
        f"{p.f_offset_N:.4g} N (tared). Noise floor {dg.noise_floor_N:.3g} N ({e(p.noise_floor_source)}).</p>",
    ]
    for n in p.notes:
        parts.append(f"<p class='warn'>note: {e(n)}</p>")
    parts.append(f"<div class='rec'><b>Recommendation:</b> {e(dg.recommendation_text)}</div>")
    if dg.steps:
        parts.append("<h2>--add: the error falls</h2>")
        parts.append(f"<p>start model: <code>{e(dg.base_fit.state.label())}</code>: {e(dg.base_fit.equation)}</p>")
        for s in dg.steps:
            rows = []
            for name in D.PHASES:
                if name in s.before.phase_rms and name in s.after.phase_rms:
                    rows.append([D.PHASE_LABELS[name], _fmt(s.before.phase_rms[name]), _fmt(s.after.phase_rms[name])])
            rows.append(["all contact (held out)", _fmt(s.before.rms_error_N), _fmt(s.after.rms_error_N)])
            parts.append(f"<h3>+ {e(s.candidate.spec)} ({e(s.candidate.variant)})</h3>")
            parts.append(_table(rows, ["phase", "before", "after"]))
            for note in s.candidate.notes:
                parts.append(f"<p>note: {e(note)}</p>")
        parts.append("<img src='add.png'>")
    parts += [
        "<h2>Compare</h2>",
        f"<p>Model <code>{e(fit.state.label())}</code>: <b>{e(fit.equation)}</b>"
        + (f" <span class='warn'>(implausible: {e(', '.join(fit.implausible))})</span>" if fit.implausible else "")
        + "</p>",
        f"<p>Held-out RMS error ({dg.folds} contiguous folds) {fit.rms_error_N:.4g} N; in-sample "
        f"{fit.fit_rms_error_N:.4g} N; normalised {100 * fit.nrmse:.2f} % of the measured contact-force range; "
        f"{fit.rms_error_N / dg.noise_floor_N:.2g}× the noise floor.</p>",
    ]
    parts += [f"<img src='{f}'>" for f in figs]
    parts.append("<h2>Where it fails</h2><ul>" + "".join(f"<li>{e(f)}</li>" for f in dg.findings) + "</ul>")
    parts.append(_table([[s["label"], f"{s['duration_s']:.2f} s", _fmt(s["rms_error_N"])] for s in dg.phase_summary],
                        ["phase", "time", "RMS error"]))
    if dg.largest_spans:
        parts.append("<p>Largest errors (100 ms windows):</p>")
        parts.append(_table([[f"{s['t0']:.3f}–{s['t1']:.3f} s", D.PHASE_LABELS[s["phase"]], _fmt(s["rms_error_N"])]
                             for s in dg.largest_spans], ["time", "phase", "RMS error"]))
    parts.append("<img src='phases.png'>")
    parts.append("<h2>Which effect is missing</h2>")
    parts.append("<p>Each candidate is added to the current model and the model refitted on the training folds; "
                 "the error is measured on the held-out fold (blocked cross-validation over time). Ties (not "
                 "significantly different) rank the simpler candidate first.</p>")
    rows = []
    for i, c in enumerate(dg.candidates, 1):
        par = ", ".join(f"{k} = {v:.4g} {c.units.get(k, '')}" for k, v in c.parameters.items())
        rows.append([i, c.effect, c.variant, _fmt(c.rms_error_N), f"{100 * c.reduction:.1f} %",
                     "yes" if c.plausible else "no: " + ", ".join(c.implausible), par, c.evidence_text,
                     "; ".join(c.notes)])
    parts.append(_table(rows, ["#", "effect", "variant", "held-out RMS", "reduction", "plausible", "parameters",
                               "evidence", "notes"]))
    for w in dg.indistinguishable:
        parts.append(f"<p class='warn'>⚠ {e(w.a)} and {e(w.b)} can't be told apart with this data (held-out "
                     f"{w.rms_a_N:.4g} vs {w.rms_b_N:.4g} N, effects correlated {w.correlation:.3f}): "
                     f"{e(w.advice)}.</p>")
    parts.append("<img src='candidates.png'><img src='residuals.png'>")
    parts.append("</body></html>")
    page = out / "index.html"
    page.write_text("\n".join(parts), encoding="utf-8")
    return page
