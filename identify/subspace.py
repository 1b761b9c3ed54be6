"""Subspace identification: N4SID and PO-MOESP state-space models from input-output data.

Both methods work on the block-Hankel matrix ``H`` of ``2 i`` block rows (``i`` = ``horizon``)
of the inputs and outputs through a small factor ``F`` (k x k, k = 2 i (n_u + n_y)) with
``F F^T = H H^T / j``: the LQ factorisation ``H = L Q^T`` of Van Overschee & De Moor
(*Subspace Identification for Linear Systems*, Kluwer 1996, Sec. 6.1) up to an orthogonal
factor, which no projection of row spaces sees. ``F`` is the symmetric square root of the Gram
matrix ``H H^T``, accumulated over blocks of columns (the covariance formulation: one
matrix product per block, no loop over samples; a Householder QR of the tall ``H^T`` is as
accurate but an order of magnitude slower on a loaded 2-core machine with threaded LAPACK).
Forming the Gram matrix squares the condition number: singular values of ``F`` below
``1e-7`` of the largest are treated as zero, which is exact for noise-free data and discards
nothing but noise otherwise. Every row space of the data is then ``F[rows] @ Q^T`` and
projections are products of these coefficient rows. Several experiments are combined by
stacking the columns of their Hankel matrices (summing their Gram matrices): each experiment
keeps its own initial state and no window spans two records.

Steps, with ``W_p = [U_p; Y_p]`` the past and ``U_f, Y_f`` the future block rows:

1. the weighted oblique projection ``O_i Pi_Uf^perp = (Y_f /_{U_f} W_p) Pi_Uf^perp`` and its
   SVD. N4SID's robust weighting (W1 = I, W2 = Pi_Uf^perp, Van Overschee & De Moor 1996,
   Fig. 4.8) and PO-MOESP (Verhaegen, Automatica 30, 1994: the SVD of ``L32``) give the same
   matrix (Van Overschee & De Moor, Automatica 31, 1995, the unifying theorem), so both
   methods report the same ``singular_values_``;
2. the order: given, or ``criterion="gap"`` (default): the n in 1..max_order with the largest
   ratio ``s_n / s_(n+1)`` of consecutive singular values; ``criterion="aic"``: the n of the
   smallest ``N log det(Sigma_e) + 2 (2 n n_y + n n_u + n_y n_u)`` over the one-step
   prediction errors of the models fitted at every order (it tends to overfit long records).
   On an integrating plant with a large output offset or drift the first singular value
   dominates and the gap criterion answers 1: give the order there;
3. ``A, C``: PO-MOESP from the shift invariance of the extended observability matrix
   ``Gamma_i = U_1 S_1^(1/2)`` (``C`` its first block row); N4SID by the least-squares state
   regression of the combined algorithm, ``[X_(i+1); Y_(i|i)] = [A; C] X_i + (.) U_f`` with the
   states from the orthogonal projections ``Z_i = Y_f / [W_p; U_f]`` (Van Overschee & De Moor
   1996, Sec. 4.3.2, as in their ``subid.m``);
4. the noise covariances ``Q, S, R`` from the residuals of the state regression with the
   fitted ``A, C`` (``Gamma_i`` recomputed from them), and the innovations gain ``K`` from the
   Kalman filter's Riccati equation (``K = S R^-1`` if the Riccati equation has no
   stabilising solution, recorded in ``settings["kalman"]``);
5. ``B, D`` and each experiment's initial state by linear least squares on the one-step
   prediction error of the innovations form with ``A, C, K`` held (the predictor is linear in
   them; with ``K = 0`` this is the simulation error). It is consistent whatever ``K`` is,
   since the input is independent of the noise, and efficient when ``K`` is right: with
   process noise the simulation-error fit alone is far noisier.

Channels are scaled to unit standard deviation inside the fit; offsets are not removed (an
integrator state absorbs a constant output; remove other offsets before fitting).

>>> import numpy as np, control
>>> rng = np.random.default_rng(0)
>>> true = control.ss([[0.9, 0.2], [-0.2, 0.9]], [[1.0], [0.0]], [[1.0, 0.5]], 0.0, 1.0)
>>> u = rng.standard_normal(2000)
>>> y = control.forced_response(true, U=u).outputs
>>> exp = Experiment.from_arrays(u, y, 1.0)
>>> est = Subspace(method="moesp", bootstrap=None).fit(exp)
>>> est.order_, np.round(np.sort_complex(np.linalg.eigvals(est.model_.sys.A)), 6).tolist()
(2, [(0.9-0.2j), (0.9+0.2j)])
"""

from __future__ import annotations

import math
from typing import Sequence

import control
import numpy as np
import scipy.linalg

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.models import LinearModel
from tlw.identify.threads import single_blas_thread

__all__ = ["Subspace"]

_NULL = 1e-14          # eigenvalues of the Hankel Gram matrix below this, relative, are zero
_RTOL = 1e-7           # so singular values of its factor below sqrt(_NULL) ~ 1e-7 are too
_BLOCK = 64            # block length of the lifted simulation


# ---------------------------------------------------------------------------- linear algebra
def _pinv(m: np.ndarray, tol: float | None = None) -> np.ndarray:
    """Pseudo-inverse cutting singular values below ``tol`` (absolute; default 1e-12 of the
    largest)."""
    u, s, vt = np.linalg.svd(m, full_matrices=False)
    cut = (1e-12 * s[0] if s.size else 0.0) if tol is None else tol
    r = int(np.sum(s > cut)) if s.size and s[0] > 0 else 0
    return vt[:r].T @ (u[:, :r].T / s[:r, None])


def _proj(x, b, tol):
    return x @ _pinv(b, tol) @ b


def _perp(x, b, tol):
    return x - _proj(x, b, tol)


def _hankel_gram(u: np.ndarray, y: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Row means ``mu`` (k,) and Gram matrix ``G_c`` (k, k) of the row-centred block-Hankel
    matrix ``H = [U_0|2i-1; Y_0|2i-1]`` of j columns, so that ``H H^T = G_c + j mu mu^T``;
    rows time-major: input block row t at ``t m + c``, output block row t at
    ``2 i m + t l + c``.

    Uses the Hankel structure: the entry of block rows t1 <= t2 = t1 + lag is a sum of
    ``z_c1(s) z_c2(s + lag)`` over a window of j samples, i.e. the whole lagged product sum
    less at most 2i terms at each end (O(N i) work instead of the O(N i^2) of ``H H^T``),
    on the signals less their means so that an offset does not swamp the precision."""
    w, m = 2 * i, u.shape[1]
    z = np.hstack([u, y])
    n_s, n_c = z.shape
    j = n_s - w + 1
    zbar = z.mean(axis=0)
    z = z - zbar
    g4 = np.empty((w, n_c, w, n_c))
    for lag in range(w):
        total = z[:n_s - lag].T @ z[lag:]
        edge = w - 1 - lag
        head = np.cumsum(np.concatenate([np.zeros((1, n_c, n_c)),
                                         z[:edge, :, None] * z[lag:lag + edge, None, :]]), axis=0)
        tail = np.cumsum(np.concatenate([np.zeros((1, n_c, n_c)),
                                         (z[n_s - lag - edge:n_s - lag, :, None]
                                          * z[n_s - edge:, None, :])[::-1]]), axis=0)
        t1 = np.arange(w - lag)
        block = total - head[t1] - tail[w - 1 - lag - t1]       # (w - lag, n_c, n_c)
        g4[t1, :, t1 + lag, :] = block
        g4[t1 + lag, :, t1, :] = block.transpose(0, 2, 1)
    csum = np.vstack([np.zeros(n_c), np.cumsum(z, axis=0)])
    r = (csum[j:j + w] - csum[:w]) / j                          # (w, n_c) window means
    order = np.concatenate([(np.arange(w)[:, None] * n_c + np.arange(m)).ravel(),
                            (np.arange(w)[:, None] * n_c + np.arange(m, n_c)).ravel()])
    gram = g4.reshape(w * n_c, w * n_c)[np.ix_(order, order)]
    rv = r.reshape(-1)[order]
    mu = rv + np.tile(zbar, w)[order]
    return mu, gram - j * np.outer(rv, rv), j


def _factor(gram: np.ndarray) -> np.ndarray:
    """F with F F^T = gram (symmetric square root by eigenvalues, the numerically null part of
    a rank-deficient gram, as noise-free data give, set to zero)."""
    lam, vec = np.linalg.eigh(0.5 * (gram + gram.T))
    lam[lam < _NULL * lam[-1]] = 0.0
    return vec * np.sqrt(lam)


def _markov(a, c, u):
    """Zero-state responses ``Y[t, :, k, j] = sum_(s<t) C A^(t-1-s) e_k u_j(s)`` (N, l, n, m)
    and free responses ``Y0[t] = C A^t`` (N, l, n), by blocks of ``_BLOCK`` samples (a lifted
    recursion: matrix products within a block, one n x n step per block)."""
    n_s, m = u.shape
    n, l = a.shape[0], c.shape[0]
    blk = max(1, min(_BLOCK, n_s))
    nb = -(-n_s // blk)
    ub = np.zeros((nb * blk, m))
    ub[:n_s] = u
    ub = ub.reshape(nb, blk, m)
    apow = np.empty((blk + 1, n, n))
    apow[0] = np.eye(n)
    for t in range(blk):
        apow[t + 1] = apow[t] @ a
    h = np.einsum("ij,tjk->tik", c, apow[:blk])                  # C A^tau, (blk, l, n)
    toe = np.zeros((blk, blk, l, n))
    for lag in range(1, blk):
        idx = np.arange(lag, blk)
        toe[idx, idx - lag] = h[lag - 1]
    inner = np.einsum("tsik,bsj->btikj", toe, ub, optimize=True)
    ends = np.einsum("sik,bsj->bikj", apow[blk - 1::-1][:blk], ub, optimize=True)
    xi = np.empty((nb, n, n, m))
    apb = np.empty((nb, n, n))
    xi[0] = 0.0
    apb[0] = np.eye(n)
    for b in range(1, nb):
        xi[b] = np.einsum("ij,jkm->ikm", apow[blk], xi[b - 1]) + ends[b - 1]
        apb[b] = apow[blk] @ apb[b - 1]
    resp = inner + np.einsum("tin,bnkj->btikj", h, xi, optimize=True)
    free = np.einsum("tin,bnk->btik", h, apb, optimize=True)
    return resp.reshape(nb * blk, l, n, m)[:n_s], free.reshape(nb * blk, l, n)[:n_s]


def _simulate(a, b, c, d, u, x0):
    resp, free = _markov(a, c, u)
    return np.einsum("tikj,kj->ti", resp, b) + u @ d.T + free @ x0


def _obs(a, c, i):
    rows = [c]
    for _ in range(i - 1):
        rows.append(rows[-1] @ a)
    return np.vstack(rows)


def _prediction_errors(a, b, c, d, k, exps, x0s):
    """One-step prediction errors of the innovations form, per experiment (n_e, l)."""
    ak, bk = a - k @ c, np.hstack([b - k @ d, k])
    dk = np.hstack([d, np.zeros((c.shape[0], c.shape[0]))])
    return [y - _simulate(ak, bk, c, dk, np.hstack([u, y]), x0) for (u, y), x0 in zip(exps, x0s)]


# ---------------------------------------------------------------------------- estimator
class Subspace:
    """Subspace state-space estimator (N4SID or PO-MOESP), MIMO, one or several experiments.

    Parameters
    ----------
    order : int, optional
        State dimension n; ``None`` selects it from the singular values (see ``criterion``).
    method : {"n4sid", "moesp"}
        How ``A, C`` come out of the subspace (module docstring, step 3).
    horizon : int, optional
        Block rows i of the past and the future; default ``max(10, 2 n_max)`` with ``n_max``
        the order or ``max_order``.
    max_order : int
        Largest order considered when ``order`` is None.
    criterion : {"gap", "aic"}
        Order selection when ``order`` is None (module docstring, step 2).
    feedthrough : bool
        Estimate ``D`` (True) or fix it at zero.
    bootstrap : {"bd", "full", None}
        Covariance of ``vec(A, B, C, D)`` (row-major, names ``A[r,c]`` ...):
        ``"bd"`` (default): a moving-block residual bootstrap (blocks of ``max(2 i, 50)``
        samples) of the B, D least-squares step with ``A, C`` held, ``n_bootstrap`` = 200
        replicates; the rows and columns of ``A`` and ``C`` are NaN (not estimated).
        ``"full"``: the whole fit repeated on ``n_bootstrap`` = 20 data sets simulated from the
        fitted innovations model with resampled innovations, each replicate transformed to
        the nominal state basis (``T = Gamma_i*^+ Gamma_i``); costs 20 fits.
        ``None``: no covariance.
    n_bootstrap : int, optional
        Replicates (defaults above).
    seed : int
        Seed of ``np.random.default_rng`` for the bootstrap.

    Attributes
    ----------
    model_ : LinearModel
        kind "ss": discrete ``control.StateSpace`` (dt = the data's sample time), ``K``, the
        parameters and covariance above, ``noise_variance`` the variance of the one-step
        prediction errors on the data.
    singular_values_ : ndarray (n_y i,)
        Singular values of the weighted projection (scaled channels).
    order_, horizon_ : int
    x0_ : list of ndarray (n,)
        Initial state of each experiment.
    """

    def __init__(self, order: int | None = None, *, method: str = "n4sid",
                 horizon: int | None = None, max_order: int = 10, criterion: str = "gap",
                 feedthrough: bool = True, bootstrap: str | None = "bd",
                 n_bootstrap: int | None = None, seed: int = 0) -> None:
        self.order = order
        self.method = method
        self.horizon = horizon
        self.max_order = max_order
        self.criterion = criterion
        self.feedthrough = feedthrough
        self.bootstrap = bootstrap
        self.n_bootstrap = n_bootstrap
        self.seed = seed

    # ------------------------------------------------------------------ validation
    def _settings(self, exps: list[Experiment]) -> tuple[int | None, int]:
        if self.method not in ("n4sid", "moesp"):
            raise IdentificationError(f"method: expected 'n4sid' or 'moesp', got {self.method!r}")
        if self.criterion not in ("gap", "aic"):
            raise IdentificationError(f"criterion: expected 'gap' or 'aic', got {self.criterion!r}")
        if self.bootstrap not in ("bd", "full", None):
            raise IdentificationError(f"bootstrap: expected 'bd', 'full' or None, got {self.bootstrap!r}")
        for name in ("order", "horizon", "n_bootstrap"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
                raise IdentificationError(f"{name}: expected None or an integer >= 1, got {v!r}")
        if isinstance(self.max_order, bool) or not isinstance(self.max_order, (int, np.integer)) \
                or self.max_order < 1:
            raise IdentificationError(f"max_order: expected an integer >= 1, got {self.max_order!r}")
        l = exps[0].y.shape[1]
        n_max = int(self.order or self.max_order)
        i = int(self.horizon) if self.horizon is not None else max(10, 2 * n_max)
        if l * (i - 1) < (n_max if self.order is not None else 1):
            raise IdentificationError(
                f"horizon: expected n_y (i - 1) >= order {n_max}, got i = {i} with {l} output(s)")
        k = 2 * i * (exps[0].u.shape[1] + l)
        cols = sum(e.n_samples - 2 * i + 1 for e in exps)
        short = [e.n_samples for e in exps if e.n_samples < 2 * i]
        if short or cols < 2 * k:
            raise IdentificationError(
                f"data: expected experiments of >= 2i = {2 * i} samples and >= {2 * k} Hankel "
                f"columns in all for horizon {i}, got lengths {[e.n_samples for e in exps]}")
        return (None if self.order is None else int(self.order)), i

    @staticmethod
    def _experiments(experiments) -> list[Experiment]:
        exps = [experiments] if isinstance(experiments, Experiment) else list(experiments)
        if not exps or not all(isinstance(e, Experiment) for e in exps):
            raise IdentificationError(f"experiments: expected an Experiment or a list of them, "
                                      f"got {type(experiments).__name__}")
        e0 = exps[0]
        for e in exps[1:]:
            if (e.input_names, e.output_names) != (e0.input_names, e0.output_names) \
                    or not np.isclose(e.dt_s, e0.dt_s, rtol=1e-9):
                raise IdentificationError(
                    f"{e.name or 'experiment'}: expected signals {e0.input_names} -> "
                    f"{e0.output_names} at {e0.dt_s} s like the first, got {e.input_names} -> "
                    f"{e.output_names} at {e.dt_s} s")
        return exps

    # ------------------------------------------------------------------ fit
    @single_blas_thread()     # small SVDs and products: threads only spin (identify/threads.py)
    def fit(self, experiments: Experiment | Sequence[Experiment]) -> "Subspace":
        """Fit on ``experiments``, one experiment or a list of them (same signals and sample
        time)."""
        exps = self._experiments(experiments)
        order, i = self._settings(exps)
        u_all = np.vstack([e.u for e in exps])
        y_all = np.vstack([e.y for e in exps])
        su, sy = u_all.std(axis=0), y_all.std(axis=0)
        flat = [n for n, s in zip(exps[0].input_names + exps[0].output_names, np.r_[su, sy])
                if not s > 0]
        if flat:
            raise IdentificationError(f"signals: expected varying inputs and outputs, got constant {flat}")
        data = [(e.u / su, e.y / sy) for e in exps]
        nominal = self._fit_scaled(data, order, i)
        self.singular_values_ = nominal["sv"]
        self.order_, self.horizon_ = nominal["n"], i
        a, b, c, d, k = nominal["abcdk"]
        # Back to physical units.
        b, c, d, k = b / su, c * sy[:, None], d * sy[:, None] / su, k / sy
        self.x0_ = [x.copy() for x in nominal["x0"]]
        errors = _prediction_errors(a, b, c, d, k, [(e.u, e.y) for e in exps], self.x0_)
        skip = min(2 * i, min(e.n_samples for e in exps) // 2)
        noise_var = np.vstack([err[skip:] for err in errors]).var(axis=0)
        cov = self._covariance(data, nominal, i, su, sy, errors)
        n, m, l = a.shape[0], b.shape[1], c.shape[0]
        names = tuple(f"{s}[{r},{q}]" for s, (rr, qq) in
                      (("A", (n, n)), ("B", (n, m)), ("C", (l, n)), ("D", (l, m)))
                      for r in range(rr) for q in range(qq))
        sys = control.ss(a, b, c, d, exps[0].dt_s, inputs=list(exps[0].input_names),
                         outputs=list(exps[0].output_names), name="subspace")
        self.model_ = LinearModel(
            kind="ss", sys=sys, dt_s=exps[0].dt_s, input_names=exps[0].input_names,
            output_names=exps[0].output_names, K=k,
            parameters=np.concatenate([a.ravel(), b.ravel(), c.ravel(), d.ravel()]),
            parameter_names=names, covariance=cov, noise_variance=noise_var,
            settings=dict(estimator="subspace", method=self.method, order=n, horizon=i,
                          criterion=None if self.order else self.criterion,
                          feedthrough=self.feedthrough, bootstrap=self.bootstrap,
                          n_bootstrap=nominal.get("n_boot"), seed=self.seed,
                          kalman=nominal["kalman"], n_experiments=len(exps)))
        return self

    def _fit_scaled(self, data, order, i):
        """The whole fit on scaled data [(u, y), ...]: dict of the results."""
        m, l = data[0][0].shape[1], data[0][1].shape[1]
        parts = [_hankel_gram(u, y, i) for u, y in data]
        cols = sum(j for _, _, j in parts)
        centred = _factor(sum(g for _, g, _ in parts) / cols)
        # F F^T = H H^T / j: the centred factor and one exact column per experiment's row
        # means (a large output offset would otherwise swamp the Gram matrix's precision).
        lq = np.hstack([centred] + [np.sqrt(j / cols) * mu[:, None] for mu, _, j in parts])
        tol = _RTOL * max(np.abs(centred).max(), 1e-300) * math.sqrt(centred.shape[0])
        ui = lambda t0, t1: np.arange(t0 * m, t1 * m)              # noqa: E731
        yi = lambda t0, t1: 2 * i * m + np.arange(t0 * l, t1 * l)  # noqa: E731
        rows = lambda *ix: lq[np.concatenate(ix)]                  # noqa: E731
        uf, yf = rows(ui(i, 2 * i)), rows(yi(i, 2 * i))
        sv_u = np.linalg.svd(rows(ui(0, 2 * i)), compute_uv=False)
        if sv_u[-1] <= 1e-8 * sv_u[0]:
            raise IdentificationError(
                f"inputs: expected persistent excitation of order 2i = {2 * i} (full-rank input "
                f"Hankel matrix), got condition {sv_u[0] / max(sv_u[-1], 1e-300):.1e}")
        wp = rows(ui(0, i), yi(0, i))
        pwp = _perp(wp, uf, tol)
        weighted = _perp(yf, uf, tol) @ _pinv(pwp, tol) @ pwp
        us, sv, _ = np.linalg.svd(weighted, full_matrices=False)
        # The state regression's projections (used by N4SID, and by both for Q, S, R).
        z_i = _proj(yf, np.vstack([wp, uf]), tol)
        z_ip = _proj(rows(yi(i + 1, 2 * i)),
                     np.vstack([rows(ui(0, i + 1), yi(0, i + 1)), rows(ui(i + 1, 2 * i))]), tol)
        ctx = dict(tol=tol, uf=uf, z_i=z_i, z_ip=z_ip, yii=rows(yi(i, i + 1)), us=us, sv=sv,
                   i=i, l=l)
        n_max = min(self.max_order, l * (i - 1))
        if order is not None:
            n = order
        elif self.criterion == "gap":
            s = sv[:n_max + 1] + 1e-300
            n = int(np.argmax(s[:-1] / s[1:])) + 1 if s.size > 1 else 1
        else:
            n = self._aic_order(data, ctx, n_max)
        res = self._system(data, ctx, n)
        res.update(sv=sv[:l * i].copy(), n=n)
        return res

    def _aic_order(self, data, ctx, n_max):
        best, best_n = np.inf, 1
        n_tot = sum(u.shape[0] for u, _ in data)
        m, l = data[0][0].shape[1], data[0][1].shape[1]
        for n in range(1, n_max + 1):
            try:
                with np.errstate(all="ignore"):      # unstable candidates are skipped
                    res = self._system(data, ctx, n)
                    err = np.vstack(_prediction_errors(*res["abcdk"], data, res["x0"]))
            except (np.linalg.LinAlgError, ValueError):
                continue
            if not np.all(np.isfinite(err)):
                continue
            sign, logdet = np.linalg.slogdet(np.atleast_2d(np.cov(err.T)))
            aic = n_tot * logdet + 2 * (2 * n * l + n * m + l * m)
            if sign > 0 and aic < best:
                best, best_n = aic, n
        return best_n

    def _system(self, data, ctx, n):
        """A, B, C, D, K and x0 of order n from the shared projections."""
        i, l = ctx["i"], ctx["l"]
        gam = ctx["us"][:, :n] * np.sqrt(ctx["sv"][:n])
        if self.method == "moesp":
            a = np.linalg.lstsq(gam[:-l], gam[l:], rcond=None)[0]
            c = gam[:l].copy()
        else:
            lhs = np.vstack([_pinv(gam[:-l]) @ ctx["z_ip"], ctx["yii"]])
            rhs = np.vstack([_pinv(gam) @ ctx["z_i"], ctx["uf"]])
            theta = lhs @ _pinv(rhs, ctx["tol"])
            a, c = theta[:n, :n], theta[n:, :n]
        # Noise covariances from the state regression with these A, C (Gamma_i recomputed).
        gam = _obs(a, c, i)
        x_i, x_ip = _pinv(gam) @ ctx["z_i"], _pinv(gam[:-l]) @ ctx["z_ip"]
        part = np.vstack([x_ip, ctx["yii"]]) - np.vstack([a, c]) @ x_i
        resid = _perp(part, ctx["uf"], ctx["tol"])
        cov = resid @ resid.T
        cov = 0.5 * (cov + cov.T)
        k, how = _kalman_gain(a, c, cov[:n, :n], cov[:n, n:], cov[n:, n:])
        b, d, x0s, _ = _bd_lstsq(a, c, k, data, self.feedthrough)
        return dict(abcdk=(a, b, c, d, k), x0=x0s, kalman=how)

    # ------------------------------------------------------------------ covariance
    def _covariance(self, data, nominal, i, su, sy, errors):
        if self.bootstrap is None:
            return None
        rng = np.random.default_rng(self.seed)
        a_s, b_s, c_s, d_s, k_s = nominal["abcdk"]
        n, m, l = a_s.shape[0], b_s.shape[1], c_s.shape[0]
        unscale = lambda a, b, c, d: np.concatenate(   # noqa: E731
            [a.ravel(), (b / su).ravel(), (c * sy[:, None]).ravel(), (d * sy[:, None] / su).ravel()])
        reps = []
        if self.bootstrap == "bd":
            n_boot = self.n_bootstrap or 200
            _, _, _, (phi_pinv, fitted, _, resid) = _bd_lstsq(a_s, c_s, k_s, data, self.feedthrough)
            theta_hat = phi_pinv @ fitted
            for start in range(0, n_boot, 25):          # 25 replicates per matrix product
                count = min(25, n_boot - start)
                r_star = np.hstack([_block_resample(rsd, max(2 * i, 50), rng, count)
                                    for rsd in resid])
                for theta in theta_hat + r_star @ phi_pinv.T:
                    b = theta[:n * m].reshape(n, m)
                    d = theta[n * m:n * m + l * m].reshape(l, m) if self.feedthrough else np.zeros((l, m))
                    reps.append(unscale(a_s, b, c_s, d))
            cov = np.cov(np.array(reps).T)
            fixed = np.r_[np.ones(n * n), np.zeros(n * m), np.ones(l * n), np.zeros(l * m)].astype(bool)
            cov[fixed, :] = np.nan
            cov[:, fixed] = np.nan
        else:
            n_boot = self.n_bootstrap or 20
            gam = _obs(a_s, c_s, i)
            innov = [err / sy for err in errors]
            pool = np.vstack([e[min(2 * i, e.shape[0] // 2):] for e in innov])
            sub = Subspace(n, method=self.method, horizon=i, feedthrough=self.feedthrough,
                           bootstrap=None)
            for _ in range(n_boot):
                fake = []
                for (u, _), x0 in zip(data, nominal["x0"]):
                    e_star = pool[rng.integers(0, pool.shape[0], u.shape[0])]
                    y_star = _simulate(a_s, np.hstack([b_s, k_s]), c_s,
                                       np.hstack([d_s, np.eye(l)]), np.hstack([u, e_star]), x0)
                    fake.append((u, y_star))
                try:
                    a, b, c, d, _ = sub._fit_scaled(fake, n, i)["abcdk"]
                except (np.linalg.LinAlgError, IdentificationError):
                    continue
                t = np.linalg.lstsq(_obs(a, c, i), gam, rcond=None)[0]
                ti = np.linalg.inv(t)
                reps.append(unscale(ti @ a @ t, ti @ b, c @ t, d))
            cov = np.cov(np.array(reps).T)
        nominal["n_boot"] = n_boot
        return cov


def _block_resample(r: np.ndarray, block: int, rng, count: int) -> np.ndarray:
    """``count`` moving-block bootstrap copies of a residual sequence (n, l), flattened
    row-major: (count, n l)."""
    n_s = r.shape[0]
    block = max(1, min(block, n_s // 5 or 1))
    starts = rng.integers(0, n_s - block + 1, (count, -(-n_s // block)))
    idx = (starts[:, :, None] + np.arange(block)).reshape(count, -1)[:, :n_s]
    return r[idx].reshape(count, -1)


def _bd_lstsq(a, c, k, data, feedthrough):
    """B, D and the experiments' initial states by linear least squares on the one-step
    prediction error of the innovations form with A, C, K held (with K = 0: the simulation
    error). The predictor ``x+ = (A - K C) x + (B - K D) u + K y``, ``y^ = C x + D u`` is linear
    in B, D and x0. Returns b, d, [x0, ...] and (pinv of the regressor, fitted part, known part,
    [prediction errors, ...])."""
    n, l, m = a.shape[0], c.shape[0], data[0][0].shape[1]
    n_e = len(data)
    n_bd = n * m + (l * m if feedthrough else 0)
    ak = a - k @ c
    blocks, targets, known = [], [], []
    for e, (u, y) in enumerate(data):
        resp, free = _markov(ak, c, u)
        n_s = u.shape[0]
        phi = np.zeros((n_s * l, n_bd + n * n_e))
        phi[:, :n * m] = resp.reshape(n_s * l, n * m)
        if feedthrough:
            direct = np.einsum("ab,tj->tabj", np.eye(l), u)
            phi[:, n * m:n_bd] = (direct - np.einsum("tikj,ka->tiaj", resp, k)).reshape(n_s * l, l * m)
        phi[:, n_bd + e * n:n_bd + (e + 1) * n] = free.reshape(n_s * l, n)
        blocks.append(phi)
        known.append(_simulate(ak, k, c, np.zeros((l, l)), y, np.zeros(n)).reshape(-1))
        targets.append(y.reshape(-1))
    phi, target, known = np.vstack(blocks), np.concatenate(targets), np.concatenate(known)
    if not (np.all(np.isfinite(phi)) and np.all(np.isfinite(known))):
        raise IdentificationError(f"A: expected a model whose predictor stays finite over the "
                                  f"data, got eigenvalues of A - K C up to "
                                  f"{np.abs(np.linalg.eigvals(ak)).max():.3g}")
    scale = np.linalg.norm(phi, axis=0)
    scale[scale == 0] = 1.0
    phi_pinv = np.linalg.pinv(phi / scale) / scale[:, None]
    theta = phi_pinv @ (target - known)
    fitted = phi @ theta
    b = theta[:n * m].reshape(n, m)
    d = theta[n * m:n_bd].reshape(l, m) if feedthrough else np.zeros((l, m))
    x0s = [theta[n_bd + e * n:n_bd + (e + 1) * n] for e in range(n_e)]
    resid, start = [], 0
    for u, y in data:
        stop = start + y.size
        resid.append((target[start:stop] - known[start:stop] - fitted[start:stop]).reshape(y.shape))
        start = stop
    return b, d, x0s, (phi_pinv, fitted, known, resid)


def _kalman_gain(a, c, q, s, r):
    """Steady-state Kalman gain of x+ = A x + w, y = C x + v with cov [[Q, S], [S', R]]
    (scaled data, unit output variance), and how it was found."""
    n, l = a.shape[0], c.shape[0]
    if np.trace(r) / l < 1e-13:                  # rounding-level noise only: output error
        return np.zeros((n, l)), "zero (noise-free data)"
    stable = lambda k: np.all(np.isfinite(k)) and np.max(np.abs(np.linalg.eigvals(a - k @ c))) < 1.0  # noqa: E731
    try:
        p = scipy.linalg.solve_discrete_are(a.T, c.T, q, r, s=s)
        k = (a @ p @ c.T + s) @ np.linalg.inv(c @ p @ c.T + r)
        if stable(k):
            return k, "riccati"
    except (np.linalg.LinAlgError, ValueError):
        pass
    k = s @ np.linalg.inv(r)
    if stable(k):
        return k, "S R^-1 (Riccati failed)"
    return np.zeros((n, l)), "zero (no stabilising gain)"
