"""camnoise.apply.wiener: the eq.-14 shrinkage and its gain."""

from __future__ import annotations

import math

import numpy as np

from camnoise.apply.common import as_nlf
from camnoise.apply.wiener import whitened_gain, wiener_shrink, wiener_shrink_planes


def whitened_gain_eigh(A: np.ndarray) -> np.ndarray:
    """The reference: Gw = V diag(max(1 − 1/λ, 0)) Vᵀ by LAPACK ``eigh``."""
    lam, V = np.linalg.eigh(A)
    w = np.where(lam > 1.0, 1.0 - 1.0 / np.maximum(lam, 1.0), 0.0)
    return np.einsum("...ik,...k,...jk->...ij", V, w, V)


def test_wiener_flat_and_edge(rng):
    # Flat noise collapses toward the mean; a strong step edge is kept sharp.
    # (Within about two windows of the edge the gain stays high by design.)
    M = N = 96
    clean = np.full((M, N, 3), 0.3)
    clean[:, N // 2:] = 0.8
    sigma = 0.03
    noisy = clean + rng.normal(0, sigma, clean.shape)
    s = wiener_shrink(noisy, as_nlf(sigma, 3, noisy, None), 9).astype(np.float64)
    flat = s[8:-8, 6:N // 2 - 24] - clean[8:-8, 6:N // 2 - 24]
    assert flat.std() < 0.35 * sigma
    edge_cols = slice(N // 2 - 1, N // 2 + 1)
    # Across the edge the contrast survives (window means would halve it).
    contrast = s[:, N // 2 + 1].mean() - s[:, N // 2 - 2].mean()
    assert contrast > 0.4
    assert np.abs(s[:, edge_cols] - clean[:, edge_cols]).mean() < 2 * sigma


def test_wiener_uses_colour_covariance(rng):
    # Texture along the grey axis (R = G = B) is signal; noise orthogonal to it is not.
    M = N = 64
    yy, xx = np.mgrid[:M, :N]
    t = 0.15 * np.sin(xx / 1.5) * np.cos(yy / 2.0)
    clean = np.repeat((0.5 + t)[:, :, None], 3, axis=2)
    sigma = 0.03
    noisy = clean + rng.normal(0, sigma, clean.shape)
    s = wiener_shrink(noisy, as_nlf(sigma, 3, noisy, None), 9).astype(np.float64)
    err = (s - clean)[8:-8, 8:-8]
    grey = np.ones(3) / math.sqrt(3)
    along = err @ grey
    ortho = err - along[..., None] * grey
    # Orthogonal (chroma) noise: 2 of 3 dimensions, shrunk strongly.
    assert np.sqrt((ortho**2).sum(-1).mean() / 2) < 0.4 * sigma
    # The texture itself is kept: correlation with the truth stays high.
    est_t = s.mean(-1)[8:-8, 8:-8] - 0.5
    assert np.corrcoef(est_t.ravel(), t[8:-8, 8:-8].ravel())[0, 1] > 0.95


def test_wiener_residual_sigma_matches_measured_noise(rng):
    # Flat regions: eq. 14 pulls pixels to the window mean, so the noise left is
    # about σ/w; next to a strong edge the gain is ~1 and the noise left is ~σ.
    M = N = 128
    sigma = 0.03
    clean = np.full((M, N, 3), 0.4)
    clean[:, N // 2:] = 0.9
    z = np.ascontiguousarray(np.moveaxis(clean + rng.normal(0, sigma, clean.shape), -1, 0),
                             dtype=np.float32)
    res: list[np.ndarray] = []
    s = wiener_shrink_planes(z, as_nlf(sigma, 3, clean, None), 9, residual=res)
    assert len(res) == 3
    assert res[0].shape == (M, N)
    flat = (slice(10, -10), slice(8, N // 2 - 30))
    measured = float(np.std(s[1][flat] - clean[(*flat, 1)]))
    predicted = float(np.sqrt(np.mean(res[1][flat] ** 2)))
    assert 0.7 * measured < predicted < 1.4 * measured
    assert predicted < 0.3 * sigma
    # At the edge the gain stays high, so much more of the noise is left.
    edge = res[1][10:-10, N // 2 - 1:N // 2 + 1]
    assert np.median(edge) > 3 * predicted


def test_whitened_gain_jacobi_matches_eigh(rng):
    # The vectorized Jacobi eigen-solver behind eq. 14 gives the same gain
    # matrix function as LAPACK eigh, on random, degenerate and near-degenerate
    # symmetric matrices (pure noise whitens to about the identity).
    X = rng.normal(size=(3000, 3, 3))
    M = X @ X.transpose(0, 2, 1) * rng.uniform(0.1, 3.0, (3000, 1, 1))
    M[:500] = np.eye(3) + 1e-9 * M[:500]
    M[500:1000] = 2.0 * np.eye(3)
    M[1000:1500] = np.diag([1.0, 1.0, 5.0]) + 1e-7 * M[1000:1500]
    M[1500:1600] = 0.0
    M = M.reshape(30, 100, 3, 3)
    G = whitened_gain(M)
    assert G.shape == M.shape
    np.testing.assert_allclose(G, whitened_gain_eigh(M), atol=1e-10)
