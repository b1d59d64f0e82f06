"""Preparing a record: tare, one-sample spikes, contact episodes and their edges, noise floor, phases."""

from __future__ import annotations

import math

import numpy as np

from .derivatives import odd_window, savgol, sg_matrix
from .records import FREE, GUARD, HOLD, IMPACT, LOAD, ONSET, RELEASE, REV, UNLOAD, Episode, Prepared

__all__ = ["prepare", "label_phases"]


def _runs(mask: np.ndarray):
    """Start and end (exclusive) indices of the True runs of a boolean array."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _robust_sigma(f: np.ndarray, dt: float) -> float:
    w = odd_window(0.021 / dt, 7)
    c0 = sg_matrix(w, 3)[0][w // 2]
    r = f - savgol(f, w, 3, 0)
    mad = np.median(np.abs(r - np.median(r)))
    return float(1.4826 * mad / math.sqrt(1.0 - c0))


def _detect_episodes(f_s, f0, sig_s, dt, th_on=8.0, th_low=2.0):
    d = f_s - f0
    starts, ends = _runs(d > th_low * sig_s)
    if len(starts) == 0:
        return [], []
    above = (d > th_on * sig_s).astype(np.int64)
    cs = np.concatenate([[0], np.cumsum(above)])
    touch = (cs[ends] - cs[starts]) > 0
    min_len = max(3, int(round(0.02 / dt)))
    long = touch & ((ends - starts) >= min_len)
    short = touch & ~long
    return (list(zip(starts[long].tolist(), ends[long].tolist())),
            list(zip(starts[short].tolist(), ends[short].tolist())))


_P_GRID = np.array([1.0, 1.25, 1.5, 2.0, 2.5, 3.0])


def _edge_sse(X, Y, xc):
    """For each contact point in ``xc`` and each p: SSE with a step (s ≥ 0, a > 0) and without (a > 0)."""
    D = X[None, :] - xc[:, None]                       # (grid, L)
    U = (D > 0).astype(float)
    Dp = np.maximum(D, 0.0)
    Syy = float(Y @ Y)
    Suu = U.sum(1)
    Suy = U @ Y
    step = np.full(len(xc), np.inf)
    none = np.full(len(xc), np.inf)
    for p in _P_GRID:
        W = Dp if p == 1.0 else Dp**p
        Sww = np.einsum("ij,ij->i", W, W)
        Suw = W.sum(1)
        Swy = W @ Y
        det = Suu * Sww - Suw * Suw
        with np.errstate(divide="ignore", invalid="ignore"):
            s_ = (Sww * Suy - Suw * Swy) / det
            a_ = (Suu * Swy - Suw * Suy) / det
            sse = Syy - s_ * Suy - a_ * Swy
            a0 = Swy / Sww
            sse0 = Syy - a0 * Swy
        step = np.minimum(step, np.where((s_ >= 0) & (a_ > 0) & np.isfinite(sse), sse, np.inf))
        none = np.minimum(none, np.where((a0 > 0) & np.isfinite(sse0), sse0, np.inf))
    return step, none


def _fit_edge(x, f, i_lo, i_hi, sigma, n_grid=48):
    """Where the force starts: fit f = [x > x_c]·(s + a·(x − x_c)^p) on samples [i_lo, i_hi).

    s ≥ 0 is a step at contact (damping, friction or inertia at the contact
    speed); the power law covers a linear spring (p = 1) and a soft rise
    (p > 1). Grid over x_c (coarse, then fine around the best) and p, (s, a)
    by least squares. The step is kept only when it lowers the squared error
    by more than 9 σ² (a 3 σ decision): near a soft contact the force is under
    the noise, and a spurious small step would otherwise buy a late contact
    point. Returns x_c, or None.

    For a soft (Hunt–Crossley) contact the start stays uncertain by a few
    tenths of a millimetre whatever one does with the force alone: a soft
    contact model refines the contact point of each episode against the whole
    loading curve (see ``Search._episode_shifts``).
    """
    X = x[i_lo:i_hi]
    Y = f[i_lo:i_hi]
    if len(X) < 8:
        return None
    lo, hi = float(X.min()), float(X.max())
    if not hi > lo:
        return None
    grid = np.linspace(lo, hi, n_grid)[:-1]
    h = grid[1] - grid[0] if len(grid) > 1 else hi - lo
    best = None
    for _ in range(2):
        step, none = _edge_sse(X, Y, grid)
        ks, kn = int(np.argmin(step)), int(np.argmin(none))
        use_step = np.isfinite(step[ks]) and step[ks] < none[kn] - 9.0 * sigma * sigma
        k = ks if use_step else kn
        if not (np.isfinite(step[ks]) or np.isfinite(none[kn])):
            return None
        best = float(grid[k])
        grid = np.linspace(max(lo, best - 1.5 * h), min(hi, best + 1.5 * h), 25)[:-1]
    return best


def _dilate(mask: np.ndarray, w: int) -> np.ndarray:
    """True within w samples of a True sample."""
    if not mask.any():
        return mask.copy()
    cs = np.concatenate([[0], np.cumsum(mask.astype(np.int64))])
    n = len(mask)
    i = np.arange(n)
    return (cs[np.minimum(i + w + 1, n)] - cs[np.maximum(i - w, 0)]) > 0


def _free_mask(n, episodes, guard):
    free = np.ones(n, dtype=bool)
    for i0, i1 in episodes:
        free[max(0, i0 - guard): min(n, i1 + guard)] = False
    return free


def _pooled_segment_std(f, free):
    """std of f over free samples after removing each free segment's mean (pooled, ddof per segment)."""
    s, e = _runs(free)
    lens = e - s
    ok = lens >= 10
    s, e, lens = s[ok], e[ok], lens[ok]
    if len(s) == 0:
        return None, 0.0
    mark = np.zeros(len(f) + 1, dtype=np.int64)
    np.add.at(mark, s, 1)
    np.add.at(mark, e, -1)
    idx = np.flatnonzero(np.cumsum(mark)[:-1] > 0)
    seg = np.repeat(np.arange(len(s)), lens)
    sums = np.bincount(seg, weights=f[idx], minlength=len(s))
    dev = f[idx] - (sums / lens)[seg]
    dof = int(lens.sum() - len(s))
    return float(math.sqrt(np.dot(dev, dev) / max(dof, 1))), float(sums.sum() / lens.sum())


def label_phases(xe, xd, f_s, episodes, dt, v_th):
    """Phase code per sample.

    Within each episode: *contact onset* until the (smoothed) force first
    reaches 15 % of the episode's peak, *release* from the last time it is
    above 15 % (each at least 10 ms and at most 100 ms); *velocity reversal*
    where ẋ goes from above +v_th to below −v_th (or back) within 250 ms,
    ±10 ms; otherwise *loading* (ẋ > v_th), *unloading* (ẋ < −v_th) or
    *hold*. Outside episodes: free motion (the caller marks the guard band and
    in-episode samples with x_e ≤ 0 as -1).
    """
    n = len(xe)
    lab = np.full(n, FREE, dtype=np.int8)
    cap = max(1, int(round(0.1 / dt)))
    least = max(1, int(round(0.01 / dt)))
    pad = max(1, int(round(0.01 / dt)))
    rev_gap = max(2, int(round(0.25 / dt)))
    for ep in episodes:
        i0, i1 = ep.i0, ep.i1
        seg_v = xd[i0:i1]
        seg_f = f_s[i0:i1]
        m = len(seg_v)
        lab_e = np.full(m, HOLD, dtype=np.int8)
        lab_e[seg_v > v_th] = LOAD
        lab_e[seg_v < -v_th] = UNLOAD
        # reversals: consecutive moving samples of opposite sign close in time
        sgn = np.where(seg_v > v_th, 1, np.where(seg_v < -v_th, -1, 0))
        mv = np.flatnonzero(sgn)
        if len(mv) > 1:
            flips = np.flatnonzero((sgn[mv[1:]] != sgn[mv[:-1]]) & ((mv[1:] - mv[:-1]) <= rev_gap))
            for k in flips:
                a = max(0, mv[k] - pad)
                b = min(m, mv[k + 1] + pad + 1)
                lab_e[a:b] = REV
        if m:
            above = np.flatnonzero(seg_f >= 0.15 * float(np.max(seg_f)))
            first = int(above[0]) if len(above) else m
            last = int(above[-1]) + 1 if len(above) else 0
            lab_e[: min(max(first, least), cap)] = ONSET
            lab_e[max(min(last, m - least), m - cap):] = RELEASE
        lab[i0:i1] = lab_e
    return lab


def sensor_drift(t, f, free, floor, min_s=0.1):
    """A drifting force-sensor bias, seen in free motion: None, or the bias at every sample.

    In free motion the sensor reads its bias and noise only. The means of the
    free-motion stretches (each at least 0.1 s) are compared with what the
    noise allows (long stretches in pieces of at most 0.5 s): a drift is a
    spread of those means with χ²/dof > 16 (each mean ~4 standard errors off)
    that is also at least the noise floor from end to end. The bias is then
    the piecewise-linear interpolation of the means at their mid-times (flat
    beyond the first and last).
    """
    s, e = _runs(free)
    dt = float(np.median(np.diff(t[:100]))) if len(t) > 1 else 1.0
    ok = (e - s) * dt >= min_s
    s, e = s[ok], e[ok]
    # long stretches in pieces of at most 0.5 s, so that the drift within one is followed too
    piece = max(1, int(round(0.5 / dt)))
    ss, ee = [], []
    for a, b in zip(s.tolist(), e.tolist()):
        k = max(1, int(round((b - a) / piece)))
        edges = np.linspace(a, b, k + 1).round().astype(int)
        ss += edges[:-1].tolist()
        ee += edges[1:].tolist()
    s, e = np.asarray(ss, dtype=np.int64), np.asarray(ee, dtype=np.int64)
    if len(s) < 3 or not floor > 0:
        return None
    cs = np.concatenate([[0.0], np.cumsum(f)])
    n_i = (e - s).astype(float)
    m_i = (cs[e] - cs[s]) / n_i
    tc = 0.5 * (t[s] + t[e - 1])
    mbar = float(np.sum(n_i * m_i) / np.sum(n_i))
    chi = float(np.sum(n_i * (m_i - mbar) ** 2) / floor ** 2) / (len(s) - 1)
    if chi <= 16.0 or float(np.ptp(m_i)) < floor:
        return None
    return np.interp(t, tc, m_i)


def impact_transients(f, episodes, dt, noise, cap_s=0.2, start_s=0.03, quiet_s=0.02):
    """Impact transients: ringing after the force step (a stiff contact with a mass behind it), and after
    any other jolt in contact (a sudden stop at the start of a hold, the start of a retraction).

    The force's high-pass part h = f − SG₂₁(f) (cubic Savitzky–Golay, 21 ms:
    everything above ~60 Hz) carries white sensor noise of σ_h = σ·√(1 − h₀)
    and, after a jolt, ringing at the contact's own frequency. Its envelope
    (RMS over 10 ms) is compared with σ_h: a stretch where it exceeds 3 σ_h is
    a transient when h changes sign at least 3 times among its samples beyond
    3 σ_h (ringing; a force step — friction reversing, a damper at contact —
    leaves one or two lobes and is a model effect, not a transient). It ends
    where the envelope stays under 1.5 σ_h for 20 ms (at most 200 ms); one that
    starts within 30 ms of a contact's start is that contact's impact and is
    counted from the start. A smooth model cannot follow ringing, so it is left
    out of the fit, of the held-out errors and of the thresholds, and reported
    on its own. Returns (mask, impact duration per episode in ms, RMS of h over
    all transients).
    """
    n = len(f)
    mask = np.zeros(n, dtype=bool)
    if not episodes or not noise > 0:
        return mask, [0.0] * len(episodes), 0.0
    w = odd_window(0.021 / dt, 7)
    h0 = float(sg_matrix(w, 3)[0][w // 2])
    hf = f - savgol(f, w, 3, 0)
    sig = noise * math.sqrt(max(1.0 - h0, 1e-6))
    r = max(3, int(round(0.01 / dt)))
    cs = np.concatenate([[0.0], np.cumsum(hf * hf)])
    i = np.arange(n)
    lo = np.maximum(i - r // 2, 0)
    hi = np.minimum(i + r - r // 2, n)
    env = np.sqrt((cs[hi] - cs[lo]) / np.maximum(hi - lo, 1))
    cap = max(1, int(round(cap_s / dt)))
    early = max(1, int(round(start_s / dt)))
    quiet = max(2, int(round(quiet_s / dt)))
    big = np.abs(hf) > 3.0 * sig
    sgn = np.sign(hf)
    durs = []
    for ep in episodes:
        seg_env = env[ep.i0:ep.i1]
        starts, ends = _runs(seg_env > 3.0 * sig)
        imp = 0.0
        last_end = -1
        for s0, e0 in zip(starts.tolist(), ends.tolist()):
            if s0 < last_end:
                continue
            a, b = ep.i0 + s0, ep.i0 + e0
            sb = sgn[a:b][big[a:b]]
            if len(sb) < 4 or int(np.sum(sb[1:] != sb[:-1])) < 3:
                continue
            low = (seg_env[s0:s0 + cap] < 1.5 * sig).astype(np.int64)
            run = np.convolve(low, np.ones(quiet, dtype=np.int64), mode="full")[quiet - 1:]
            ok = np.flatnonzero((run >= quiet) & (np.arange(len(low)) >= e0 - s0))
            end = s0 + (int(ok[0]) if len(ok) else len(low))
            begin = 0 if s0 < early else max(0, s0 - r // 2)
            mask[ep.i0 + begin:ep.i0 + end] = True
            last_end = end
            if begin == 0:
                imp = end * dt * 1e3
        durs.append(imp)
    rms = float(math.sqrt(np.mean(hf[mask] ** 2))) if mask.any() else 0.0
    return mask, durs, rms


def prepare(
    t,
    x,
    f,
    xd=None,
    xdd=None,
    contact_position_m: float | None = None,
    derivative_window_s: float = 0.041,
) -> Prepared:
    """Derivatives, tare, contact episodes, noise floor and phases for one record."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    f = np.asarray(f, dtype=float)
    n = len(t)
    notes: list[str] = []
    if n < 50:
        raise ValueError(f"only {n} samples: need at least 50")
    dts = np.diff(t)
    dt = float(np.median(dts))
    if not dt > 0:
        raise ValueError("time does not increase")
    jitter = float(np.max(np.abs(dts - dt)) / dt)
    if jitter > 0.05:
        tu = t[0] + np.arange(int(math.floor((t[-1] - t[0]) / dt)) + 1) * dt
        notes.append(f"sampling is irregular (steps deviate up to {jitter:.0%} from {dt * 1e3:.3g} ms): "
                     f"resampled to a uniform {dt * 1e3:.3g} ms grid by linear interpolation")
        x = np.interp(tu, t, x)
        f = np.interp(tu, t, f)
        xd = None if xd is None else np.interp(tu, t, np.asarray(xd, float))
        xdd = None if xdd is None else np.interp(tu, t, np.asarray(xdd, float))
        t = tu
        n = len(t)
    w = odd_window(derivative_window_s / dt, 7)
    if xd is None or xdd is None:
        xs = savgol(x, w, 3, 0, dt)
        xd_e = savgol(x, w, 3, 1, dt) if xd is None else np.asarray(xd, float)
        xdd_e = savgol(x, w, 3, 2, dt) if xdd is None else np.asarray(xdd, float)
        src = f"Savitzky–Golay, cubic, {w} samples ({w * dt * 1e3:.0f} ms), zero phase"
        if xd is not None:
            src = "ẋ from the data; ẍ by " + src
        elif xdd is not None:
            src = "ẍ from the data; ẋ by " + src
        x_use, xd, xdd = xs, xd_e, xdd_e
    else:
        x_use = x
        xd = np.asarray(xd, float)
        xdd = np.asarray(xdd, float)
        src = "ẋ and ẍ from the data"

    # --- force step detection (two passes: bias and noise from free motion refine the thresholds)
    sigma = _robust_sigma(f, dt)
    # one-sample force spikes (impacts: a momentum exchange no smooth model follows; sensor glitches) are
    # replaced by the local median for detection, and left out of fit and errors
    if n >= 5:
        med = np.median(np.lib.stride_tricks.sliding_window_view(np.pad(f, 2, mode="edge"), 5), axis=1)
        spike = np.abs(f - med) > 10.0 * sigma
    else:
        spike = np.zeros(n, dtype=bool)
    f_raw = f
    f = np.where(spike, med, f) if spike.any() else f
    wf = odd_window(0.021 / dt, 7)
    h0 = float(sg_matrix(wf, 3)[0][wf // 2])
    f_s = savgol(f, wf, 3, 0)
    q = float(np.quantile(f_s, 0.02))
    sig_s = max(sigma * math.sqrt(h0), 1e-12)
    f0 = float(np.median(f_s[f_s <= q + 6 * sig_s]))
    bias = np.full(n, f0)
    guard = max(1, int(round(0.05 / dt)))
    # a drifting bias can hide contacts or pass for one: a first look at it where the tool is retracted
    # (the lowest 15 % of positions), before any contact is found
    retracted = (x_use <= np.quantile(x_use, 0.15)) & ~_dilate(spike, guard)
    d0 = sensor_drift(t, f, retracted, sigma)
    if d0 is not None:
        bias = d0
    runs, short = [], []
    floor = None
    drift = None
    for it in range(4):
        runs, short = _detect_episodes(f_s, bias, sig_s, dt)
        free = _free_mask(n, runs + short, guard) & ~_dilate(spike, guard)
        sd, mean = _pooled_segment_std(f, free)
        if sd is None:
            break
        floor = sd
        drift = sensor_drift(t, f, free | (retracted if d0 is not None else False), sd)
        bias = np.full(n, mean) if drift is None else drift
        if it >= 1 and drift is None:
            break
    f0 = float(np.mean(bias))
    free = _free_mask(n, runs + short, guard) & ~_dilate(spike, guard)
    if floor is None or free.sum() < 20:
        floor = sigma
        fsrc = "high-pass residual of the force (no free-motion segment long enough)"
        notes.append("no free motion in the record: noise floor estimated from the force's high-pass residual")
    else:
        fsrc = f"free motion, {int(free.sum())} samples in {len(_runs(free)[0])} segments"
    if drift is not None:
        notes.append(f"sensor drift: the free-motion force level moves by {np.ptp(drift):.3g} N over the record "
                     f"({drift[0]:+.3g} N at the start, {drift[-1]:+.3g} N at the end; {np.ptp(drift) / floor:.0f}x "
                     "the noise floor): tared piecewise (linear between the free-motion stretches) before the "
                     "contacts were found — a sensor effect, not an effect of the object")
    ft = f - bias

    # --- episodes: refine both edges on the raw force, contact position at the onset
    w_pre = max(4, int(round(0.04 / dt)))
    w_post = max(8, int(round(0.06 / dt)))
    w_min = max(8, int(round(0.015 / dt)))
    refined = []
    for k, (i0, i1) in enumerate(runs):
        prev_end = runs[k - 1][1] if k else 0
        next_start = runs[k + 1][0] if k + 1 < len(runs) else n
        seg = f_s[i0:i1] - bias[i0:i1]
        up = np.flatnonzero(seg > 0.25 * float(seg.max()))
        lo = max(prev_end, i0 - w_pre)
        hi = min(i1, i0 + w_post, i0 + (int(up[0]) + 1 if len(up) else w_post))
        hi = min(i1, max(hi, i0 + (int(up[0]) if len(up) else 0) + w_min))   # a force step: see past it
        # keep the speed near its contact value, so that velocity terms act as a constant step
        v_on = float(xd[i0])
        dev = np.flatnonzero(np.abs(xd[i0:hi] - v_on) > 0.15 * abs(v_on))
        if len(dev):
            hi = max(min(hi, i0 + int(dev[0])), i0 + w_min)
        xc = _fit_edge(x_use, ft, lo, max(hi, lo + 8), floor or sigma)
        if xc is None:
            xc = float(x_use[i0])
        # an impact: the force step is a one-sample spike at the first touch, and the contact
        # position is where the tool was just before it (the paper's force step, literally)
        a0 = max(prev_end, i0 - w_pre)
        # a bounce (a contact too short to be an episode) just before: the first touch was there
        w_bounce = int(round(0.2 / dt))
        for (b0, b1) in short:
            if max(prev_end, i0 - w_bounce) <= b0 < i0:
                a0 = min(a0, max(prev_end, b0 - w_pre))
        sp = np.flatnonzero(spike[a0:i0 + w_min] & (f_raw[a0:i0 + w_min] - bias[a0:i0 + w_min] > 0))
        if len(sp) and a0 + int(sp[0]) > 0:
            xc = float(x[a0 + int(sp[0]) - 1])
        inside = np.flatnonzero(x_use[lo:hi] > xc)
        j0 = lo + int(inside[0]) if len(inside) else i0
        lo2 = max(i1 - w_post, i0 + (int(up[-1]) if len(up) else 0), j0 + 1)
        hi2 = min(next_start, i1 + w_pre)
        xr = _fit_edge(x_use, ft, lo2, hi2, floor or sigma) if hi2 - lo2 >= 8 else None
        if xr is not None:
            inside2 = np.flatnonzero(x_use[lo2:hi2] > xr)
            j1 = lo2 + int(inside2[-1]) + 1 if len(inside2) else i1
        else:
            j1 = i1
        if refined and (float(xd[i0]) <= 0.0 or (i0 - refined[-1][1]) * dt < 0.2):
            # a re-contact while retreating, or right after the last release (the object
            # catching up with the tool): the same object position as the episode before
            xc = refined[-1][2]
        if contact_position_m is not None:
            xc = float(contact_position_m)
        if j1 - j0 >= 3:
            refined.append((j0, j1, xc))
    episodes: list[Episode] = []
    xe = np.zeros(n)
    xc_s = np.zeros(n)
    for k, (i0, i1, xc) in enumerate(refined):
        lo = 0 if k == 0 else (refined[k - 1][1] + i0) // 2
        hi = n if k == len(refined) - 1 else (i1 + refined[k + 1][0]) // 2
        xe[lo:hi] = x_use[lo:hi] - xc
        xc_s[lo:hi] = xc
        depth = float(np.max(x_use[i0:i1]) - xc)
        episodes.append(Episode(i0, i1, float(t[i0]), float(t[i1 - 1]), xc, depth))
    if not refined:
        xc0 = float(contact_position_m) if contact_position_m is not None else 0.0
        xe[:] = x_use - xc0
        xc_s[:] = xc0
    in_ep = np.zeros(n, dtype=bool)
    ep_id = np.full(n, -1, dtype=np.int64)
    for k, ep in enumerate(episodes):
        in_ep[ep.i0:ep.i1] = True
        ep_id[ep.i0:ep.i1] = k
    impact, impact_ms, impact_rms = impact_transients(f, episodes, dt, float(floor))
    contact = in_ep & (xe > 0) & ~spike & ~impact
    cidx = np.flatnonzero(contact)
    spike_in = np.flatnonzero(spike & in_ep)
    if len(spike_in):
        ep_hit = len(set(ep_id[spike_in].tolist()))
        notes.append(f"{len(spike_in)} one-sample force spike{'s' if len(spike_in) > 1 else ''} in contact (up to "
                     f"{np.max(np.abs(f_raw[spike_in] - bias[spike_in])):.3g} N, "
                     f"in {ep_hit} of {len(episodes)} episodes; impacts at contact?): left out of the fit and the "
                     "error, a smooth model cannot follow them")
    if short:
        notes.append(f"{len(short)} contact{'s' if len(short) > 1 else ''} shorter than 20 ms (bounces?) left out of "
                     "the fit and of the noise floor")

    # --- phases
    if len(cidx):
        v_th = max(0.05 * float(np.quantile(np.abs(xd[cidx]), 0.99)), 1e-9)
    else:
        v_th = 1e-9
    labels = label_phases(xe, xd, f_s - bias, episodes, dt, v_th)
    labels[~free & ~in_ep] = GUARD
    labels[in_ep & ~contact] = GUARD
    labels[spike] = GUARD
    labels[impact & in_ep] = IMPACT
    hit = [d for d in impact_ms if d > 0]
    if impact.any():
        other = int(np.sum(impact & in_ep)) - int(round(sum(hit) * 1e-3 / dt))
        notes.append(f"impact transient: {np.median(hit) if hit else 0:.0f} ms per contact (median; in {len(hit)} of "
                     f"{len(episodes)} contacts), {impact_rms:.3g} N RMS of ringing"
                     + (f", and {other * dt:.2g} s of ringing after other jolts in contact" if other * dt >= 0.01 else "")
                     + " — not a model effect: left out of the fit, the errors and the thresholds")
    if contact_position_m is None and episodes:
        notes.append(f"{len(episodes)} contact episodes; contact positions from the force step, "
                     f"{min(e.contact_position_m for e in episodes) * 1e3:.3f} to "
                     f"{max(e.contact_position_m for e in episodes) * 1e3:.3f} mm")
    return Prepared(
        t=t, dt_s=dt, x=x_use, xd=xd, xdd=xdd, f=ft, f_offset_N=f0, noise_floor_N=float(floor),
        noise_floor_source=fsrc, episodes=episodes, x_e=xe, contact_idx=cidx, free_mask=free,
        labels=labels, derivative_source=src, notes=notes, contact_position_given=contact_position_m is not None,
        spike_idx=np.flatnonzero(spike), short_contacts=len(short), f_raw=f_raw - bias,
        _ep_of_contact=ep_id[cidx], impact_mask=impact, impact_ms=impact_ms, impact_rms_N=impact_rms,
    )
