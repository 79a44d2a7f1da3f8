"""CCD camera noise synthesis and the true noise level function (Liu et al. 2006, §3).

Noise model (eq. 1)
-------------------
A camera records irradiance ``L = f^-1(I)`` (normalized to [0, 1]) with
signal-dependent shot noise ``n_s`` (variance ``L σs²``) and independent noise
``n_c`` (variance ``σc²``), clips to the sensor's range and applies its
response ``f``::

    I_N = f(clip(L + n_s + n_c, 0, 1))

All intensities and σ are in normalized units of full scale, [0, 1].

Demosaicing (Fig. 2b)
---------------------
With ``demosaic=True`` the noise goes through a colour filter array: the
clean and the noisy image are both sampled with a Bayer **RGGB** mosaic (R at
row 0, column 0), both mosaics are demosaiced, and the difference of the two
demosaiced images is added to the clean image.  The demosaicer is OpenCV's
**bilinear** Bayer interpolation, run on uint16 data scaled by 65535 (OpenCV's
VNG and edge-aware variants accept 8-bit data only, which would quantize the
noise).  Note OpenCV names Bayer patterns after the second row: an RGGB mosaic
is converted with ``COLOR_BayerBG2RGB`` (alias ``COLOR_BayerRGGB2RGB``);
``COLOR_BayerRG2RGB`` would swap R and B.  (The paper used a gradient-based
demosaicer.)

Demosaic variance factor
------------------------
Bilinear interpolation is linear, so on a smooth region the demosaiced noise
of a channel is a weighted sum of independent mosaic samples.  For R (and B):
a quarter of the pixels are R sites (weight 1), half take the mean of 2 R
neighbours (variance 1/2), a quarter the mean of 4 (variance 1/4), so the
pooled variance is ``(1/4)(1) + (1/2)(1/2) + (1/4)(1/4) = 9/16`` of the white
noise variance: std factor ``0.75``.  For G: half are G sites, half the mean
of 4 neighbours: ``(1/2)(1) + (1/2)(1/4) = 5/8``, std factor ``0.7906``.
:data:`DEMOSAIC_FACTORS` holds these; :func:`measure_nlf_mc` confirms them by
simulation.  The demosaiced noise is spatially correlated (a measurement that
only looks at the highest frequencies sees less).

References
----------
C. Liu, W. T. Freeman, R. Szeliski and S. B. Kang, "Noise Estimation from a
Single Image", CVPR 2006, doi:10.1109/CVPR.2006.207.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from camnoise._typing import ArrayLike, FloatArray, RNGLike
from camnoise._validate import as_rng, check_image, check_sigma
from camnoise.errors import InvalidInputError
from camnoise.model.crf import CRF, as_crf
from camnoise.nlf import N_BINS, NLF, bin_centers

__all__ = [
    "DEMOSAIC_FACTORS",
    "QUAD_NODES",
    "bayer_mosaic",
    "demosaic_bilinear",
    "measure_nlf_mc",
    "simulate_noise",
    "tau_white",
    "true_nlf",
]

#: Std factors of bilinear RGGB demosaicing on smooth regions, per channel R, G, B.
DEMOSAIC_FACTORS: tuple[float, float, float] = (0.75, math.sqrt(0.625), 0.75)
#: Quadrature nodes used by :func:`true_nlf` (see :func:`tau_white`).
QUAD_NODES = 64
_ZMAX = 8.0

_QUANT = {8: 255.0, 16: 65535.0, None: None}


def _check_quantize(quantize: Any) -> float | None:
    if quantize not in _QUANT or isinstance(quantize, bool):
        msg = f"quantize must be 8, 16 or None; got {quantize!r}"
        raise InvalidInputError(msg)
    return _QUANT[quantize]


def _check_demosaic(demosaic: Any) -> bool:
    if not isinstance(demosaic, bool | np.bool_):
        msg = f"demosaic must be True or False, got {demosaic!r}"
        raise InvalidInputError(msg)
    return bool(demosaic)


# ------------------------------------------------------------------------- mosaic
def bayer_mosaic(image: ArrayLike) -> FloatArray:
    """Sample an RGB image with an RGGB Bayer pattern.

    Parameters
    ----------
    image : array_like of shape (M, N, 3)
        RGB image.

    Returns
    -------
    ndarray of shape (M, N)
        R at even rows/even columns, G at (even, odd) and (odd, even), B at
        odd rows/odd columns.

    Examples
    --------
    >>> import numpy as np
    >>> bayer_mosaic(np.ones((2, 2, 3)) * [0.1, 0.5, 0.9]).tolist()
    [[0.1, 0.5], [0.5, 0.9]]
    """
    a = np.asarray(image, dtype=np.float64)
    m = np.empty(a.shape[:2], dtype=np.float64)
    m[0::2, 0::2] = a[0::2, 0::2, 0]
    m[0::2, 1::2] = a[0::2, 1::2, 1]
    m[1::2, 0::2] = a[1::2, 0::2, 1]
    m[1::2, 1::2] = a[1::2, 1::2, 2]
    return m


def demosaic_bilinear(mosaic: ArrayLike) -> FloatArray:
    """Demosaic an RGGB mosaic in [0, 1] with OpenCV's bilinear interpolation.

    Parameters
    ----------
    mosaic : array_like of shape (M, N)
        Values in [0, 1] (clipped), M, N >= 2.

    Returns
    -------
    ndarray of shape (M, N, 3)
        RGB, float64 in [0, 1], resolution 1/65535 (computed on uint16).

    Examples
    --------
    >>> import numpy as np
    >>> flat = bayer_mosaic(np.ones((6, 6, 3)) * [0.1, 0.5, 0.9])
    >>> demosaic_bilinear(flat)[3, 3].round(3).tolist()
    [0.1, 0.5, 0.9]
    """
    import cv2

    m = np.clip(np.asarray(mosaic, dtype=np.float64), 0.0, 1.0)
    m16 = np.rint(m * 65535.0).astype(np.uint16)
    code = getattr(cv2, "COLOR_BayerRGGB2RGB", cv2.COLOR_BayerBG2RGB)
    rgb = cv2.cvtColor(m16, code)
    return rgb.astype(np.float64) / 65535.0


# ------------------------------------------------------------------------- simulation
def simulate_noise(
    image: ArrayLike,
    *,
    crf: CRF | int | str,
    sigma_s: float,
    sigma_c: float,
    demosaic: bool = True,
    quantize: int | None = 8,
    rng: RNGLike = None,
) -> FloatArray:
    """Add CCD camera noise to a clean image (Liu et al. 2006, eq. 1 and Fig. 2).

    Parameters
    ----------
    image : array_like of shape (M, N), (M, N, 1) or (M, N, 3)
        Clean image: float in [0, 1] or uint8/uint16 (scaled by the dtype's
        maximum).  Not modified.
    crf : CRF, int or str
        Camera response: a :class:`~camnoise.model.crf.CRF`, a 0-based DoRF row, or
        a name accepted by :func:`~camnoise.model.crf.get_crf`.
    sigma_s : float
        Shot-noise scale, >= 0: Var n_s = L σs² (irradiance units).
    sigma_c : float
        Independent noise std, >= 0 (irradiance units).
    demosaic : bool
        Pass the noise through an RGGB mosaic and bilinear demosaicing
        (Fig. 2b); needs an RGB image.  ``False``: independent white noise per
        pixel and channel (Fig. 2a).
    quantize : {8, 16, None}
        Round the output to 8 or 16 bits (values stay float in [0, 1]).
    rng : int, Generator or None
        Random generator or seed.

    Returns
    -------
    ndarray of the input's shape, float64 in [0, 1]
        The noisy image.

    Raises
    ------
    InvalidInputError
        Negative or non-finite σ, image out of range or of the wrong shape,
        ``demosaic=True`` with a grey image, bad ``quantize``.

    Examples
    --------
    >>> import numpy as np
    >>> img = np.full((8, 8, 3), 0.5)
    >>> out = simulate_noise(img, crf="gamma2.2", sigma_s=0.05, sigma_c=0.01, rng=1)
    >>> out.shape, bool(0 <= out.min() and out.max() <= 1)
    ((8, 8, 3), True)
    """
    f = as_crf(crf)
    ss = check_sigma(sigma_s, "sigma_s")
    sc = check_sigma(sigma_c, "sigma_c")
    dem = _check_demosaic(demosaic)
    q = _check_quantize(quantize)
    gen = as_rng(rng)
    shape_in = np.shape(image)
    img = check_image(image, min_size=2 if dem else 1)
    if dem and img.shape[2] != 3:
        msg = (
            f"demosaic=True needs an RGB image of shape (M, N, 3); got shape {shape_in}. "
            "Pass demosaic=False for a grey image"
        )
        raise InvalidInputError(msg)

    def _noisy(clean: FloatArray) -> FloatArray:
        L = f.inverse(clean)
        std = np.sqrt(L * ss * ss + sc * sc)
        return f.forward(np.clip(L + std * gen.standard_normal(L.shape), 0.0, 1.0))

    if dem:
        mosaic = bayer_mosaic(img)
        diff = demosaic_bilinear(_noisy(mosaic)) - demosaic_bilinear(mosaic)
        out = img + diff
    else:
        out = _noisy(img)
    out = np.clip(out, 0.0, 1.0)
    if q is not None:
        out = np.rint(out * q) / q
    return out.reshape(shape_in) if len(shape_in) in (2, 3) else out


# ------------------------------------------------------------------------- true NLF
def _quadrature(n_nodes: int) -> tuple[FloatArray, FloatArray]:
    return np.polynomial.legendre.leggauss(n_nodes)


def tau_white(
    crf: CRF,
    sigma_s: ArrayLike,
    sigma_c: ArrayLike,
    *,
    intensity: ArrayLike | None = None,
    n_nodes: int = QUAD_NODES,
) -> FloatArray:
    """Return the std of ``f(clip(L + n))`` at each intensity, by Gaussian quadrature.

    Vectorized over camera parameters: ``sigma_s`` and ``sigma_c`` broadcast
    to a common shape P, and the result has shape ``P + (n_bins,)``.

    Parameters
    ----------
    crf : CRF
        Camera response.
    sigma_s, sigma_c : array_like
        Noise parameters, >= 0 (broadcast together).
    intensity : array_like of shape (K,), optional
        Brightness values; default the 256 bin centres.
    n_nodes : int
        Quadrature nodes.

    Returns
    -------
    ndarray of shape P + (K,)
        τ(I) for white (not demosaiced) noise, normalized units.

    Notes
    -----
    ``L = f^-1(I)``, ``n ~ N(0, s²)`` with ``s² = L σs² + σc²``;
    τ² = E[f(clip(L + n))²] − E[f(clip(L + n))]².  In ``z = n / s`` the
    integrand is constant (``f(0)``, ``f(1)``) beyond the clip points
    ``z0 = -L / s`` and ``z1 = (1 - L) / s``; those masses are taken exactly
    from the normal CDF, and the unclipped range ``[max(z0, -8), min(z1, 8)]``
    is integrated with ``n_nodes`` Gauss–Legendre nodes against the normal
    density.  (Plain Gauss–Hermite quadrature over the kink at the clip
    point errs by up to 10 % on steep curves such as gamma 0.2; this scheme
    stays within 0.05 % of brute-force integration at 64 nodes.)

    Examples
    --------
    >>> from camnoise.model.crf import CRF
    >>> tau = tau_white(CRF.linear(), 0.0, 0.01)
    >>> tau.shape, round(float(tau[128]), 6)
    ((256,), 0.01)
    """
    I = bin_centers() if intensity is None else np.asarray(intensity, dtype=np.float64)
    return _moments(crf, sigma_s, sigma_c, I, n_nodes)[1]


def _moments(
    crf: CRF, sigma_s: ArrayLike, sigma_c: ArrayLike, I: FloatArray, n_nodes: int
) -> tuple[FloatArray, FloatArray]:
    """Mean and std of ``f(clip(L + n))`` at clean intensities ``I`` (see tau_white)."""
    from scipy.special import ndtr

    ss, sc = np.broadcast_arrays(np.asarray(sigma_s, float), np.asarray(sigma_c, float))
    x, wl = _quadrature(n_nodes)
    L = crf.inverse(I)
    s = np.maximum(np.sqrt(L * ss[..., None] ** 2 + sc[..., None] ** 2), 1e-300)  # P + (K,)
    c0 = -L / s
    c1 = (1.0 - L) / s
    z0 = np.maximum(c0, -_ZMAX)
    z1 = np.minimum(c1, _ZMAX)
    half = 0.5 * (z1 - z0)
    zz = (0.5 * (z1 + z0))[..., None] + half[..., None] * x  # P + (K, n)
    ww = half[..., None] * wl * np.exp(-0.5 * zz * zz) / math.sqrt(2.0 * math.pi)
    # Clipped masses; tails beyond 8 sigma that are not clipped are dropped.
    p0 = np.where(c0 >= -_ZMAX, ndtr(c0), 0.0)
    p1 = np.where(c1 <= _ZMAX, ndtr(-c1), 0.0)
    f0 = float(crf.forward(0.0))
    f1 = float(crf.forward(1.0))
    Y = crf.forward(L[..., None] + s[..., None] * zz)
    W = ww.sum(axis=-1) + p0 + p1
    mean = ((Y * ww).sum(axis=-1) + f0 * p0 + f1 * p1) / W
    var = (
        (((Y - mean[..., None]) ** 2) * ww).sum(axis=-1)
        + (f0 - mean) ** 2 * p0
        + (f1 - mean) ** 2 * p1
    ) / W
    return mean, np.sqrt(np.maximum(var, 0.0))


def _on_mean_abscissa(mean: FloatArray, tau: FloatArray) -> tuple[FloatArray, np.ndarray]:
    """Re-index τ given by clean intensity onto bins of the noisy mean.

    Returns τ on the bin centres and which centres lie inside the range of
    the means (outside it, the end values are repeated).
    """
    order = np.argsort(mean, kind="stable")
    x = bin_centers()
    inside = (x >= mean.min()) & (x <= mean.max())
    return np.interp(x, mean[order], tau[order]), inside


_ABSCISSAE = ("clean", "mean")


def _check_abscissa(abscissa: Any) -> str:
    if abscissa not in _ABSCISSAE:
        msg = f"abscissa must be one of {_ABSCISSAE}, got {abscissa!r}"
        raise InvalidInputError(msg)
    return str(abscissa)


def _channels(n_channels: int) -> tuple[str, ...]:
    if n_channels == 3:
        return ("R", "G", "B")
    if n_channels == 1:
        return ("Y",)
    msg = f"n_channels must be 1 or 3, got {n_channels!r}"
    raise InvalidInputError(msg)


def true_nlf(
    crf: CRF | int | str,
    sigma_s: float,
    sigma_c: float,
    *,
    demosaic: bool = True,
    n_channels: int = 3,
    abscissa: str = "clean",
) -> NLF:
    """Compute the exact NLF of a simulated camera (Liu et al. 2006, eqs. 2-3).

    Parameters
    ----------
    crf : CRF, int or str
        Camera response (see :func:`simulate_noise`).
    sigma_s, sigma_c : float
        Noise parameters, >= 0, as in :func:`simulate_noise`.
    demosaic : bool
        Include the bilinear RGGB demosaic factor per channel
        (:data:`DEMOSAIC_FACTORS`); needs ``n_channels=3``.
    n_channels : {3, 1}
        3 gives channels R, G, B; 1 gives ``("Y",)`` (white noise only).
    abscissa : {"clean", "mean"}
        ``"clean"`` (the paper's definition): bin k holds τ at the clean
        intensity ``I = f(L)``.  ``"mean"``: bin k holds τ at the *noisy mean*
        intensity ``E f(clip(L + n)) = I_k``, which is what a measurement that
        bins pixels by their observed mean (a stack, or a segment mean) sees;
        the two differ where f is curved or the noise is clipped (near 0 and
        1, and for large noise).  Bins whose mean no pixel can reach (clipping
        lifts the darkest mean above 0) repeat the end values and are marked
        ``valid=False``.

    Returns
    -------
    NLF
        ``method="true"``, σ of shape (n_channels, 256) on the bin centres,
        all bins valid (except unreachable end bins with ``abscissa="mean"``).
        Quantization noise is not included.

    Notes
    -----
    τ(I) = sqrt(Var f(clip(L + n_s + n_c))) with L = f^-1(I), computed by
    quadrature (:func:`tau_white`; within 0.05 % of brute-force integration),
    times the demosaic factor.  The demosaiced image is clipped to [0, 1] once
    more in :func:`simulate_noise`; that second clip, which matters only in
    the first and last few bins, is not modelled.

    Examples
    --------
    >>> nlf = true_nlf("gamma2.2", 0.1, 0.02)
    >>> nlf.sigma.shape, nlf.channels
    ((3, 256), ('R', 'G', 'B'))
    """
    f = as_crf(crf)
    ss = check_sigma(sigma_s, "sigma_s")
    sc = check_sigma(sigma_c, "sigma_c")
    dem = _check_demosaic(demosaic)
    channels = _channels(n_channels)
    if dem and n_channels != 3:
        msg = "demosaic=True needs n_channels=3 (a grey camera has no colour filter array)"
        raise InvalidInputError(msg)
    inside = np.ones(N_BINS, dtype=bool)
    if _check_abscissa(abscissa) == "clean":
        tau = tau_white(f, ss, sc)
    else:
        mean, std = _moments(f, ss, sc, np.linspace(0.0, 1.0, 4097), QUAD_NODES)
        tau, inside = _on_mean_abscissa(mean, std)
    factors = np.array(DEMOSAIC_FACTORS if dem else (1.0,) * n_channels)
    sigma = factors[:, None] * tau[None, :]
    return NLF(
        bin_centers(),
        sigma,
        np.broadcast_to(inside, sigma.shape),
        channels=channels,
        method="true",
        params={
            "crf": f.name,
            "crf_index": f.index,
            "sigma_s": ss,
            "sigma_c": sc,
            "demosaic": dem,
            "demosaic_factors": factors.tolist(),
            "quadrature_nodes": QUAD_NODES,
            "abscissa": abscissa,
        },
    )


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
    ``n_rows`` × ``step_width`` pixels, goes through :func:`simulate_noise`;
    the std of (noisy − clean) over each step's interior (one pixel in from
    every step edge, so the demosaicer sees only that step) is the NLF value.

    Parameters
    ----------
    crf, sigma_s, sigma_c, demosaic, quantize
        As in :func:`simulate_noise` (``quantize`` defaults to None here, as
        :func:`true_nlf` excludes quantization).
    rng : int, Generator or None
        Random generator or seed.
    n_rows, step_width : int
        Size of each step; the samples per bin and channel are
        ``(n_rows - 2) * (step_width - 2)``.
    abscissa : {"clean", "mean"}
        Report each step's σ at its clean intensity (the bin centre), or at
        its measured noisy mean, interpolated onto the bin centres (see
        :func:`true_nlf`).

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
    absc = _check_abscissa(abscissa)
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
