"""The MAP problem of Liu et al. 2006, §4.2–4.3 (eqs. 9–13), and the fit it yields.

:class:`MAPProblem` holds everything the log-posterior needs: the lower-envelope
data per channel, the whitened prior basis, the RGB similarity matrices and the
linear inequality constraints (positivity and derivative bounds).  It offers

* :meth:`MAPProblem.log_likelihood`, :meth:`MAPProblem.log_prior` and
  :meth:`MAPProblem.feasible` — the envelope likelihood (eq. 9), the prior
  with the RGB similarity (eqs. 11–12) and the constraints (eq. 13), each
  vectorised over rows of parameters; :meth:`MAPProblem.logpost` combines
  them (``-inf`` outside the constraints, what ``emcee`` wants);
* :meth:`MAPProblem.objective` and :meth:`MAPProblem.gradient` — the scalar
  negative log-posterior and its analytic gradient (constraints not included);
* :meth:`MAPProblem.constraint_matrix` — ``A x + b >= 0`` for the optimizer;
* :meth:`MAPProblem.curves` — parameters to NLF curves of shape (..., C, 256);
* :meth:`MAPProblem.solve` — Newton's method first; when its unconstrained
  optimum violates a constraint, SLSQP from a regularised least-squares start.

:class:`MapFit` is the result of the estimator's MAP step: the problem as
solved, its coefficients, the envelope and the options.  The posterior
(:mod:`camnoise.single.posterior`) samples exactly this problem.

Parametrisation (whitening): channel c's curve is ``τ_c = τ̄ + B z_c`` with
``B = W diag(sqrt(v))`` (the first ``m`` prior components scaled by the square
root of their eigenvalues), so the prior term ``x_cᵀ Λ⁻¹ x_c`` of eq. 11 is
``‖z_c‖²`` and the Hessian of the objective is well conditioned.  The parameter
vector is ``x = concat(z_0, ..., z_{C-1})`` of length ``C·m``.

Units: intensities and σ in normalized units of full scale, [0, 1].

References
----------
C. Liu, W. T. Freeman, R. Szeliski and S. B. Kang, "Noise Estimation from a
Single Image", CVPR 2006, doi:10.1109/CVPR.2006.207.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import log_ndtr

from camnoise._validate import check_choice
from camnoise.single.envelope import Envelope
from camnoise.single.likelihood import LOG_SQRT_2PI, interp_matrix, mills_ratio
from camnoise.single.options import LIKELIHOODS, EstimateOptions
from camnoise.single.threads import single_threaded_blas

__all__ = ["MAPProblem", "MapFit"]

_DEFAULTS = EstimateOptions()


def as_rows(X: Any) -> np.ndarray:
    """Parameter vectors as float rows, shape (n, C·m) (one vector becomes one row)."""
    return np.atleast_2d(np.asarray(X, dtype=np.float64))


@dataclass(frozen=True, eq=False)
class MAPProblem:
    """Negative log-posterior of eqs. 9–13 over whitened prior coefficients.

    Attributes
    ----------
    mean : ndarray of shape (256,)
        Prior mean curve τ̄.
    basis : ndarray of shape (256, m)
        Whitened basis ``B = W diag(sqrt(v))``.
    n_channels : int
        Number of channels C.
    env_channel : ndarray of shape (n,), int
        Channel of each envelope point.
    env_intensity, env_sigma, env_k : ndarray of shape (n,)
        Envelope points: intensity, σ̂ (> 0) and effective sample count.
    likelihood : {"mixture", "liu2006"}
        ``"liu2006"`` is eq. 9: ``Φ(√(2k)(σ̂−τ)/σ̂) · N(τ; σ̂, (sσ̂)²)``.
        ``"mixture"``: a point is either smooth (σ̂ ~ N(τ, e²)) with
        probability ``w_smooth``, or textured (σ̂ = τ + excess, excess uniform
        on [0, R·σ̂], blurred by e), i.e. ``w·φ(u)/e + (1−w)·Φ(u)/(Rσ̂)`` with
        ``u = (σ̂−τ)/e`` and ``e = σ̂·sqrt(1/(2k) + s²)``.
    s : float
        Relative closeness width / model-error floor (units of σ̂).
    w_smooth, texture_range : float
        Mixture weight of the smooth component and R.
    gamma1, gamma2 : float
        RGB similarity weights on first / second derivatives (per unit
        intensity) of the channel differences, averaged over bins (eq. 12).
    prior_weight : float
        Multiplies ``½‖z‖²`` (1 is the Bayesian prior of eq. 11).
    A, b : ndarray of shape (n_con, m), (n_con,)
        Per-channel constraints ``A z_c + b >= 0`` (positivity, derivative
        bounds), applied to every channel.
    obs_mean, obs_basis : ndarray of shape (256,), (256, m), optional
        The curve *as the envelope measures it* (indexed by the noisy mean
        intensity of the segments): ``τ_obs = obs_mean + obs_basis z`` is what
        the likelihood compares with the envelope points, while
        :meth:`curves` (and the constraints) stay on the clean abscissa
        ``τ = mean + basis z``.  Default: the same as ``mean`` / ``basis``.
    """

    mean: np.ndarray
    basis: np.ndarray
    n_channels: int
    env_channel: np.ndarray
    env_intensity: np.ndarray
    env_sigma: np.ndarray
    env_k: np.ndarray
    likelihood: str = _DEFAULTS.likelihood
    s: float = _DEFAULTS.envelope_closeness
    w_smooth: float = _DEFAULTS.likelihood_smooth_fraction
    texture_range: float = _DEFAULTS.likelihood_texture_range
    gamma1: float = _DEFAULTS.rgb_similarity_slope
    gamma2: float = _DEFAULTS.rgb_similarity_curvature
    prior_weight: float = 1.0
    A: np.ndarray = field(default_factory=lambda: np.zeros((0, 1)))
    b: np.ndarray = field(default_factory=lambda: np.zeros(0))
    obs_mean: np.ndarray | None = None
    obs_basis: np.ndarray | None = None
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
        check_choice("likelihood", self.likelihood, LIKELIHOODS)
        sig = np.asarray(self.env_sigma, dtype=np.float64)
        if np.any(~np.isfinite(sig)) or np.any(sig <= 0):
            msg = "envelope σ̂ must be finite and > 0"
            raise ValueError(msg)
        E = interp_matrix(self.env_intensity, self.mean.shape[0])
        om = self.mean if self.obs_mean is None else np.asarray(self.obs_mean, dtype=np.float64)
        ob = self.basis if self.obs_basis is None else np.asarray(self.obs_basis, dtype=np.float64)
        if om.shape != np.shape(self.mean) or ob.shape != np.shape(self.basis):
            msg = "obs_mean / obs_basis must have the shapes of mean / basis"
            raise ValueError(msg)
        object.__setattr__(self, "_a", E @ om)
        object.__setattr__(self, "_G", E @ ob)
        n = self.mean.shape[0]
        # derivatives per unit intensity of the basis curves
        TB = np.diff(self.basis, n=1, axis=0) * n
        KB = np.diff(self.basis, n=2, axis=0) * (n * n)
        Q = self.gamma1 * (TB.T @ TB) / TB.shape[0] + self.gamma2 * (KB.T @ KB) / KB.shape[0]
        object.__setattr__(self, "_Q", Q)
        k = np.asarray(self.env_k, dtype=np.float64)
        if self.likelihood == "liu2006":
            e = sig / np.sqrt(2.0 * k)
        else:
            e = sig * np.sqrt(1.0 / (2.0 * k) + self.s**2)
        object.__setattr__(self, "_e", e)
        # The fast path of _value_grad: τ at the envelope points is one product
        # ``a + Gfull x`` (each point's row of G placed in its channel's block),
        # and prior + coupling together are the quadratic ``½ xᵀ H x``.
        C, m = self.n_channels, self.m
        ch = np.asarray(self.env_channel, dtype=np.int64)
        Gfull = np.zeros((len(ch), C * m))
        for c in range(C):
            Gfull[ch == c, c * m : (c + 1) * m] = self._G[ch == c]
        object.__setattr__(self, "_Gfull", Gfull)
        H = self.prior_weight * np.eye(C * m)
        if C > 1 and np.any(Q):
            # Hessian of C Σ zᵀQz − (Σz)ᵀQ(Σz): 2C (I ⊗ Q) − 2 (11ᵀ ⊗ Q)
            H = H + 2.0 * C * np.kron(np.eye(C), Q) - 2.0 * np.kron(np.ones((C, C)), Q)
        object.__setattr__(self, "_H", H)
        object.__setattr__(self, "_At", np.ascontiguousarray(np.asarray(self.A).T))
        object.__setattr__(self, "_buffers", {})
        w = self.w_smooth
        if self.likelihood == "mixture":
            object.__setattr__(self, "_la0", np.log(w) - LOG_SQRT_2PI - np.log(e))
            object.__setattr__(self, "_lb0", np.log1p(-w) - np.log(self.texture_range * sig))
        else:
            object.__setattr__(self, "_la0", np.zeros(0))
            object.__setattr__(self, "_lb0", np.zeros(0))

    # ------------------------------------------------------------------ shapes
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

    # ------------------------------------------------------------------ pieces
    def point_log_likelihood(
        self, tau: np.ndarray, *, second: bool = False
    ) -> tuple[np.ndarray, ...]:
        """Log-likelihood of each envelope point given the curve there, and its derivative.

        ``tau`` (shape (..., n)) is the curve at the n envelope points; returns
        the per-point log-likelihood (eq. 9 or the mixture) and its derivative
        with respect to τ, with ``second`` also the second derivative (for
        Newton's method).
        """
        sig, e = self.env_sigma, self._e
        # σ lives in [0, 1]; far outside (an optimizer's trial step) keep the
        # arithmetic finite rather than meaningful.
        tau = np.clip(tau, -10.0, 10.0)
        u = (sig - tau) / e
        half_u2 = 0.5 * u * u
        lphi = log_ndtr(u)
        mills = mills_ratio(u, lphi, half_u2)
        if self.likelihood == "liu2006":
            s_abs = self.s * sig
            ll = lphi - 0.5 * ((tau - sig) / s_abs) ** 2
            d = -mills / e - (tau - sig) / s_abs**2
            if second:
                # d²/dτ² log Φ(u) = −M (u + M) / e², M the Mills ratio φ/Φ
                return ll, d, -mills * (u + mills) / (e * e) - 1.0 / s_abs**2
            return ll, d
        la = self._la0 - half_u2
        lb = self._lb0 + lphi
        ll = np.logaddexp(la, lb)
        pa = np.exp(la - ll)
        pb = 1.0 - pa
        # d la/dτ = u/e ; d lb/dτ = -(φ/Φ)(u)/e
        d = (pa * u - pb * mills) / e
        if second:
            # In u: la'' = −1, lb'' = −M (u + M); the mixture adds pa pb (la' − lb')².
            um = u + mills
            return ll, d, (pa * pb * um * um - pa - pb * mills * um) / (e * e)
        return ll, d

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

    def _newton(
        self, x: np.ndarray, *, maxiter: int = 60, tol: float = 1e-10,
    ) -> tuple[np.ndarray, bool, int, int]:
        """Unconstrained minimisation of :meth:`objective` by damped Newton steps.

        The Hessian is analytic (:meth:`_hessian`); where it is not positive
        definite (the mixture likelihood is not log-concave) its eigenvalues are
        floored at 1e-6 of the largest, and each step is backtracked until the
        objective falls (Armijo).  Converged when the Newton decrement
        ``½ gᵀ H⁻¹ g`` is below ``tol`` (objective units).  Returns ``(x,
        converged, iterations, evaluations)``.
        """
        f, g, Hn = self._hessian(x)
        n_eval = 1
        for it in range(1, maxiter + 1):
            if not (np.isfinite(f) and np.all(np.isfinite(g)) and np.all(np.isfinite(Hn))):
                return x, False, it, n_eval
            try:
                w, V = np.linalg.eigh(0.5 * (Hn + Hn.T))
            except np.linalg.LinAlgError:
                return x, False, it, n_eval
            top = float(max(w[-1], 1e-12))
            w = np.maximum(np.abs(w), 1e-6 * top)
            p = -(V @ ((V.T @ g) / w))
            dec = -float(g @ p)
            if not np.isfinite(dec):
                return x, False, it, n_eval
            if 0.5 * dec < tol:
                return x, True, it, n_eval
            t = 1.0
            while True:
                xn = x + t * p
                fn = self.objective(xn)
                n_eval += 1
                if np.isfinite(fn) and fn <= f - 1e-4 * t * dec:
                    break
                t *= 0.5
                if t < 1e-10:
                    return x, False, it, n_eval
            x = xn
            f, g, Hn = self._hessian(x)
            n_eval += 1
        return x, False, maxiter, n_eval

    # ------------------------------------------------------------------ public API
    def constraint_matrix(self) -> tuple[np.ndarray, np.ndarray]:
        """Block-diagonal constraints on the full vector: ``A_full x + b_full >= 0``."""
        C, m = self.n_channels, self.m
        nc = self.A.shape[0]
        A_full = np.zeros((C * nc, C * m))
        for c in range(C):
            A_full[c * nc : (c + 1) * nc, c * m : (c + 1) * m] = self.A
        return A_full, np.tile(self.b, C)

    def feasible(self, X: np.ndarray, *, tol: float = 0.0) -> np.ndarray:
        """Return True where every constraint ``A z_c + b >= -tol`` holds (eq. 13).

        Parameters
        ----------
        X : ndarray of shape (..., C·m)

        Returns
        -------
        ndarray of bool, shape ``X.shape[:-1]``
        """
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
        """Envelope log-likelihood (eq. 9 or the mixture), vectorised; constraints not applied.

        Parameters
        ----------
        X : ndarray of shape (n, C·m)

        Returns
        -------
        ndarray of shape (n,)
        """
        X = as_rows(X)
        tau = self._a + X @ self._Gfull.T
        return np.sum(self.point_log_likelihood(tau)[0], axis=1)

    def log_prior(self, X: np.ndarray) -> np.ndarray:
        """Log prior (eq. 11, weighted) plus the RGB similarity (eq. 12), vectorised.

        The quadratic ``-½ xᵀ H x``; constraints not applied.  ``X`` and the
        result have the shapes of :meth:`log_likelihood`'s.
        """
        X = as_rows(X)
        return -0.5 * np.sum((X @ self._H) * X, axis=1)

    def logpost(self, X: np.ndarray) -> np.ndarray:
        """Log-posterior (up to a constant), vectorised; ``-inf`` outside the constraints.

        Parameters
        ----------
        X : ndarray of shape (n_walkers, C·m) or (C·m,)

        Returns
        -------
        ndarray of shape (n_walkers,) (or a 0-d array for one vector)
        """
        X = np.asarray(X, dtype=np.float64)
        val, _ = self._value_grad(X)
        ok = self.feasible(X, tol=1e-12)
        return np.where(ok & np.isfinite(val), val, -np.inf)

    def objective(self, x: np.ndarray) -> float:
        """Negative log-posterior of one parameter vector (constraints not applied)."""
        return float(-self._value_grad(x)[0])

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """Analytic gradient of :meth:`objective`."""
        return -self._value_grad(x)[1]

    def initial(self) -> np.ndarray:
        """Regularised least-squares fit of the curves to the envelope (a start).

        Minimises ``Σ ((τ_j − σ̂_j)/(s σ̂_j))² / 2 + ½‖z‖² +`` the RGB coupling,
        a quadratic: one linear solve of size C·m.
        """
        w = 1.0 / (self.s * self.env_sigma) ** 2
        Gw = self._Gfull * w[:, None]
        H = self._H + Gw.T @ self._Gfull  # prior + RGB coupling + the data's curvature
        rhs = Gw.T @ (self.env_sigma - self._a)
        try:
            return np.linalg.solve(H, rhs)
        except np.linalg.LinAlgError:
            return np.zeros(self.n_params)

    def solve(
        self, x0: np.ndarray | None = None, *, maxiter: int = 200, ftol: float = 1e-7,
        fallback: bool = True, newton: bool = True,
    ) -> dict[str, Any]:
        """Minimise :meth:`objective` under the constraints (Newton, else SLSQP).

        Returns
        -------
        dict
            ``x`` (best parameters), ``success``, ``status``, ``message``,
            ``objective``, ``iterations``, ``n_evals``, ``time_s``,
            ``max_violation`` (σ units, 0 when feasible), ``start``,
            ``n_constraints_used`` and ``method`` ("newton" or "SLSQP").

        Notes
        -----
        First (``newton=True``) the unconstrained problem is solved by damped
        Newton steps with the analytic Hessian (:meth:`_newton`, 3–6 steps on
        typical inputs); if that minimum satisfies every constraint it is the
        constrained minimum as well and is returned (``method="newton"``,
        ``maxiter`` / ``ftol`` / ``fallback`` do not apply).  Otherwise SLSQP
        runs from the same start as without the Newton step.
        The start is ``x0`` or the regularised least-squares fit, shrunk
        towards the (feasible) prior mean until it is feasible.  SLSQP works on
        a growing subset of the constraints (every 32nd row plus those found
        violated): most of the ~1300 rows per channel are far from active and
        SLSQP's cost grows with their number.  When SLSQP stops at once or
        fails (it can, from a start where the objective is ~1e5), the start is
        refined by an unconstrained L-BFGS-B run and SLSQP runs again; the
        better feasible point is kept (``fallback=False`` skips this, e.g. for
        a deliberately coarse solve with a small ``maxiter``).
        """
        t0 = time.perf_counter()
        with single_threaded_blas():
            out = self._solve(x0, maxiter, ftol, fallback, newton)
        out["time_s"] = time.perf_counter() - t0
        return out

    def _solve(
        self, x0: np.ndarray | None, maxiter: int, ftol: float = 1e-7, fallback: bool = True,
        newton: bool = True,
    ) -> dict[str, Any]:
        from scipy.optimize import minimize

        A_full, b_full = self.constraint_matrix()
        given = x0 is not None
        start = np.asarray(x0, dtype=np.float64) if given else self.initial()
        how = "given" if given else "least-squares"
        if newton:
            # Usually no constraint is active at the optimum (11 of 12 BSDS500 train
            # images): then the unconstrained minimum is the answer and Newton's
            # method with the analytic Hessian finds it in a few steps.
            xn, conv, nit, nfev = self._newton(start)
            if conv and np.all(np.isfinite(xn)) and bool(self.feasible(xn)):
                return {
                    "x": xn, "success": True, "status": 0,
                    "message": "Newton: unconstrained optimum satisfies every constraint",
                    "objective": float(self.objective(xn)), "iterations": nit,
                    "n_evals": nfev, "n_constraints_used": 0, "max_violation": 0.0,
                    "start": how, "method": "newton",
                }
        out = self._slsqp(self._feasible_start(start, A_full, b_full), A_full, b_full, maxiter,
                          ftol)
        if fallback and (not out["success"] or out["n_evals"] <= 3):
            pre = minimize(self._neg, start, jac=True, method="L-BFGS-B",
                           options={"maxiter": 300})
            if np.all(np.isfinite(pre.x)):
                alt = self._slsqp(
                    self._feasible_start(np.asarray(pre.x, dtype=np.float64), A_full, b_full),
                    A_full, b_full, maxiter, ftol,
                )
                alt["iterations"] += out["iterations"] + int(pre.nit)
                alt["n_evals"] += out["n_evals"] + int(pre.nfev)
                ok_alt = alt["max_violation"] <= 1e-9
                if ok_alt and (alt["objective"] <= out["objective"] or not out["success"]):
                    out, how = alt, how + "+L-BFGS-B"
        out["start"] = how
        out["method"] = "SLSQP"
        return out

    @staticmethod
    def _feasible_start(x: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Shrink ``x`` towards 0 (the prior mean, feasible) until ``A x + b >= 0``."""
        if not A.shape[0]:
            return x
        d = A @ x
        bad = (d + b) < 0
        if not bad.any():
            return x
        neg = d < 0
        alpha = float(min(1.0, np.min(np.maximum(b[neg], 0.0) / -d[neg])))
        return max(0.0, 0.999 * alpha) * x

    def _slsqp(
        self, start: np.ndarray, A_full: np.ndarray, b_full: np.ndarray, maxiter: int,
        ftol: float = 1e-7,
    ) -> dict[str, Any]:
        from scipy.optimize import minimize

        n_con = A_full.shape[0]
        work = np.zeros(n_con, dtype=bool)
        work[::32] = True
        x = start
        res = None
        nit = nfev = 0
        for _round in range(6):
            Aw, bw = A_full[work], b_full[work]
            cons = []
            if Aw.shape[0]:
                cons = [{
                    "type": "ineq",
                    "fun": lambda v, Aw=Aw, bw=bw: Aw @ v + bw,
                    "jac": lambda v, Aw=Aw: Aw,
                }]
            res = minimize(
                self._neg, x, jac=True, method="SLSQP", constraints=cons,
                options={"maxiter": maxiter, "ftol": ftol},
            )
            nit += int(getattr(res, "nit", 0))
            nfev += int(getattr(res, "nfev", 0))
            if np.all(np.isfinite(res.x)):
                x = np.asarray(res.x, dtype=np.float64)
            if not n_con:
                break
            bad = ((A_full @ x + b_full) < -1e-10) & ~work
            if not bad.any():
                break
            work |= bad
        viol = float(max(0.0, -(A_full @ x + b_full).min())) if n_con else 0.0
        return {
            "x": x,
            "success": bool(res is not None and res.success),
            "status": int(res.status) if res is not None else -1,
            "message": str(res.message) if res is not None else "not run",
            "objective": float(self.objective(x)),
            "iterations": nit,
            "n_evals": nfev,
            "n_constraints_used": int(work.sum()),
            "max_violation": viol,
        }

    def _neg(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        v, g = self._value_grad(x)
        return float(-v), -g


@dataclass(frozen=True, eq=False)
class MapFit:
    """The MAP fit of one image: the problem as solved and its solution.

    Kept on the estimate (:attr:`camnoise.nlf.NLF.fit`) so that the posterior
    samples exactly the problem the estimator solved.  Not serialized: an NLF
    read back from JSON has no fit (refit from the image, see
    :func:`camnoise.single.posterior.sample_posterior`).

    Attributes
    ----------
    problem : MAPProblem
        The final problem (after the local-prior re-solve, when there was one).
    x : ndarray of shape (C·m,)
        Its solution (whitened coefficients).
    envelope : Envelope
        The envelope points the problem's likelihood uses.
    options : EstimateOptions
        The options of the estimate.
    channel_repeat : int
        How many output channels each solved channel stands for (3 for an RGB
        image whose channels are identical, else 1).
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
