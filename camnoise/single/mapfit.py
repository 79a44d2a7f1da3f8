"""The MAP problem of Liu et al. 2006, §4.2–4.3 (eqs. 9–13), and the fit it yields.

:class:`MAPProblem` evaluates and minimises the objective, vectorised over parameter
rows; :class:`MapFit` is the solved problem.  Whitened parameters: ``τ_c = τ̄ + B z_c``,
``B = W diag(sqrt(v))``, ``x = concat(z_0, ..., z_{C-1})``.  Units: normalized, [0, 1].
"""

from __future__ import annotations

import contextlib
import functools
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import log_ndtr
from threadpoolctl import ThreadpoolController

from camnoise._validate import check_choice
from camnoise.nlf import N_BINS
from camnoise.single.envelope import Envelope
from camnoise.single.options import RGB_SIMILARITY, EstimateOptions

__all__ = [
    "ENVELOPE_CLOSENESS", "LIKELIHOOD_METHODS", "LIKELIHOOD_SMOOTH_FRACTION",
    "LIKELIHOOD_TEXTURE_RANGE", "MAPProblem", "MapFit", "single_threaded_blas",
]

ENVELOPE_CLOSENESS = 0.1
"""s of eq. 9: the closeness width of an envelope point to the curve, in units of σ̂ (in
the mixture likelihood, a relative model-error floor, ``e = σ̂ √(1/(2k) + s²)``)."""

LIKELIHOOD_SMOOTH_FRACTION = 0.9
"""w of the mixture likelihood: the weight of "this envelope point is on the curve"."""

LIKELIHOOD_TEXTURE_RANGE = 1.0
"""R of the mixture likelihood: a textured point lies up to R · σ̂ above the curve."""

_DEFAULT_RGB_SIMILARITY = RGB_SIMILARITY
LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)


@functools.lru_cache(maxsize=1)
def _controller() -> ThreadpoolController:
    return ThreadpoolController()


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Limit BLAS to one thread inside the block (matrices this small lose on thread hand-offs).

    Examples
    --------
    >>> import numpy as np
    >>> with single_threaded_blas():
    ...     float(np.ones((2, 2)) @ np.ones(2) @ np.ones(2))
    4.0
    """
    with _controller().limit(limits=1, user_api="blas"):
        yield


def interp_matrix(intensity: np.ndarray, n_bins: int = N_BINS) -> np.ndarray:
    """Dense linear-interpolation weights (n, n_bins) from the bin grid to ``intensity``."""
    x = np.clip(np.asarray(intensity, dtype=np.float64), 0.5 / n_bins, 1 - 0.5 / n_bins)
    pos = x * n_bins - 0.5
    i0 = np.clip(np.floor(pos).astype(np.int64), 0, n_bins - 2)
    t = pos - i0
    E = np.zeros((x.size, n_bins))
    rows = np.arange(x.size)
    E[rows, i0] = 1.0 - t
    E[rows, i0 + 1] += t
    return E


def mills_ratio(u: np.ndarray, log_cdf: np.ndarray, half_u2: np.ndarray) -> np.ndarray:
    """Return φ(u) / Φ(u) from ``log Φ(u)`` and ``u²/2``, stable for very negative u.

    Below u = −8 the direct form cancels two huge numbers; the asymptotic series
    ``−u / (1 − 1/u² + 3/u⁴ − 15/u⁶)`` is exact to double precision there.
    """
    far = u < -8.0
    out = np.zeros_like(u)
    np.exp(-half_u2 - LOG_SQRT_2PI - log_cdf, out=out, where=~far)
    if not far.any():
        return out
    uf = u[far]
    i2 = 1.0 / (uf * uf)
    out[far] = -uf / (1.0 - i2 + 3.0 * i2 * i2 - 15.0 * i2 * i2 * i2)
    return out


def as_rows(X: Any) -> np.ndarray:
    """Parameter vectors as float rows, shape (n, C·m) (one vector becomes one row)."""
    return np.atleast_2d(np.asarray(X, dtype=np.float64))


@dataclass(frozen=True)
class _Pieces:
    """What both likelihoods share: τ, ``u = (σ̂ − τ)/e``, u²/2, log Φ(u) and φ/Φ(u)."""

    tau: np.ndarray
    u: np.ndarray
    half_u2: np.ndarray
    lphi: np.ndarray
    mills: np.ndarray


def _point_liu2006(p: MAPProblem, q: _Pieces, second: bool) -> tuple[np.ndarray, ...]:
    """Eq. 9: ``Φ(√(2k)(σ̂−τ)/σ̂) · N(τ; σ̂, (sσ̂)²)``, its log and derivatives in τ."""
    sig, e = p.env_sigma, p._e
    s_abs = p.envelope_closeness * sig
    ll = q.lphi - 0.5 * ((q.tau - sig) / s_abs) ** 2
    d = -q.mills / e - (q.tau - sig) / s_abs**2
    if second:
        # d²/dτ² log Φ(u) = −M (u + M) / e², M the Mills ratio φ/Φ
        return ll, d, -q.mills * (q.u + q.mills) / (e * e) - 1.0 / s_abs**2
    return ll, d


def _point_mixture(p: MAPProblem, q: _Pieces, second: bool) -> tuple[np.ndarray, ...]:
    """Smooth (σ̂ ~ N(τ, e²), weight w) or textured (σ̂ = τ + excess, uniform on [0, Rσ̂])."""
    e = p._e
    la = p._la0 - q.half_u2
    lb = p._lb0 + q.lphi
    ll = np.logaddexp(la, lb)
    pa = np.exp(la - ll)
    pb = 1.0 - pa
    # d la/dτ = u/e ; d lb/dτ = -(φ/Φ)(u)/e
    d = (pa * q.u - pb * q.mills) / e
    if second:
        # In u: la'' = −1, lb'' = −M (u + M); the mixture adds pa pb (la' − lb')².
        um = q.u + q.mills
        return ll, d, (pa * pb * um * um - pa - pb * q.mills * um) / (e * e)
    return ll, d


@dataclass(frozen=True)
class Likelihood:
    """An envelope likelihood: the error width ``e(σ̂, k, s)`` of a point and its log-likelihood."""

    width: Callable[[np.ndarray, np.ndarray, float], np.ndarray]
    point: Callable[[MAPProblem, _Pieces, bool], tuple[np.ndarray, ...]]


LIKELIHOOD_METHODS: dict[str, Likelihood] = {
    "mixture": Likelihood(lambda sig, k, s: sig * np.sqrt(1.0 / (2.0 * k) + s**2),
                          _point_mixture),
    "liu2006": Likelihood(lambda sig, k, s: sig / np.sqrt(2.0 * k), _point_liu2006),
}
"""The envelope likelihoods of ``EstimateOptions.likelihood``, by name."""


@dataclass(frozen=True, eq=False)
class MAPProblem:
    """Negative log-posterior of eqs. 9–13 over whitened prior coefficients.

    ``mean`` (256,) and ``basis`` (256, m) are τ̄ and B; ``env_*`` (n,) the envelope
    points; ``likelihood`` one of :data:`LIKELIHOOD_METHODS` (s, w, R); ``rgb_similarity``
    (γ1, γ2) of eq. 12; ``prior_weight`` multiplies ``½‖z‖²``; ``A z_c + b >= 0`` the
    constraints, which ``origin`` (C·m,) satisfies (default 0).
    """

    mean: np.ndarray
    basis: np.ndarray
    n_channels: int
    env_channel: np.ndarray
    env_intensity: np.ndarray
    env_sigma: np.ndarray
    env_k: np.ndarray
    likelihood: str = "mixture"
    envelope_closeness: float = ENVELOPE_CLOSENESS
    likelihood_smooth_fraction: float = LIKELIHOOD_SMOOTH_FRACTION
    likelihood_texture_range: float = LIKELIHOOD_TEXTURE_RANGE
    rgb_similarity: tuple[float, float] = _DEFAULT_RGB_SIMILARITY
    prior_weight: float = 1.0
    A: np.ndarray = field(default_factory=lambda: np.zeros((0, 1)))
    b: np.ndarray = field(default_factory=lambda: np.zeros(0))
    origin: np.ndarray | None = None
    # derived in __post_init__
    _a: np.ndarray = field(init=False, repr=False)
    _G: np.ndarray = field(init=False, repr=False)
    _Q: np.ndarray = field(init=False, repr=False)
    _e: np.ndarray = field(init=False, repr=False)
    _Gfull: np.ndarray = field(init=False, repr=False)
    _H: np.ndarray = field(init=False, repr=False)
    _la0: np.ndarray = field(init=False, repr=False)
    _lb0: np.ndarray = field(init=False, repr=False)
    _At: np.ndarray = field(init=False, repr=False)
    _buffers: dict[int, np.ndarray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        name = check_choice("likelihood", self.likelihood, LIKELIHOOD_METHODS)
        method = LIKELIHOOD_METHODS[name]
        sig = np.asarray(self.env_sigma, dtype=np.float64)
        if np.any(~np.isfinite(sig)) or np.any(sig <= 0):
            msg = "envelope σ̂ must be finite and > 0"
            raise ValueError(msg)
        put = object.__setattr__
        E = interp_matrix(self.env_intensity, self.mean.shape[0])
        put(self, "_a", E @ self.mean)
        put(self, "_G", E @ self.basis)
        n = self.mean.shape[0]
        # derivatives per unit intensity of the basis curves
        TB = np.diff(self.basis, n=1, axis=0) * n
        KB = np.diff(self.basis, n=2, axis=0) * (n * n)
        g1, g2 = self.rgb_similarity
        Q = g1 * (TB.T @ TB) / TB.shape[0] + g2 * (KB.T @ KB) / KB.shape[0]
        put(self, "_Q", Q)
        k = np.asarray(self.env_k, dtype=np.float64)
        e = method.width(sig, k, self.envelope_closeness)
        put(self, "_e", e)
        # The fast path of _value_grad: τ at the envelope points is one product
        # ``a + Gfull x`` (each point's row of G placed in its channel's block),
        # and prior + coupling together are the quadratic ``½ xᵀ H x``.
        C, m = self.n_channels, self.m
        ch = np.asarray(self.env_channel, dtype=np.int64)
        Gfull = np.zeros((len(ch), C * m))
        for c in range(C):
            Gfull[ch == c, c * m : (c + 1) * m] = self._G[ch == c]
        put(self, "_Gfull", Gfull)
        H = self.prior_weight * np.eye(C * m)
        if C > 1 and np.any(Q):
            # Hessian of C Σ zᵀQz − (Σz)ᵀQ(Σz): 2C (I ⊗ Q) − 2 (11ᵀ ⊗ Q)
            H = H + 2.0 * C * np.kron(np.eye(C), Q) - 2.0 * np.kron(np.ones((C, C)), Q)
        put(self, "_H", H)
        put(self, "_At", np.ascontiguousarray(np.asarray(self.A).T))
        put(self, "_buffers", {})
        w = self.likelihood_smooth_fraction
        put(self, "_la0", np.log(w) - LOG_SQRT_2PI - np.log(e))
        put(self, "_lb0", np.log1p(-w) - np.log(self.likelihood_texture_range * sig))

    @property
    def m(self) -> int:
        """Components per channel."""
        return int(self.basis.shape[1])

    @property
    def n_params(self) -> int:
        """Length of the parameter vector, ``C·m``."""
        return self.n_channels * self.m

    def curves(self, X: np.ndarray) -> np.ndarray:
        """Curves τ of shape (..., C, 256) for parameters of shape (..., C·m)."""
        Z = np.asarray(X, dtype=np.float64).reshape(*np.shape(X)[:-1], self.n_channels, self.m)
        return self.mean + Z @ self.basis.T

    def point_log_likelihood(
        self, tau: np.ndarray, *, second: bool = False
    ) -> tuple[np.ndarray, ...]:
        """Return the points' log-likelihood at curve values ``tau`` (..., n), and its derivative.

        With ``second`` also the second derivative in τ (for Newton's method).
        """
        # σ lives in [0, 1]; far outside (an optimizer's trial step) keep the
        # arithmetic finite rather than meaningful.
        tau = np.clip(tau, -10.0, 10.0)
        u = (self.env_sigma - tau) / self._e
        half_u2 = 0.5 * u * u
        lphi = log_ndtr(u)
        pieces = _Pieces(tau, u, half_u2, lphi, mills_ratio(u, lphi, half_u2))
        return LIKELIHOOD_METHODS[self.likelihood].point(self, pieces, second)

    def _value_grad(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = np.asarray(X, dtype=np.float64)
        # τ at envelope points: a_j + G_j · z_{c_j}
        tau = self._a + X @ self._Gfull.T
        ll, dll = self.point_log_likelihood(tau)
        HX = X @ self._H  # prior (½ w ‖z‖²) and RGB coupling (eq. 12) together
        val = np.sum(ll, axis=-1) - 0.5 * np.sum(X * HX, axis=-1)
        g = dll @ self._Gfull - HX
        return val, g

    def _hessian(self, x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Negative log-posterior, its gradient and its Hessian at one ``x``."""
        tau = self._a + self._Gfull @ x
        ll, dll, hll = self.point_log_likelihood(tau, second=True)
        Hx = self._H @ x
        val = float(0.5 * x @ Hx - np.sum(ll))
        g = Hx - self._Gfull.T @ dll
        Hn = self._H - (self._Gfull.T * hll) @ self._Gfull
        return val, g, Hn

    def constraint_matrix(self) -> tuple[np.ndarray, np.ndarray]:
        """Block-diagonal constraints on the full vector: ``A_full x + b_full >= 0``."""
        C, m = self.n_channels, self.m
        nc = self.A.shape[0]
        A_full = np.zeros((C * nc, C * m))
        for c in range(C):
            A_full[c * nc : (c + 1) * nc, c * m : (c + 1) * m] = self.A
        return A_full, np.tile(self.b, C)

    def feasible(self, X: np.ndarray, *, tol: float = 0.0) -> np.ndarray:
        """Return, per row of X (..., C·m), whether every ``A z_c + b >= -tol`` holds (eq. 13)."""
        X = np.asarray(X, dtype=np.float64)
        lead = X.shape[:-1]
        m, C = self.m, self.n_channels
        if self.A.shape[0] == 0 or self.A.shape[1] != m:
            return np.ones(lead, dtype=bool)
        rows = int(np.prod(lead, dtype=np.int64)) * C
        # One 2-D product into a reused buffer: fresh megabyte-sized temporaries cost
        # more in page faults than the product itself (the sampler calls this often).
        buf = self._buffers.get(rows)
        if buf is None:
            buf = self._buffers[rows] = np.empty((rows, self.A.shape[0]))
        np.matmul(X.reshape(rows, m), self._At, out=buf)
        np.add(buf, self.b, out=buf)
        return (buf.min(axis=1) >= -tol).reshape(*lead, C).all(axis=-1)

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        """Envelope log-likelihood (n,) of parameters X (n, C·m); constraints not applied."""
        X = as_rows(X)
        tau = self._a + X @ self._Gfull.T
        return np.sum(self.point_log_likelihood(tau)[0], axis=1)

    def log_prior(self, X: np.ndarray) -> np.ndarray:
        """Log prior (eq. 11, weighted) plus the RGB similarity (eq. 12): ``-½ xᵀ H x``, (n,)."""
        X = as_rows(X)
        return -0.5 * np.sum((X @ self._H) * X, axis=1)

    def objective(self, x: np.ndarray) -> float:
        """Negative log-posterior of one parameter vector (constraints not applied)."""
        return float(-self._value_grad(x)[0])

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """Analytic gradient of :meth:`objective`."""
        return -self._value_grad(x)[1]

    def initial(self) -> np.ndarray:
        """Return a start: the regularised least-squares fit of the curves to the envelope."""
        w = 1.0 / (self.envelope_closeness * self.env_sigma) ** 2
        Gw = self._Gfull * w[:, None]
        H = self._H + Gw.T @ self._Gfull  # prior + RGB coupling + the data's curvature
        rhs = Gw.T @ (self.env_sigma - self._a)
        try:
            return np.linalg.solve(H, rhs)
        except np.linalg.LinAlgError:
            return np.zeros(self.n_params)

    def solve(
        self, *, maxiter: int = 200, ftol: float = 1e-7, newton: bool = True,
    ) -> dict[str, Any]:
        """Minimise :meth:`objective` under the constraints; return the solution as a dict.

        Newton first when its unconstrained optimum is feasible, else a primal active-set
        method (:meth:`_active_set`) from a feasible start towards :attr:`origin`.  Keys:
        ``x``, ``success``, ``status``, ``message``, ``objective``, ``iterations``,
        ``n_evals``, ``time_s``, ``max_violation``, ``start``, ``n_constraints_used``, ``method``.
        """
        t0 = time.perf_counter()
        with single_threaded_blas():
            out = self._solve(maxiter, ftol, newton)
        out["time_s"] = time.perf_counter() - t0
        return out

    def _solve(self, maxiter: int, ftol: float, newton: bool) -> dict[str, Any]:
        start, how, nit, nfev = self.initial(), "least-squares", 0, 0
        A, b = self.constraint_matrix()
        if newton:  # usually no constraint is active at the optimum
            xn, conv, nit, nfev, _ = self._active_set(start, A[:0], b[:0], maxiter=60)
            if conv and np.all(np.isfinite(xn)) and bool(self.feasible(xn)):
                return {"x": xn, "success": True, "status": 0, "objective": self.objective(xn),
                        "message": "Newton: unconstrained optimum satisfies every constraint",
                        "iterations": nit, "n_evals": nfev, "n_constraints_used": 0,
                        "max_violation": 0.0, "start": how, "method": "newton"}
            if np.all(np.isfinite(xn)) and self.objective(xn) <= self.objective(start):
                start, how = xn, "newton"
        x, conv, it, ev, n_act = self._active_set(self._feasible_start(start, A, b), A, b,
                                                  maxiter=maxiter, tol=ftol * 1e-3)
        return {"x": x, "success": bool(conv), "status": 0 if conv else 1,
                "message": f"active set: {'a KKT point' if conv else 'stopped before one'}",
                "objective": self.objective(x), "iterations": nit + it, "n_evals": nfev + ev,
                "n_constraints_used": n_act, "start": how, "method": "active-set",
                "max_violation": float(max(0.0, -(A @ x + b).min())) if b.size else 0.0}

    def _feasible_start(self, x: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Move ``x`` towards :attr:`origin` until ``A x + b >= 0``.

        An origin that breaks a constraint (not one the estimator builds) is replaced by
        the point of largest least slack, up to 1e-6 (a linear programme).
        """
        o = np.zeros_like(x) if self.origin is None else np.asarray(self.origin, np.float64)
        if not A.shape[0]:
            return x
        r0 = A @ o + b
        if r0.min() < 0:
            from scipy.optimize import linprog

            lp = linprog(np.r_[np.zeros(x.size), -1.0], A_ub=np.c_[-A, np.ones(b.size)],
                         b_ub=b, bounds=[(None, None)] * x.size + [(None, 1e-6)])
            if lp.status == 0 and lp.x[-1] >= 0:
                o = lp.x[:-1]
                r0 = A @ o + b
        d = A @ (x - o)
        if not bool(np.any(r0 + d < 0)):
            return x
        neg = d < 0
        alpha = float(min(1.0, np.min(np.maximum(r0[neg], 0.0) / -d[neg])))
        return o + max(0.0, 0.999 * alpha) * (x - o)

    def _active_set(
        self, x: np.ndarray, A: np.ndarray, b: np.ndarray, *, maxiter: int = 200,
        tol: float = 1e-10,
    ) -> tuple[np.ndarray, bool, int, int, int]:
        """Minimise :meth:`objective` s.t. ``A x + b ≥ 0`` from a feasible ``x``.

        Damped Newton steps (Hessian eigenvalues floored: the mixture is not log-concave)
        in the null space of the active constraints, adding the first one crossed and
        releasing the most negative multiplier; converged when ``½ gᵀ p`` < ``tol`` and every
        multiplier is ≥ 0.  With no rows in ``A``, Newton's method.
        """
        f, g, Hn = self._hessian(x)
        n_eval = 1
        r = A @ x + b
        work: list[int] = [int(i) for i in np.flatnonzero(r <= 0.0)]
        for it in range(1, maxiter + 1):
            if not (np.isfinite(f) and np.all(np.isfinite(g)) and np.all(np.isfinite(Hn))):
                return x, False, it, n_eval, len(work)
            Z = None
            if work:  # null space of the active rows (dependent rows drop out by rank)
                _, sv, vt = np.linalg.svd(A[work], full_matrices=True)
                Z = vt[int(np.sum(sv > 1e-10 * max(float(sv[0]), 1e-300))):].T
            Hz, gz = (Hn, g) if Z is None else (Z.T @ Hn @ Z, Z.T @ g)
            p = np.zeros_like(x)
            if gz.size:
                Hz = 0.5 * (Hz + Hz.T)
                try:  # positive definite: the Newton step (a Cholesky test costs 1/7 of eigh)
                    np.linalg.cholesky(Hz)
                    p = -np.linalg.solve(Hz, gz)
                except np.linalg.LinAlgError:
                    try:
                        w, V = np.linalg.eigh(Hz)
                    except np.linalg.LinAlgError:
                        return x, False, it, n_eval, len(work)
                    w = np.maximum(np.abs(w), 1e-6 * float(max(w[-1], 1e-12)))
                    p = -(V @ ((V.T @ gz) / w))
                p = p if Z is None else Z @ p
            dec = -float(g @ p)
            if not np.isfinite(dec):
                return x, False, it, n_eval, len(work)
            if 0.5 * dec < tol:
                if not work:
                    return x, True, it, n_eval, 0
                lam = np.linalg.lstsq(A[work].T, g, rcond=None)[0]
                k = int(np.argmin(lam))
                if lam[k] >= -1e-12 * max(1.0, float(np.abs(lam).max())):
                    return x, True, it, n_eval, len(work)
                work.pop(k)
                continue
            # the longest step ≤ 1 keeping the inactive constraints, and the one it meets
            Ap = A @ p
            Ap[work] = 0.0  # p lies in the active rows' null space (to rounding)
            fall = np.flatnonzero(Ap < -1e-14 * max(float(np.abs(Ap).max(initial=0.0)), 1e-300))
            ratios = np.maximum(r[fall], 0.0) / -Ap[fall]
            j = int(np.argmin(ratios)) if fall.size else -1
            step, block = (float(ratios[j]), int(fall[j])) if j >= 0 and ratios[j] < 1 else (1, -1)
            t = step
            while True:
                xn = x + t * p
                fn = self.objective(xn)
                n_eval += 1
                if np.isfinite(fn) and fn <= f - 1e-4 * t * dec:
                    break
                t *= 0.5
                if t < 1e-12:
                    return x, False, it, n_eval, len(work)
            x = xn
            r = A @ x + b
            if t == step and block >= 0:
                work.append(block)
                r[block] = max(r[block], 0.0)
            f, g, Hn = self._hessian(x)
            n_eval += 1
        return x, False, maxiter, n_eval, len(work)


@dataclass(frozen=True, eq=False)
class MapFit:
    """The MAP fit of one image, kept on the estimate (not serialized) for the posterior to sample.

    ``x`` (C·m,) solves ``problem``, whose likelihood uses ``envelope``; each solved
    channel stands for ``channel_repeat`` output channels (3 for identical RGB channels).
    """

    problem: MAPProblem
    x: np.ndarray
    envelope: Envelope
    options: EstimateOptions
    channel_repeat: int = 1

    def __post_init__(self) -> None:
        x = np.array(self.x, dtype=np.float64, copy=True).reshape(-1)
        if x.shape != (self.problem.n_params,):
            msg = f"MapFit.x must have {self.problem.n_params} coefficients, got {x.shape}"
            raise ValueError(msg)
        x.flags.writeable = False
        object.__setattr__(self, "x", x)

    def curves(self) -> np.ndarray:
        """Return the MAP curves, shape (C_out, 256), clipped at 0, channels repeated."""
        tau = np.maximum(self.problem.curves(self.x), 0.0)
        return np.repeat(tau, self.channel_repeat, axis=0) if self.channel_repeat > 1 else tau
