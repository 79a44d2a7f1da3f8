"""Assemble the MAP problem from an envelope, the PCA prior and the options (eqs. 9–13)."""

from __future__ import annotations

from typing import Any

import numpy as np

from camnoise.errors import InvalidInputError
from camnoise.model.prior import load_prior
from camnoise.single.abscissa import observed_basis
from camnoise.single.envelope import Envelope
from camnoise.single.mapfit import MAPProblem
from camnoise.single.options import EstimateOptions

__all__ = ["build_problem", "prior_constraints"]


def build_problem(
    envelope: Envelope, n_channels: int, *, prior: Any = None,
    options: EstimateOptions | None = None, prior_shift: Any = None,
    prior_weight: float = 1.0, bound_margin: float = 0.0,
) -> MAPProblem:
    """Assemble the :class:`~camnoise.single.mapfit.MAPProblem` for an envelope and the prior.

    Parameters
    ----------
    envelope : Envelope
        The envelope points (:func:`camnoise.single.envelope.lower_envelope`).
    n_channels : int
        Channels C of the curve.
    prior : NLFPrior, optional
        Default :func:`camnoise.model.prior.load_prior`.
    options : EstimateOptions, optional
        ``likelihood``, ``envelope_closeness`` (s), the mixture's w and R,
        ``rgb_similarity_*`` (γ1, γ2), ``components`` (m) and ``abscissa``.
    prior_shift : array_like of shape (m,), optional
        Whitened coefficients that centre the prior on ``τ̄ + B·shift`` instead
        of the training mean τ̄ (the local-prior re-solve); the parameters are
        then relative to that centre.
    prior_weight : float
        Multiplies the prior term ``½‖z‖²`` (1: eq. 11).
    bound_margin : float
        Widens each derivative bound by this fraction of its width.

    Returns
    -------
    MAPProblem

    Raises
    ------
    InvalidInputError
        ``prior_shift`` of the wrong length or not finite.

    Notes
    -----
    ``abscissa="clean"`` compares the envelope with the clean-abscissa curve
    (the paper's model).  ``"mean"`` compares it with the prior curve
    re-indexed by the noisy mean intensity (what a segment mean is), through
    the linear map of ``camnoise/data/nlf_abscissa.json``
    (``tools/build_abscissa.py``); the curve itself stays on the clean
    abscissa.  With a prior other than the shipped one the map does not apply
    and ``"mean"`` acts as ``"clean"``.

    Examples
    --------
    >>> import numpy as np
    >>> from camnoise.single.envelope import Envelope
    >>> I = np.linspace(0.1, 0.9, 17)  # a flat envelope at σ = 0.01
    >>> env = Envelope(channel=np.zeros(17, dtype=int), intensity=I, sigma=np.full(17, 0.01),
    ...                k=np.full(17, 500.0), bin=(I * 32).astype(int),
    ...                n_samples=np.full(17, 40), n_bins=32)
    >>> prob = build_problem(env, 1)
    >>> sol = prob.solve()
    >>> tau = prob.curves(sol["x"])[0]
    >>> bool(sol["success"]) and bool(np.allclose(tau[26:230], 0.01, rtol=0.1))
    True
    """
    o = EstimateOptions() if options is None else options
    if prior is None:
        prior = load_prior()
    basis_w = prior.basis(o.components)  # (m, 256)
    basis = (basis_w * np.sqrt(prior.eigenvalues[: basis_w.shape[0]])[:, None]).T
    obs = observed_basis(prior, basis.shape[1]) if o.abscissa == "mean" else None
    centre = np.asarray(prior.mean, dtype=np.float64)
    if prior_shift is not None:
        shift = np.asarray(prior_shift, dtype=np.float64).reshape(-1)
        if shift.shape != (basis.shape[1],) or not np.all(np.isfinite(shift)):
            msg = f"prior_shift must be {basis.shape[1]} finite coefficients"
            raise InvalidInputError(msg)
        centre = centre + basis @ shift
        if obs is not None:
            obs = (obs[0] + obs[1] @ shift, obs[1])
    A, b = prior_constraints(
        centre, basis, prior.b_min, prior.b_max, prior.h_min, prior.h_max,
        margin=bound_margin,
    )
    return MAPProblem(
        mean=centre, basis=basis, n_channels=n_channels,
        env_channel=envelope.channel, env_intensity=envelope.intensity,
        env_sigma=envelope.sigma, env_k=envelope.k, likelihood=o.likelihood,
        s=o.envelope_closeness,
        w_smooth=o.likelihood_smooth_fraction, texture_range=o.likelihood_texture_range,
        gamma1=o.rgb_similarity_slope, gamma2=o.rgb_similarity_curvature,
        A=A, b=b, prior_weight=float(prior_weight), obs_mean=None if obs is None else obs[0],
        obs_basis=None if obs is None else obs[1],
    )


def prior_constraints(
    mean: np.ndarray, basis: np.ndarray, b_min: np.ndarray, b_max: np.ndarray,
    h_min: np.ndarray, h_max: np.ndarray, *, margin: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel ``A z + b >= 0``: τ ≥ 0 and the prior's derivative bounds (eq. 6).

    ``margin`` widens each bound interval by that fraction of its width.
    """
    wb = margin * (b_max - b_min)
    wh = margin * (h_max - h_min)
    TB, KB = np.diff(basis, n=1, axis=0), np.diff(basis, n=2, axis=0)
    Tm, Km = np.diff(mean, n=1), np.diff(mean, n=2)
    A = np.concatenate([basis, TB, -TB, KB, -KB])
    b = np.concatenate([
        mean, Tm - (b_min - wb), (b_max + wb) - Tm, Km - (h_min - wh), (h_max + wh) - Km,
    ])
    return A, b
