"""Assemble the MAP problem from an envelope, the PCA prior and the options (eqs. 9–13)."""

from __future__ import annotations

from typing import Any

import numpy as np

from camnoise.errors import InvalidInputError
from camnoise.model.prior import load_prior
from camnoise.single.envelope import Envelope
from camnoise.single.mapfit import MAPProblem
from camnoise.single.options import EstimateOptions

__all__ = ["build_problem", "prior_constraints"]


def build_problem(
    envelope: Envelope, n_channels: int, *, prior: Any = None,
    options: EstimateOptions | None = None, prior_shift: Any = None,
    prior_weight: float = 1.0,
) -> MAPProblem:
    """Assemble the :class:`~camnoise.single.mapfit.MAPProblem` of an envelope under the prior.

    ``options`` gives ``likelihood``, ``rgb_similarity`` and ``components``;
    ``prior_shift`` (m,) whitened coefficients centre the prior on ``τ̄ + B·shift``
    (InvalidInputError if not m finite values); ``prior_weight`` multiplies ``½‖z‖²``.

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
    centre = np.asarray(prior.mean, dtype=np.float64)
    if prior_shift is not None:
        shift = np.asarray(prior_shift, dtype=np.float64).reshape(-1)
        if shift.shape != (basis.shape[1],) or not np.all(np.isfinite(shift)):
            msg = f"prior_shift must be {basis.shape[1]} finite coefficients"
            raise InvalidInputError(msg)
        centre = centre + basis @ shift
    A, b = prior_constraints(centre, basis, prior.b_min, prior.b_max, prior.h_min, prior.h_max)
    return MAPProblem(
        mean=centre, basis=basis, n_channels=n_channels,
        origin=None if prior_shift is None else np.tile(-shift, n_channels),  # the PCA mean
        env_channel=envelope.channel, env_intensity=envelope.intensity,
        env_sigma=envelope.sigma, env_k=envelope.k, likelihood=o.likelihood,
        rgb_similarity=o.similarity(), A=A, b=b, prior_weight=float(prior_weight),
    )


def prior_constraints(
    mean: np.ndarray, basis: np.ndarray, b_min: np.ndarray, b_max: np.ndarray,
    h_min: np.ndarray, h_max: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel ``A z + b >= 0``: τ ≥ 0 and the prior's derivative bounds (eq. 6)."""
    TB, KB = np.diff(basis, n=1, axis=0), np.diff(basis, n=2, axis=0)
    Tm, Km = np.diff(mean, n=1), np.diff(mean, n=2)
    A = np.concatenate([basis, TB, -TB, KB, -KB])
    b = np.concatenate([mean, Tm - b_min, b_max - Tm, Km - h_min, h_max - Km])
    return A, b
