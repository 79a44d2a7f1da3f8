"""Noise-adaptive denoising (Liu et al. 2006, §6): eq. 14 shrinkage, then a bilateral filter."""

from __future__ import annotations

from typing import Any

import numpy as np

from camnoise._typing import ArrayLike, FloatArray, RNGLike
from camnoise._validate import check_choice, check_positive
from camnoise.apply.bilateral import BILATERAL_METHODS
from camnoise.apply.common import (
    SIGMA_FLOOR,
    as_nlf,
    float32_planes,
    restore_shape,
    sigma_table,
)
from camnoise.apply.wiener import wiener_shrink_planes
from camnoise.errors import InvalidInputError
from camnoise.nlf import NLF, PosteriorNLF, StackNLF

__all__ = ["denoise_bilateral"]


def denoise_bilateral(
    image: ArrayLike,
    nlf: NLF | StackNLF | PosteriorNLF | float | None = None,
    *,
    spatial_sigma: float = 3.0,
    range_scale: float = 1.95,
    window: int = 9,
    wiener: bool = True,
    method: str | None = None,
    range_noise: str = "residual",
    rng: RNGLike = None,
) -> FloatArray:
    """Denoise with a noise-adaptive bilateral filter (Liu et al. 2006, §6).

    (1) Per-pixel Wiener-like shrinkage, eq. 14; (2) a bilateral filter per band with range σ
    ``range_scale·σ``, σ the noise left after (1).  Defaults: ``docs/adaptive-filters.md``.

    Parameters
    ----------
    image : array_like of shape (M, N) or (M, N, 3)
        Float in [0, 1], or uint8/uint16.
    nlf : NLF, StackNLF, PosteriorNLF, float or None
        Noise level function (normalized units); a float is a constant σ;
        ``None`` estimates it with :func:`camnoise.estimate_nlf`.
    spatial_sigma : float
        Spatial σ of the bilateral filter, in pixels (paper: 3).
    range_scale : float
        Range σ as a multiple of the local noise σ (paper: 1.95).
    window : int
        Side of the square window giving μ and Σz in step (1); odd, >= 3.
    wiener : bool
        Run step (1). False runs only the adaptive bilateral filter.
    method : {"anchored", "vst", "exact"} or None
        Range-kernel computation: ``"anchored"`` (2 passes), ``"vst"`` (one
        pass, input noise only), ``"exact"`` (reference, slow); None picks.
    range_noise : {"residual", "input"}
        Noise the range σ scales: ``"residual"`` after step (1), or
        ``"input"`` (the paper read literally), the input's NLF.
    rng : int, Generator or None
        Seed for the NLF estimate when ``nlf`` is None.

    Returns
    -------
    ndarray of shape (M, N) or (M, N, 3), float64
        The denoised image in [0, 1] (the input's shape); the input is not
        modified.

    Raises
    ------
    InvalidInputError
        Bad image (shape, NaN/Inf, range), NLF with the wrong number of
        channels, or bad parameters.

    References
    ----------
    C. Liu, W. T. Freeman, R. Szeliski, S. B. Kang, "Noise Estimation from a
    Single Image", CVPR 2006, §6, eq. 14. :doi:`10.1109/CVPR.2006.207`

    Examples
    --------
    >>> import numpy as np
    >>> from camnoise.apply import denoise_bilateral
    >>> rng = np.random.default_rng(0)
    >>> clean = np.full((64, 64), 0.5)
    >>> noisy = np.clip(clean + rng.normal(0, 0.05, clean.shape), 0, 1)
    >>> out = denoise_bilateral(noisy, 0.05)
    >>> bool(np.std(out - clean) < 0.3 * np.std(noisy - clean))
    True
    """
    planes = float32_planes(image, name="image", min_size=3)  # validated like check_image
    spatial_sigma = check_positive(spatial_sigma, "spatial_sigma")
    range_scale = check_positive(range_scale, "range_scale")
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 3 \
            or window % 2 == 0:
        msg = f"window must be an odd integer >= 3, got {window!r}"
        raise InvalidInputError(msg)
    check_choice("range_noise", range_noise, ("residual", "input"))
    if method is None:
        method = "anchored" if range_noise == "residual" else "vst"
    impl = BILATERAL_METHODS[check_choice("method", method, BILATERAL_METHODS)]
    residual = range_noise == "residual" and wiener
    if residual and method == "vst":
        msg = ("range_noise='residual' needs method='anchored' or 'exact' (its range σ "
               "varies in space; method='vst' only handles a range σ that is a function of "
               "intensity)")
        raise InvalidInputError(msg)
    C = planes.shape[0]
    a = np.asarray(image)
    model = as_nlf(nlf, C, a[:, :, None] if a.ndim == 2 else a, rng)
    # Memory: the float32 planes, then the eq.-14 planes, the noise left in them as grids
    # (upsampled per band), one band's passes at a time, the bands as they are done.
    rs: list[Any] | None = [] if residual else None
    s = wiener_shrink_planes(planes, model, int(window), residual=rs, lazy=True,
                             inplace=True) if wiener else planes
    del planes
    np.clip(s, 0.0, 1.0, out=s)
    for c in range(C):  # each band's output replaces it in s
        if rs is not None:
            sr = rs[c]()
            np.maximum(sr, np.float32(SIGMA_FLOOR), out=sr)
            sr *= np.float32(range_scale)
            rs[c] = None
            s[c] = impl(s[c], sigma_table(model, c), spatial_sigma, range_scale, sr=sr)
            del sr
        else:
            s[c] = impl(s[c], sigma_table(model, c), spatial_sigma, range_scale)
    np.clip(s, 0.0, 1.0, out=s)
    out = np.empty((*s.shape[1:], C))
    for c in range(C):  # a plane at a time: 3x faster than one moveaxis + astype
        out[:, :, c] = s[c]
    return restore_shape(out, image)
