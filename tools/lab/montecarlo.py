"""Monte Carlo measurements of the simulated camera's NLF (checks of the exact truth).

:func:`camnoise.model.simulate.true_nlf` computes the simulated camera's NLF
exactly; these measure it from :func:`camnoise.model.simulate.simulate_noise`
output, as the tests and ``tools/check_demosaic_truth.py`` compare the two.
"""

from __future__ import annotations

import numpy as np

from camnoise import NLF, InvalidInputError
from camnoise.model.crf import CRF, as_crf
from camnoise.model.simulate import simulate_noise
from camnoise.nlf import N_BINS, bin_centers
from lab.arrays import ArrayLike, FloatArray, RNGLike

__all__ = ["measure_demosaic_mc", "measure_nlf_mc"]

_ABSCISSAE = ("clean", "mean")


def _on_mean_abscissa(mean: FloatArray, tau: FloatArray) -> tuple[FloatArray, np.ndarray]:
    """τ given at the steps' clean intensities, re-indexed onto bins of their noisy mean.

    Returns τ on the bin centres and which centres lie inside the range of the
    means (outside it, the end values are repeated).
    """
    order = np.argsort(mean, kind="stable")
    x = bin_centers()
    inside = (x >= mean.min()) & (x <= mean.max())
    return np.interp(x, mean[order], tau[order]), inside


def measure_nlf_mc(
    crf: CRF | int | str,
    sigma_s: float,
    sigma_c: float,
    *,
    demosaic: bool = True,
    rng: RNGLike = None,
    n_rows: int = 256,
    step_width: int = 12,
    quantize: int | None = None,
    abscissa: str = "clean",
) -> NLF:
    """Measure a camera's NLF by Monte Carlo on a staircase ramp (the paper's method).

    A grey test pattern of 256 flat steps, one per bin centre, each
    ``n_rows`` × ``step_width`` pixels, goes through ``simulate_noise``;
    the std of (noisy − clean) over each step's interior (one pixel in from
    every step edge, so the demosaicer sees only that step) is the NLF value.

    Parameters
    ----------
    crf, sigma_s, sigma_c, demosaic, quantize
        As in ``simulate_noise`` (``quantize`` defaults to None here, as
        ``true_nlf`` excludes quantization).
    rng : int, Generator or None
        Random generator or seed.
    n_rows, step_width : int
        Size of each step; the samples per bin and channel are
        ``(n_rows - 2) * (step_width - 2)``.
    abscissa : {"clean", "mean"}
        Report each step's σ at its clean intensity (the bin centre), or at
        its measured noisy mean, interpolated onto the bin centres (see
        ``true_nlf``).

    Returns
    -------
    NLF
        ``method="mc"``, channels R, G, B; all bins valid with
        ``abscissa="clean"``, bins outside the measured means invalid with
        ``"mean"``.

    Examples
    --------
    >>> import numpy as np
    >>> mc = measure_nlf_mc("linear", 0.0, 0.02, rng=0, n_rows=64, demosaic=False)
    >>> bool(abs(np.median(mc.sigma[0][mc.valid[0]]) - 0.02) < 0.001)
    True
    """
    f = as_crf(crf)
    if abscissa not in _ABSCISSAE:
        msg = f"abscissa must be one of {_ABSCISSAE}, got {abscissa!r}"
        raise InvalidInputError(msg)
    absc = abscissa
    if int(n_rows) < 4 or int(step_width) < 4:
        msg = f"n_rows and step_width must be >= 4, got {n_rows}, {step_width}"
        raise InvalidInputError(msg)
    n_rows, step_width = int(n_rows), int(step_width)
    I = bin_centers()
    ramp = np.repeat(I, step_width)
    clean = np.broadcast_to(ramp[None, :, None], (n_rows, ramp.size, 3)).copy()
    noisy = simulate_noise(
        clean, crf=f, sigma_s=sigma_s, sigma_c=sigma_c, demosaic=demosaic,
        quantize=quantize, rng=rng,
    )
    d = (noisy - clean)[1:-1].reshape(n_rows - 2, N_BINS, step_width, 3)[:, :, 1:-1, :]
    d = d.transpose(3, 1, 0, 2).reshape(3, N_BINS, -1)
    sigma = d.std(axis=2, ddof=1)
    valid = np.ones(sigma.shape, dtype=bool)
    if absc == "mean":
        mu = I[None, :] + d.mean(axis=2)
        pairs = [_on_mean_abscissa(mu[c], sigma[c]) for c in range(3)]
        sigma = np.stack([p[0] for p in pairs])
        valid = np.stack([p[1] for p in pairs])
    return NLF(
        I, sigma, valid, channels=("R", "G", "B"), method="mc",
        params={
            "crf": f.name, "crf_index": f.index, "sigma_s": float(sigma_s),
            "sigma_c": float(sigma_c), "demosaic": bool(demosaic),
            "samples_per_bin": int((n_rows - 2) * (step_width - 2)), "abscissa": absc,
        },
    )


def measure_demosaic_mc(
    crf: CRF | int | str,
    sigma_s: float,
    sigma_c: float,
    intensity: ArrayLike,
    *,
    n_side: int = 1000,
    rng: RNGLike = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Measure the demosaiced NLF by Monte Carlo of ``simulate_noise``.

    For every intensity a flat clean patch of ``(n_side + 4)²`` pixels goes
    through the simulated camera (``demosaic=True``, no quantization); the
    ``n_side²`` interior pixels (two in from every border, so the demosaicer
    sees only the patch) are split into the four CFA position classes
    (row and column parity), which hold one site type each.

    Parameters
    ----------
    crf : CRF, int or str
        Camera response.
    sigma_s, sigma_c : float
        Noise parameters, >= 0.
    intensity : array_like of shape (K,)
        Clean intensities in [0, 1].
    n_side : int
        Interior side, a multiple of 16; ``n_side²`` samples per intensity
        and channel.
    rng : int, Generator or None
        Random generator or seed.

    Returns
    -------
    within : ndarray of shape (3, K)
        ``sqrt`` of the mean over the four classes of each class's variance
        about its own mean (ddof 1): the pooled NLF of
        :func:`~camnoise.model.demosaic_truth.tau_demosaic`.
    total : ndarray of shape (3, K)
        Std of all interior pixels about their common mean (ddof 1).
    within_se : ndarray of shape (3, K)
        Relative standard error of ``within``, from 8 bands of rows (batch
        means; it includes the demosaic correlation and the kurtosis of
        clipped noise).
    """
    f = as_crf(crf)
    gen = np.random.default_rng(rng)
    I = np.atleast_1d(np.asarray(intensity, dtype=np.float64))
    n = int(n_side)
    if n < 16 or n % 16:
        msg = f"n_side must be a multiple of 16, got {n_side}"
        raise InvalidInputError(msg)
    within = np.empty((3, I.size))
    total = np.empty((3, I.size))
    se = np.empty((3, I.size))
    for j, v in enumerate(I):
        clean = np.full((n + 4, n + 4, 3), v)
        noisy = simulate_noise(clean, crf=f, sigma_s=sigma_s, sigma_c=sigma_c,
                               demosaic=True, quantize=None, rng=gen)
        d = noisy[2:-2, 2:-2] - v
        bands = d.reshape(8, n // 8, n, 3)
        # var_b[band, class, channel]: each class's variance within each band.
        var_b = np.stack([bands[:, r::2, c::2].reshape(8, -1, 3).var(axis=1, ddof=1)
                          for r in (0, 1) for c in (0, 1)], axis=1)
        pooled_b = var_b.mean(axis=1)  # (8, 3)
        classes = [d[r::2, c::2].reshape(-1, 3) for r in (0, 1) for c in (0, 1)]
        var_w = np.mean([x.var(axis=0, ddof=1) for x in classes], axis=0)
        within[:, j] = np.sqrt(var_w)
        se[:, j] = 0.5 * pooled_b.std(axis=0, ddof=1) / np.sqrt(8.0) / np.maximum(var_w, 1e-300)
        total[:, j] = d.reshape(-1, 3).std(axis=0, ddof=1)
    return within, total, se
