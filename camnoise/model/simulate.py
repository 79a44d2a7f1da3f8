"""CCD camera noise synthesis and the true noise level function (Liu et al. 2006, §3).

The camera (eq. 1) records ``I_N = f(clip(L + n_s + n_c, 0, 1))``, shot noise of
variance ``L σs²`` and independent noise ``σc²``.  With ``demosaic=True`` (Fig. 2b) the
noise goes through an RGGB mosaic and OpenCV's bilinear demosaicing on uint16 data (the
other demosaicers take 8-bit data, which would quantize the noise), which scales it by
:data:`DEMOSAIC_FACTORS` on smooth regions.  Units: normalized, [0, 1].
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from camnoise._typing import ArrayLike, FloatArray, RNGLike
from camnoise._validate import as_rng, check_image, check_sigma
from camnoise.errors import InvalidInputError
from camnoise.model.crf import CRF, as_crf
from camnoise.model.demosaic_truth import QUAD_NODES, clipped_moments, demosaic_moments
from camnoise.nlf import N_BINS, NLF, bin_centers

__all__ = [
    "DEMOSAIC_FACTORS",
    "QUAD_NODES",
    "bayer_mosaic",
    "demosaic_bilinear",
    "simulate_noise",
    "simulate_stack",
    "tau_white",
    "true_nlf",
]

#: Std factors of bilinear RGGB demosaicing on smooth regions, per channel R, G, B,
#: in the small-noise limit (:func:`true_nlf` is exact).
DEMOSAIC_FACTORS: tuple[float, float, float] = (0.75, math.sqrt(0.625), 0.75)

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
    return _demosaic16(mosaic).astype(np.float64) / 65535.0


def _demosaic16(mosaic: ArrayLike, *, inplace: bool = False) -> np.ndarray:
    """Return :func:`demosaic_bilinear` before the division: uint16 RGB (M, N, 3).

    ``inplace``: ``mosaic`` is a float64 array the caller no longer needs (it is
    clipped, scaled and rounded where it is).
    """
    import cv2

    m = np.asarray(mosaic, dtype=np.float64)
    m = np.clip(m, 0.0, 1.0, out=m if inplace else None)
    m *= 65535.0
    m16 = np.rint(m, out=m).astype(np.uint16)
    # OpenCV names Bayer patterns after the second row: RGGB is BayerBG (BayerRG swaps R, B)
    code = getattr(cv2, "COLOR_BayerRGGB2RGB", cv2.COLOR_BayerBG2RGB)
    return cv2.cvtColor(m16, code)


def _forward16(f: CRF) -> np.ndarray:
    """Return ``f.forward(v / 65535)`` for every uint16 v (65536,): a lookup table.

    Indexing it with demosaiced uint16 data gives exactly ``f.forward`` of
    :func:`demosaic_bilinear`, at a fraction of ``np.interp``'s cost per pixel.
    """
    return f.forward(np.arange(65536, dtype=np.float64) / 65535.0)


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
    return next(simulate_stack(image, crf=crf, sigma_s=sigma_s, sigma_c=sigma_c, n_frames=1,
                               demosaic=demosaic, quantize=quantize, rng=rng))


def simulate_stack(
    image: ArrayLike,
    *,
    crf: CRF | int | str,
    sigma_s: float,
    sigma_c: float,
    n_frames: int,
    demosaic: bool = True,
    quantize: int | None = 8,
    rng: RNGLike = None,
    out: np.ndarray | None = None,
) -> Iterator[FloatArray]:
    """Yield ``n_frames`` noisy frames of one clean image, as :func:`simulate_noise` would.

    Frame k equals the k-th of ``n_frames`` :func:`simulate_noise` calls with the same
    generator; shared work is done once.  Parameters as :func:`simulate_noise`; ``out``, a
    float64 array of the frames' shape, receives every frame in turn (no per-frame memory).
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
    # The camera interpolates its linear mosaic, then applies f; the noise is its noisy
    # output minus its noise-free output.
    if out is not None and (out.dtype != np.float64 or out.shape != shape_in):
        msg = f"out must be a float64 array of shape {shape_in}; got {out.dtype} {out.shape}"
        raise InvalidInputError(msg)
    L = f.inverse(bayer_mosaic(img) if dem else img)
    std = np.sqrt(L * ss * ss + sc * sc)
    if dem:
        lut = _forward16(f)
        clean = lut[_demosaic16(L)]
    noisy = np.empty_like(L)  # reused: fresh pages of a 10 MP frame cost more than the work
    buf = None if out is None else out.reshape(img.shape)
    for _ in range(n_frames):
        gen.standard_normal(L.shape, out=noisy)
        noisy *= std
        noisy += L
        np.clip(noisy, 0.0, 1.0, out=noisy)
        if dem:
            frame = np.take(lut, _demosaic16(noisy, inplace=True), out=buf, mode="clip")
            frame -= clean
            frame += img
        else:
            frame = f.forward(noisy)
            if buf is not None:
                buf[...] = frame.reshape(buf.shape)
                frame = buf
        np.clip(frame, 0.0, 1.0, out=frame)
        if q is not None:
            frame *= q
            np.rint(frame, out=frame)
            frame /= q
        yield frame.reshape(shape_in) if len(shape_in) in (2, 3) else frame


# ------------------------------------------------------------------------- true NLF
def tau_white(
    crf: CRF,
    sigma_s: ArrayLike,
    sigma_c: ArrayLike,
    *,
    intensity: ArrayLike | None = None,
    n_nodes: int = QUAD_NODES,
) -> FloatArray:
    """Return the std of ``f(clip(L + n))`` at each intensity, by Gaussian quadrature.

    Parameters
    ----------
    crf : CRF
        Camera response.
    sigma_s, sigma_c : array_like
        Noise parameters, >= 0, broadcast to a common shape P.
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
    Clipped masses are exact; the unclipped range uses Gauss–Legendre quadrature
    (:func:`~camnoise.model.demosaic_truth.clipped_moments`).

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
    """Return the mean and std of ``f(clip(L + n))`` at clean intensities ``I``."""
    ss, sc = np.broadcast_arrays(np.asarray(sigma_s, float), np.asarray(sigma_c, float))
    L = crf.inverse(I)
    s = np.sqrt(L * ss[..., None] ** 2 + sc[..., None] ** 2)  # P + (K,)
    mean, var = clipped_moments(crf, L, s, n_nodes=n_nodes)
    return mean, np.sqrt(var)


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
) -> NLF:
    """Compute the exact NLF of a simulated camera (Liu et al. 2006, eqs. 2-3).

    Parameters
    ----------
    crf : CRF, int or str
        Camera response (see :func:`simulate_noise`).
    sigma_s, sigma_c : float
        Noise parameters, >= 0, as in :func:`simulate_noise`.
    demosaic : bool
        The camera of :func:`simulate_noise` with bilinear RGGB demosaicing
        (exact, :func:`camnoise.model.demosaic_truth.demosaic_moments`); needs
        ``n_channels=3``.  ``False``: white noise.
    n_channels : {3, 1}
        3 gives channels R, G, B; 1 gives ``("Y",)`` (white noise only).

    Returns
    -------
    NLF
        ``method="true"``, σ of shape (n_channels, 256) at the clean intensities
        ``I = f(L)`` of the bin centres (the paper's definition), all bins valid.
        Quantization noise is not included.

    Notes
    -----
    White noise: :func:`tau_white`; demosaiced: :mod:`camnoise.model.demosaic_truth`.
    The 16-bit rounding and the final clip of :func:`simulate_noise` are not modelled.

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
    if dem:
        sigma = np.sqrt(demosaic_moments(f, ss, sc)[1])
    else:
        sigma = np.broadcast_to(tau_white(f, ss, sc), (n_channels, N_BINS)).copy()
    return NLF(
        bin_centers(),
        sigma,
        np.ones((n_channels, N_BINS), dtype=bool),
        channels=channels,
        method="true",
        params={
            "crf": f.name,
            "crf_index": f.index,
            "sigma_s": ss,
            "sigma_c": sc,
            "demosaic": dem,
            "demosaic_model": "bilinear RGGB, linear domain, exact" if dem else None,
            "quadrature_nodes": QUAD_NODES,
        },
    )

