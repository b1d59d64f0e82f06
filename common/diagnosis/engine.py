"""The fitting engine: contact samples, contiguous folds, per-fold Gram blocks, held-out CV, grid search."""

from __future__ import annotations

import math

import numpy as np

from .records import FREE, PHASES, ContactContext, ModelState, Prepared


class Engine:
    """Contact samples, folds, blocked statistics and column builders."""

    def __init__(self, prep: Prepared, folds: int = 5, blocks: int = 40, max_search: int = 10000):
        self.p = prep
        idx = prep.contact_idx
        self.idx = idx
        self.n = len(idx)
        self.y = prep.f[idx]
        self.K = max(2, min(folds, self.n // 20))
        edges = np.linspace(0, self.n, self.K + 1).round().astype(int)
        self.slices = [slice(edges[k], edges[k + 1]) for k in range(self.K)]
        self.fold = np.zeros(self.n, dtype=np.int64)
        for k, s in enumerate(self.slices):
            self.fold[s] = k
        b = max(4, min(blocks, self.n // 50))
        self.block_edges = np.linspace(0, self.n, b + 1).round().astype(int)
        self.phase = prep.labels[idx]
        self.phase_code = np.clip(self.phase, 0, len(PHASES) - 1).astype(np.int64)
        self.phase_count = np.bincount(self.phase_code, minlength=len(PHASES))
        self.xe = prep.x_e[idx]
        self.xd = prep.xd[idx]
        self.xdd = prep.xdd[idx]
        self.t = prep.t[idx]
        step = max(1, int(math.ceil(self.n / max_search)))
        self.sub = np.arange(0, self.n, step)
        self.sub_fold = self.fold[self.sub]
        self.sub_slices = []
        for k in range(self.K):
            w = np.flatnonzero(self.sub_fold == k)
            self.sub_slices.append(slice(int(w[0]), int(w[-1]) + 1) if len(w) else slice(0, 0))
        # per-episode onset times and deflection zero, for force_delay shifts
        self.ep_of = prep._ep_of_contact
        self.t_on = np.array([e.t_on_s for e in prep.episodes]) if prep.episodes else np.zeros(0)
        self.xc_ep = np.array([e.contact_position_m for e in prep.episodes]) if prep.episodes else np.zeros(0)
        self.frange = float(np.max(self.y) - np.min(self.y)) if self.n else 1.0
        self._ctx = None
        self._sub_arrays = None
        self._sub_delayed: dict = {}
        self.depth_scale = float(np.quantile(self.xe, 0.95)) if self.n else 1e-3

    # -- states -------------------------------------------------------------
    def state_arrays(self, st: ModelState, where: np.ndarray | None = None, delay: float | None = None,
                     shift: float | None = None, rest: bool | None = None):
        """(x_e, ẋ, ẍ) on contact samples (or a subset ``where`` of them) for a model state.

        ``rest``: the contact points are one rest position (a place, as a given contact position is), not the
        force steps; default: whether ``st`` has one. Under a delay d only force steps move (``_contact_points``)."""
        d = st.force_delay_s if delay is None else delay
        dl = st.contact_shift_m if shift is None else shift
        rest = st.rest_position_m is not None if rest is None else rest
        sel = slice(None) if where is None else where
        if isinstance(dl, np.ndarray):
            dl = dl[self.ep_of[sel]] if len(dl) else 0.0
        if where is self.sub:   # the searches' subset: its arrays taken once
            if self._sub_arrays is None:
                self._sub_arrays = (self.xe[self.sub], self.xd[self.sub], self.xdd[self.sub], self.t[self.sub],
                                    self.idx[self.sub])
            xe_s, xd_s, xdd_s, t_s, i_s = self._sub_arrays
            if d == 0.0:   # copies, as the indexing below makes: callers may write into them
                return xe_s + dl, xd_s.copy(), xdd_s.copy()
            if d not in self._sub_delayed:   # the delay searches ask for the same delays model after model
                if len(self._sub_delayed) >= self.SUB_DELAYED_MAX:
                    self._sub_delayed.clear()
                self._sub_delayed[d] = self._delayed(d, t_s, i_s)
            xs, xds, xdds = self._sub_delayed[d]
            return xs - self._contact_points(d, rest, self.ep_of[sel]) + dl, xds.copy(), xdds.copy()
        else:
            if d == 0.0:
                return self.xe[sel] + dl, self.xd[sel], self.xdd[sel]
            t_s, i_s = self.t[sel], self.idx[sel]
        xs, xds, xdds = self._delayed(d, t_s, i_s)
        return xs - self._contact_points(d, rest, self.ep_of[sel]) + dl, xds, xdds

    SUB_DELAYED_MAX = 256   # delays whose search-subset arrays are kept (3 arrays of ≤ max_search each)

    def _delayed(self, d, t_s, i_s):
        """(x, ẋ, ẍ) at t − d for the samples at times ``t_s`` (indices ``i_s``)."""
        p = self.p
        return interp_many(t_s - d, p.t, (p.x, p.xd, p.xdd),
                           guess=i_s - int(round(d / p.dt_s)) if p.dt_s > 0 else None)

    def _contact_points(self, d, rest, ep):
        """The contact point of each sample's episode (episodes ``ep``) under a delay d; ``rest``: the state's
        contact points are one rest position (its shifts are added by the caller)."""
        p = self.p
        if not len(self.t_on):
            return 0.0
        if p.contact_position_given or rest:
            # a given contact position, or one rest position, is a geometric fact: a late force step does not move
            # it (moved, x_e at the rest position would be off by the approach's motion over d, in each episode)
            return self.xc_ep[ep]
        # the force step came d late: the contact was where the tool was d earlier. The step's own position is
        # moved by the motion over d at the onset (not replaced by the position then: after a bounce the contact
        # position is the first touch's, before the episode's onset)
        return (self.xc_ep - np.interp(self.t_on, p.t, p.x) + np.interp(self.t_on - d, p.t, p.x))[ep]

    # -- columns ------------------------------------------------------------
    def context(self, m: int):
        """The contact context of the contact samples (m == n) or of the search subset (m == len(sub))."""
        if self._ctx is None:
            ep = self.ep_of if self.ep_of is not None else np.zeros(self.n, dtype=np.int64)
            t_on = self.t_on[ep] if len(self.t_on) else np.zeros(self.n)
            xc = self.xc_ep[ep] if len(self.xc_ep) else np.zeros(self.n)
            self._ctx = ContactContext(self.t, ep, t_on, self.t - t_on, xc)
        if m == self.n:
            return self._ctx
        if m == len(self.sub):
            return self._ctx.take(self.sub)
        return None

    def columns(self, term_list, xe, xd, xdd):
        q = sum(t.n_params for t in term_list)
        out = np.empty((len(xe), q))
        j = 0
        for t in term_list:
            ctx = self.context(len(xe)) if t.context else None
            out[:, j:j + t.n_params] = t.columns(xe, xd, xdd, ctx)
            j += t.n_params
        return out

    def columns_at_depth(self, term_list, base, xe, xd, xdd):
        """``columns(term_list, xe, xd, xdd)`` written into ``base``, the same columns at another x_e (the same
        ẋ, ẍ): only the terms that depend on x_e are built again (not ``depth_free``; a shift of the contact
        points leaves friction, damping, mass as they were)."""
        j = 0
        for t in term_list:
            if not t.depth_free:
                ctx = self.context(len(xe)) if t.context else None
                base[:, j:j + t.n_params] = t.columns(xe, xd, xdd, ctx)
            j += t.n_params
        return base

    # -- per-fold sums ------------------------------------------------------
    def grams(self, A, y, slices):
        K = len(slices)
        q = A.shape[1]
        G = np.empty((K, q, q))
        b = np.empty((K, q))
        yy = np.empty(K)
        for k, s in enumerate(slices):
            Ak = A[s]
            G[k] = Ak.T @ Ak
            b[k] = Ak.T @ y[s]
            yy[k] = y[s] @ y[s]
        return G, b, yy

    @staticmethod
    def solve(G, b):
        """Normal equations G θ = b, solved with the columns scaled to unit norm (x³ ~ 1e-6, ẍ ~ 1)."""
        q = len(b)
        if q == 0:
            return np.zeros(0)
        s = np.sqrt(np.abs(np.diag(G)))
        s[~(s > 0)] = 1.0
        Gs = G / np.outer(s, s)
        bs = b / s
        try:
            th = np.linalg.solve(Gs + 1e-12 * np.eye(q), bs)
        except np.linalg.LinAlgError:
            th = np.linalg.lstsq(Gs, bs, rcond=None)[0]
        return th / s

    @classmethod
    def solve_many(cls, G, b):
        """``solve`` for a stack of systems G[i] θ_i = b[i] at once (one LAPACK call)."""
        q = b.shape[1]
        if q == 0:
            return np.zeros_like(b)
        s = np.sqrt(np.abs(np.diagonal(G, axis1=1, axis2=2)))
        s = np.where(s > 0, s, 1.0)
        Gs = G / (s[:, :, None] * s[:, None, :])
        bs = b / s
        try:
            th = np.linalg.solve(Gs + 1e-12 * np.eye(q)[None], bs[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return np.stack([cls.solve(G[i], b[i]) for i in range(len(G))])
        return th / s

    def train_sse(self, G, b, yy, cols):
        """Training SSE of every fold (fit on the others) and of all data, for a column subset."""
        cols = np.asarray(cols)
        Gc = G[:, cols][:, :, cols]
        bc = b[:, cols]
        Gt, bt, yt = Gc.sum(0), bc.sum(0), yy.sum()
        GG = np.concatenate([Gt[None] - Gc, Gt[None]], axis=0)
        bb = np.concatenate([bt[None] - bc, bt[None]], axis=0)
        th = self.solve_many(GG, bb)
        return np.concatenate([yt - yy, [yt]]) - np.einsum("kq,kq->k", th, bb)

    def train_sse_many(self, As, y, slices, fixed=None, fixed_grams=None):
        """``train_sse`` of all columns for a stack of column blocks As (P, m, q) at once: per-fold Gram
        matrices with one batched product per fold, every fold's (and the all-data) system in one LAPACK call.
        ``fixed``: (m, p0) columns shared by every block, put before each block's own (``fixed_grams``: their
        per-fold Gram blocks, as that returns them, when the caller has them already)."""
        P, _, c = As.shape
        K = len(slices)
        p0 = 0 if fixed is None else fixed.shape[1]
        q = p0 + c
        G = np.empty((P, K, q, q))
        b = np.empty((P, K, q))
        yy = np.empty(K)
        F = (fixed_grams or self.fixed_grams(fixed, y, slices)) if p0 else None
        for k, s in enumerate(slices):
            Ak = As[:, s]
            if p0:   # the shared columns' own blocks once, their products with each block's columns
                G[:, k, :p0, :p0] = F[0][k]
                G[:, k, :p0, p0:] = np.matmul(fixed[s].T, Ak)
                G[:, k, p0:, :p0] = G[:, k, :p0, p0:].transpose(0, 2, 1)
                b[:, k, :p0] = F[1][k]
            G[:, k, p0:, p0:] = np.matmul(Ak.transpose(0, 2, 1), Ak)
            b[:, k, p0:] = np.matmul(y[s], Ak)
            yy[k] = y[s] @ y[s]
        Gt, bt, yt = G.sum(1), b.sum(1), yy.sum()
        GG = np.concatenate([Gt[:, None] - G, Gt[:, None]], axis=1)
        bb = np.concatenate([bt[:, None] - b, bt[:, None]], axis=1)
        th = self.solve_many(GG.reshape(-1, q, q), bb.reshape(-1, q)).reshape(P, K + 1, q)
        return np.concatenate([yt - yy, [yt]])[None] - np.einsum("pkq,pkq->pk", th, bb)

    @staticmethod
    def fixed_grams(fixed, y, slices):
        """Per-fold Gram blocks (K, p0, p0) and right-hand sides (K, p0) of shared columns ``fixed``."""
        return (np.stack([fixed[s].T @ fixed[s] for s in slices]), np.stack([y[s] @ fixed[s] for s in slices]))

    def cv(self, A, cols=None):
        """Held-out residuals (blocked K-fold) and the all-data fit, for columns ``cols`` of A."""
        if cols is not None:
            A = A[:, cols]
        G, b, yy = self.grams(A, self.y, self.slices)
        Gt, bt = G.sum(0), b.sum(0)
        res = np.empty(self.n)
        for k, sl in enumerate(self.slices):
            th = self.solve(Gt - G[k], bt - b[k])
            res[sl] = self.y[sl] - A[sl] @ th
        th_all = self.solve(Gt, bt)
        pred = A @ th_all
        return res, th_all, pred

    # -- statistics -----------------------------------------------------------
    def block_means(self, v):
        cs = np.concatenate([[0.0], np.cumsum(v)])
        e = self.block_edges
        return (cs[e[1:]] - cs[e[:-1]]) / np.maximum(e[1:] - e[:-1], 1)

    def paired_z(self, r_ref, r_new):
        """z of mean(r_ref² − r_new²) > 0 with a blocked standard error."""
        d = r_ref * r_ref - r_new * r_new
        bm = self.block_means(d)
        se = float(np.std(bm, ddof=1) / math.sqrt(len(bm)))
        m = float(np.mean(d))
        if se <= 0:
            return math.inf if m > 0 else (0.0 if m == 0 else -math.inf)
        return m / se

    def phase_rms(self, res):
        s = np.bincount(self.phase_code, weights=res * res, minlength=len(PHASES))
        return {name: float(math.sqrt(s[code] / self.phase_count[code]))
                for code, name in enumerate(PHASES) if code != FREE and self.phase_count[code]}


def _bracket(x, xp, guess):
    """``np.searchsorted(xp, x, side="right") − 1`` (the last j with xp[j] ≤ x, −1 if none), from a guess of it:
    a few steps of ±1 where the guess is off, a search for what is still off after them."""
    last = len(xp) - 1
    j = np.clip(guess, -1, last)
    for _ in range(3):
        high = (j >= 0) & (xp[np.clip(j, 0, last)] > x)
        low = (j < last) & (xp[np.clip(j + 1, 0, last)] <= x)
        if not (high.any() or low.any()):
            return j
        j = j - high + low
    high = (j >= 0) & (xp[np.clip(j, 0, last)] > x)
    low = (j < last) & (xp[np.clip(j + 1, 0, last)] <= x)
    off = high | low
    j[off] = np.searchsorted(xp, x[off], side="right") - 1
    return j


def interp_many(x, xp, fps, guess=None):
    """``[np.interp(x, xp, fp) for fp in fps]`` with one search of ``x`` in ``xp`` (numpy's formula, bit for bit:
    slope·(x − xp[j]) + fp[j]; x == xp[j] gives fp[j]; outside, the end values). ``guess``: the index of each x in
    xp, about (a shifted sample index on an even clock: then no binary search at all)."""
    last = len(xp) - 1
    if last < 1:
        return [np.interp(x, xp, fp) for fp in fps]
    j = np.searchsorted(xp, x, side="right") - 1 if guess is None else _bracket(x, xp, guess)
    jc = np.clip(j, 0, last - 1)
    dx = x - xp[jc]
    h = xp[jc + 1] - xp[jc]
    at = x == xp[jc]
    hi, lo = j >= last, j < 0
    out = []
    for fp in fps:
        f0 = fp[jc]
        with np.errstate(invalid="ignore"):   # inf − inf: handed to np.interp below
            r = (fp[jc + 1] - f0) / h * dx + f0
        r = np.where(at, f0, r)
        r[hi] = fp[last]
        r[lo] = fp[0]
        if np.isnan(r).any():   # numpy's fallbacks for infinite values: let it decide
            r = np.interp(x, xp, fp)
        out.append(r)
    return out


def soft_contact(names) -> bool:
    """A model whose force rises from zero slope at contact (no linear spring): contact points need refining."""
    names = set(names)
    return "hunt_crossley" in names and "stiffness" not in names


def is_tied(eng, a, b, noise: float) -> bool:
    """Held-out errors within noise of each other: not significantly different (blocked |z| < 2) and
    closer than a tenth of the noise floor (or 1 % of the error)."""
    d = abs(a.rms_error_N - b.rms_error_N)
    if d > max(0.1 * noise, 0.01 * min(a.rms_error_N, b.rms_error_N)):
        return False
    return abs(eng.paired_z(a.residual, b.residual)) < 2.0


def as_episode_array(shift, n_ep: int) -> np.ndarray:
    if isinstance(shift, np.ndarray):
        return shift
    return np.full(n_ep, float(shift))


def rms_of(v) -> float:
    return float(math.sqrt(np.mean(np.square(v)))) if len(v) else float("nan")


# ---------------------------------------------------------------------------
# nonlinear search (per fold, on training folds only)


class BatchSSE:
    """A grid search's ``evaluate`` from a column builder: ``columns_at(point) -> A`` (m, q), training SSE of
    all q columns per fold and for all data (``Engine.train_sse``), for many points at once. ``fixed``: columns
    that no point changes, put before each point's own (as ``np.hstack([fixed, columns_at(point)])``)."""

    CHUNK_BYTES = 32 << 20   # column blocks stacked at most this large

    def __init__(self, eng: Engine, columns_at, y, slices, fixed=None):
        self.eng, self.columns_at, self.y, self.slices = eng, columns_at, y, slices
        self.fixed = fixed
        self._fixed_grams = None if fixed is None else Engine.fixed_grams(fixed, y, slices)

    def __call__(self, point):
        return self.many([point])[0]

    def many(self, points):
        out = []
        first = self.columns_at(points[0])
        m, c = first.shape
        step = max(1, int(self.CHUNK_BYTES // max(8 * m * c, 1)))
        for i in range(0, len(points), step):
            pts = points[i:i + step]
            block = np.empty((len(pts), m, c))
            for k, pt in enumerate(pts):
                block[k] = first if i + k == 0 else self.columns_at(pt)
            out.append(self.eng.train_sse_many(block, self.y, self.slices, self.fixed, self._fixed_grams))
        return np.concatenate(out)


COARSE_MIN_POINTS = 11   # a 1-D grid this long or longer is first looked at every COARSE_STRIDE-th point
COARSE_STRIDE = 3


def coarse_argmin(values_at, n: int, stride: int = COARSE_STRIDE) -> int:
    """``argmin`` of ``values_at(all n indices)``, from fewer of them: every ``stride``-th index (and the last),
    then every index between the two around the coarse minimum (between it and its one neighbour at an end of
    the grid). That is the full grid's argmin wherever the curve has one minimum (falls, then rises, or only
    falls or rises): a point lower than the coarse minimum lies next to it. Where the coarse curve is not like
    that (a second local minimum, flat, not finite), the rest of the grid is evaluated too.
    ``values_at(idx) -> values[idx]``."""
    ci = np.unique(np.r_[np.arange(0, n, stride), n - 1])
    vals = np.full(n, np.nan)
    vals[ci] = values_at(ci)
    cv = vals[ci]
    ic = int(np.argmin(cv))
    inner = cv[1:-1]
    local = int(np.sum((inner < cv[:-2]) & (inner <= cv[2:]))) + int(cv[0] < cv[1]) + int(cv[-1] < cv[-2])
    flat = not (cv.max() - cv.min() > 1e-12 * abs(cv.max()))
    done = np.zeros(n, bool)
    done[ci] = True
    if local == 1 and not flat and len(ci) >= 3 and np.all(np.isfinite(cv)):
        win = np.arange(ci[ic - 1] + 1 if ic > 0 else 0, ci[ic + 1] if ic < len(ci) - 1 else n)
        win = win[~done[win]]
        if len(win):
            vals[win] = values_at(win)
            done[win] = True
        if np.all(np.isfinite(vals[win])):
            j = np.flatnonzero(done)
            return int(j[np.argmin(vals[j])])
    rest = np.flatnonzero(~done)
    if len(rest):
        vals[rest] = values_at(rest)
    return int(np.argmin(vals))


def grid_search(eng: Engine, evaluate, grids, refine_steps=7):
    """Minimise training SSE over a product grid, per fold and for all data.

    ``evaluate(point) -> array(K+1)`` of training SSEs (folds, then all data);
    a :class:`BatchSSE` evaluates the whole grid at once. Coarse grid → fine
    grid around the all-data minimum → per-fold argmin and parabolic
    refinement along each axis. Returns a list of K+1 points. Only the all-data
    minimum is read of the coarse grid: a long 1-D one is searched with
    :func:`coarse_argmin` (fewer points, the same minimum); a point is evaluated once.
    """
    dims = len(grids)
    seen: dict = {}   # point -> its SSEs: the fine grid's ends (and middle) are coarse points

    def run(gs):
        shape = tuple(len(g) for g in gs)
        pts = [tuple(g[i] for g, i in zip(gs, ii)) for ii in np.ndindex(*shape)]
        todo = list(dict.fromkeys(p for p in pts if p not in seen))
        if todo:
            vals = evaluate.many(todo) if isinstance(evaluate, BatchSSE) else [evaluate(pt) for pt in todo]
            seen.update(zip(todo, vals))
        return np.stack([seen[pt] for pt in pts]).reshape(shape + (eng.K + 1,))

    if dims == 1 and len(grids[0]) >= COARSE_MIN_POINTS:
        g0 = np.asarray(grids[0])
        best = (coarse_argmin(lambda idx: run([g0[idx]])[..., -1], len(g0)),)
    else:
        coarse = run(grids)
        best = np.unravel_index(np.argmin(coarse[..., -1]), coarse.shape[:-1])
    fine = []
    for d in range(dims):
        g = grids[d]
        i = best[d]
        lo = g[max(i - 1, 0)]
        hi = g[min(i + 1, len(g) - 1)]
        fine.append(np.linspace(lo, hi, refine_steps) if hi > lo else np.array([g[i]]))
    vals = run(fine)
    points = []
    for k in range(eng.K + 1):
        v = vals[..., k]
        ib = np.unravel_index(np.argmin(v), v.shape)
        pt = []
        for d in range(dims):
            g = fine[d]
            i = ib[d]
            if 0 < i < len(g) - 1:
                sl = list(ib)
                y = []
                for j in (i - 1, i, i + 1):
                    sl[d] = j
                    y.append(v[tuple(sl)])
                den = y[0] - 2 * y[1] + y[2]
                h = g[1] - g[0]
                off = 0.5 * (y[0] - y[2]) / den if den > 0 else 0.0
                pt.append(float(g[i] + max(-1.0, min(1.0, off)) * h))
            else:
                pt.append(float(g[i]))
        points.append(tuple(pt))
    return points

