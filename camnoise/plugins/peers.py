"""Other published noise estimators as estimator plugins (``--method NAME``).

``skimage``
    :func:`skimage.restoration.estimate_sigma` (Donoho's wavelet MAD of the
    finest diagonal sub-band): one σ per channel, so the curve is flat.  The
    NLF says so: ``diagnostics["flat"]`` is True, ``diagnostics["sigma"]``
    holds the one σ per channel, and ``valid`` marks only the intensity bins
    between the image's 0.5th and 99.5th percentiles (the σ is an average over
    those pixels, not a measurement per bin).
``colom-buades``
    The Colom–Buades extension of Ponomarenko et al. (IPOL 2013,
    doi:10.5201/ipol.2013.45): a noise curve per channel from the
    ``ponomarenko`` package.  That package is GPL-licensed, so it is never a
    camnoise dependency; it is imported when the plugin runs, with an install
    hint if it is missing (building it needs FFTW: ``apt-get install
    libfftw3-dev; pip install ponomarenko``).

Both return an NLF on the shared 256-bin grid in normalized units; the
Colom–Buades curve is interpolated linearly between its own bin centres and
held constant beyond them (``valid`` only between them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from camnoise._typing import RNGLike
from camnoise.errors import InvalidInputError
from camnoise.nlf import NLF, bin_centers
from camnoise.plugins import PluginError

__all__ = ["ColomBuades", "ColomBuadesOptions", "Skimage", "colom_buades", "skimage"]

INSTALL_HINT = "apt-get install -y libfftw3-dev && pip install ponomarenko"


def _channels(n: int) -> tuple[str, ...]:
    return ("R", "G", "B") if n == 3 else tuple(f"C{i}" for i in range(n)) if n > 1 else ("Y",)


def as_float3(image: Any) -> np.ndarray:
    """Image (array or Frame) as float64 (M, N, C); integers scaled by the dtype's maximum."""
    a = np.asarray(getattr(image, "array", image))
    if np.issubdtype(a.dtype, np.integer):
        a = a.astype(np.float64) / float(np.iinfo(a.dtype).max)
    elif np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float64)
    else:
        msg = f"image must be a numeric array, got dtype {a.dtype}"
        raise InvalidInputError(msg)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or min(a.shape[:2]) < 8:
        msg = f"image must have shape (M, N) or (M, N, C) with M, N >= 8, got {a.shape}"
        raise InvalidInputError(msg)
    if not np.all(np.isfinite(a)):
        msg = "image holds NaN or Inf; expected finite values in normalized units"
        raise InvalidInputError(msg)
    return a


class Skimage:
    """scikit-image estimate_sigma (wavelet MAD): one σ per channel, a flat curve."""

    api_version = 1
    summary = "scikit-image estimate_sigma (wavelet MAD): one sigma per channel, a flat curve"

    def __call__(self, image: Any, /, *, rng: RNGLike = None, options: Any = None) -> NLF:
        """Estimate one σ per channel (``rng`` and ``options`` are not used)."""
        try:
            import pywt  # noqa: F401  (estimate_sigma needs it but scikit-image does not require it)
            from skimage.restoration import estimate_sigma
        except ImportError as exc:
            msg = (f"the skimage estimator needs scikit-image and PyWavelets ({exc}); install "
                   "them with: pip install scikit-image PyWavelets")
            raise PluginError(msg) from None
        if options is not None:
            msg = f"the skimage estimator takes no options, got {options!r}"
            raise InvalidInputError(msg)
        a = as_float3(image)
        x = bin_centers()
        sig = np.empty((a.shape[2], x.size))
        valid = np.zeros(sig.shape, dtype=bool)
        for c in range(a.shape[2]):
            s = float(estimate_sigma(a[:, :, c], channel_axis=None))
            sig[c] = s if np.isfinite(s) and s >= 0 else 0.0
            lo, hi = np.percentile(a[:, :, c], [0.5, 99.5])
            valid[c] = (x >= lo) & (x <= hi)
        return NLF(x, sig, valid, channels=_channels(a.shape[2]),
                   method="skimage.estimate_sigma",
                   diagnostics={"flat": True, "sigma": [float(v) for v in sig[:, 0]],
                                "note": "one sigma per channel (wavelet MAD), not a curve"})


@dataclass(frozen=True, kw_only=True)
class ColomBuadesOptions:
    """Options of the Colom–Buades estimator.

    Attributes
    ----------
    num_bins : int
        Intensity bins of the estimated curve (the IPOL code's default is 8).
    """

    num_bins: int = 8

    def __post_init__(self) -> None:
        if not isinstance(self.num_bins, int) or self.num_bins < 1:
            msg = f"num_bins must be a positive int, got {self.num_bins!r}"
            raise InvalidInputError(msg)


class ColomBuades:
    """Colom–Buades / Ponomarenko (IPOL 2013) noise curve per channel; GPL, optional."""

    api_version = 1
    summary = ("Colom-Buades / Ponomarenko noise curve (IPOL 2013); needs the GPL "
               "'ponomarenko' package")

    def __call__(self, image: Any, /, *, rng: RNGLike = None,
                 options: ColomBuadesOptions | None = None) -> NLF:
        """Estimate the curve per channel (``rng`` is not used; the method is deterministic).

        The C code expects intensities on the 0..255 scale (it has fixed
        thresholds), so the image is scaled by 255 and the curve scaled back.
        """
        o = ColomBuadesOptions() if options is None else options
        if not isinstance(o, ColomBuadesOptions):
            msg = f"options must be a ColomBuadesOptions, got {type(o).__name__}"
            raise InvalidInputError(msg)
        try:
            import ponomarenko
        except (ImportError, OSError) as exc:
            msg = (f"the colom-buades estimator needs the GPL 'ponomarenko' package, which "
                   f"is not importable ({exc}); install it with: {INSTALL_HINT}")
            raise PluginError(msg) from None
        a = as_float3(image)
        x = bin_centers()
        sig = np.zeros((a.shape[2], x.size))
        valid = np.zeros_like(sig, dtype=bool)
        for c in range(a.shape[2]):
            ch = np.ascontiguousarray(a[:, :, c] * 255.0, dtype=np.float32)
            b, s = ponomarenko.estimate_noise(ch, num_bins=o.num_bins)
            b = np.asarray(b, dtype=np.float64) / 255.0
            s = np.asarray(s, dtype=np.float64) / 255.0
            ok = np.isfinite(b) & np.isfinite(s) & (s > 0)
            if not ok.any():
                continue
            order = np.argsort(b[ok])
            sig[c] = np.interp(x, b[ok][order], s[ok][order])
            valid[c] = (x >= b[ok].min()) & (x <= b[ok].max())
        return NLF(x, sig, valid, channels=_channels(a.shape[2]), method="ponomarenko.colom2013",
                   params={"num_bins": o.num_bins})


skimage = Skimage()
colom_buades = ColomBuades()
