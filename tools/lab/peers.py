"""Other published noise estimators, as plain functions ``peer(image) -> NLF``.

``skimage``
    :func:`skimage.restoration.estimate_sigma` (Donoho's wavelet MAD of the
    finest diagonal sub-band): one σ per channel, so the curve is flat.  The
    NLF says so: ``diagnostics["flat"]`` is True, ``diagnostics["sigma"]``
    holds the one σ per channel, and ``valid`` marks only the intensity bins
    between the image's 0.5th and 99.5th percentiles (the σ is an average over
    those pixels, not a measurement per bin).  Needs scikit-image and PyWavelets
    (``pip install camnoise[peers]``).
``colom_buades``
    The Colom–Buades extension of Ponomarenko et al. (IPOL 2013,
    doi:10.5201/ipol.2013.45): a noise curve per channel from the
    ``ponomarenko`` package.  That package is GPL-licensed, so it is never a
    camnoise dependency; it is imported when the peer runs, with an install
    hint if it is missing (building it needs FFTW: ``apt-get install
    libfftw3-dev; pip install ponomarenko``).

Both return an NLF on camnoise's 256-bin grid in normalized units, so errors
are computed exactly as for camnoise's own estimate; the Colom–Buades curve is
interpolated linearly between its own bin centres and held constant beyond
them (``valid`` only between them).  Either can be registered as a camnoise
estimator plugin by an entry point (``camnoise.estimators``); the benchmarks
call them directly (:data:`PEERS`, :func:`available_peers`).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from camnoise import NLF, InvalidInputError
from camnoise.nlf import bin_centers
from lab.arrays import as_float3

__all__ = ["INSTALL_HINT", "PEERS", "PeerUnavailable", "available_peers", "colom_buades",
           "skimage"]

INSTALL_HINT = "apt-get install -y libfftw3-dev && pip install ponomarenko"


class PeerUnavailable(ImportError):
    """A peer's own package is not installed (the message says how to install it)."""


def _channels(n: int) -> tuple[str, ...]:
    return ("R", "G", "B") if n == 3 else tuple(f"C{i}" for i in range(n)) if n > 1 else ("Y",)


def skimage(image: Any, /, *, rng: Any = None, options: Any = None) -> NLF:
    """scikit-image estimate_sigma (wavelet MAD): one σ per channel, a flat curve.

    ``rng`` and ``options`` are not used (the plugin call signature).
    """
    try:
        import pywt  # noqa: F401  (estimate_sigma needs it but scikit-image does not require it)
        from skimage.restoration import estimate_sigma
    except ImportError as exc:
        msg = (f"the skimage peer needs scikit-image and PyWavelets ({exc}); install "
               "them with: pip install scikit-image PyWavelets")
        raise PeerUnavailable(msg) from None
    if options is not None:
        msg = f"the skimage peer takes no options, got {options!r}"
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
    return NLF(x, sig, valid, channels=_channels(a.shape[2]), method="skimage.estimate_sigma",
               diagnostics={"flat": True, "sigma": [float(v) for v in sig[:, 0]],
                            "note": "one sigma per channel (wavelet MAD), not a curve"})


def colom_buades(image: Any, /, *, rng: Any = None, num_bins: int = 8) -> NLF:
    """Colom–Buades / Ponomarenko (IPOL 2013) noise curve per channel; GPL, optional.

    ``num_bins`` is the number of intensity bins of the estimated curve (the IPOL
    code's default is 8); ``rng`` is not used (the method is deterministic).  The C
    code expects intensities on the 0..255 scale (it has fixed thresholds), so the
    image is scaled by 255 and the curve scaled back.
    """
    if isinstance(num_bins, bool) or not isinstance(num_bins, int) or num_bins < 1:
        msg = f"num_bins must be a positive int, got {num_bins!r}"
        raise InvalidInputError(msg)
    try:
        import ponomarenko
    except (ImportError, OSError) as exc:
        msg = (f"the colom-buades peer needs the GPL 'ponomarenko' package, which "
               f"is not importable ({exc}); install it with: {INSTALL_HINT}")
        raise PeerUnavailable(msg) from None
    a = as_float3(image)
    x = bin_centers()
    sig = np.zeros((a.shape[2], x.size))
    valid = np.zeros_like(sig, dtype=bool)
    for c in range(a.shape[2]):
        ch = np.ascontiguousarray(a[:, :, c] * 255.0, dtype=np.float32)
        b, s = ponomarenko.estimate_noise(ch, num_bins=num_bins)
        b = np.asarray(b, dtype=np.float64) / 255.0
        s = np.asarray(s, dtype=np.float64) / 255.0
        ok = np.isfinite(b) & np.isfinite(s) & (s > 0)
        if not ok.any():
            continue
        order = np.argsort(b[ok])
        sig[c] = np.interp(x, b[ok][order], s[ok][order])
        valid[c] = (x >= b[ok].min()) & (x <= b[ok].max())
    return NLF(x, sig, valid, channels=_channels(a.shape[2]), method="ponomarenko.colom2013",
               params={"num_bins": num_bins})


# --------------------------------------------------------------------------- benchmarks
#: Peer name in the benchmarks -> the function.
PEERS: dict[str, Callable[..., NLF]] = {"skimage": skimage, "ponomarenko": colom_buades}


def available_peers(names: list[str] | None = None) -> dict[str, Callable[[np.ndarray], NLF]]:
    """The peers of ``names`` (default all of :data:`PEERS`) that can run here.

    A peer runs if it estimates a small test image; a message on stderr names each
    one skipped and why.  Unknown names raise ``KeyError``.
    """
    probe = np.clip(0.5 + 0.02 * np.random.default_rng(0).standard_normal((64, 64)), 0, 1)
    out = {}
    for name in names or list(PEERS):
        peer = PEERS[name]
        try:
            peer(probe)
        except PeerUnavailable as exc:
            print(f"peer {name!r} skipped: {exc}", file=sys.stderr)
            continue
        out[name] = peer
    return out
