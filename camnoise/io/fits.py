"""FITS frames (astro and lab cameras) through ``astropy.io.fits`` (optional extra).

The first image HDU is read; integer data keep their exact values (unsigned
BZERO convention honoured), other BZERO/BSCALE give float64.  Float and scaled
data are normalized by ``2**bit_depth − 1``, else SATURATE or DATAMAX.  A
``BAYERPAT`` keyword makes ``raw_mode="cfa"`` split the mosaic into
``R, G1, G2, B``; ``EXPTIME``/``EXPOSURE`` and ``ISOSPEED``/``GAIN`` go into ``meta``.

References
----------
W. D. Pence et al., "Definition of the Flexible Image Transport System
(FITS), version 4.0", A&A 524, A42 (2010), §4.4.2 (BZERO/BSCALE), §5.2.5
(unsigned integers).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from camnoise.errors import InvalidInputError, ReadError
from camnoise.io._codecs import check_nonfinite, number_repeated

__all__ = ["FITS_SUFFIXES", "decode_fits"]

FITS_SUFFIXES = frozenset({".fits", ".fit", ".fts"})


def _integer_data(raw: np.ndarray, bzero: float, bscale: float) -> np.ndarray | None:
    """Exact unsigned integers for BITPIX 8/16/32 data, or None when they are scaled."""
    if bscale != 1 or not float(bzero).is_integer():
        return None
    if raw.dtype == np.uint8 and bzero == 0:
        return raw
    phys = raw.astype(np.int64) + int(bzero)
    if phys.size and int(phys.min()) < 0:
        return None
    top = int(phys.max()) if phys.size else 0
    return phys.astype(np.uint16 if top <= 0xFFFF else np.uint32)


def decode_fits(p: Path, *, bit_depth: int | None = None, raw_mode: str = "cfa",
                nonfinite: str = "raise") -> tuple[np.ndarray, float, dict[str, Any]]:
    """Decode an existing FITS file: the samples, their scale to normalized units, metadata.

    ``raw_mode="rgb"`` keeps a mosaic as one channel (FITS is not demosaiced here).
    """
    try:
        from astropy.io import fits
    except ImportError:
        msg = ("reading FITS needs astropy (optional): pip install 'camnoise[fits]' or "
               "pip install astropy")
        raise ReadError(msg) from None
    try:
        with fits.open(p, memmap=False, do_not_scale_image_data=True) as hdul:
            hdu = next((h for h in hdul if getattr(h, "data", None) is not None), None)
            if hdu is None or not getattr(hdu, "is_image", True):
                msg = f"cannot read {p}: no image data in any HDU"
                raise ReadError(msg)
            header = hdu.header
            raw = np.array(hdu.data, copy=True)
    except (OSError, ValueError, TypeError) as exc:
        msg = f"cannot read {p}: not a readable FITS file ({exc})"
        raise ReadError(msg) from None
    raw = raw.astype(raw.dtype.newbyteorder("="))  # FITS is big-endian
    if raw.ndim == 3 and raw.shape[0] in (3, 4):  # (planes, rows, cols) -> (rows, cols, planes)
        raw = np.moveaxis(raw, 0, -1)
    if raw.ndim not in (2, 3):
        msg = f"cannot read {p}: image of shape {raw.shape}; expected 2-D (or 3 colour planes)"
        raise ReadError(msg)
    bzero = float(header.get("BZERO", 0.0))
    bscale = float(header.get("BSCALE", 1.0))
    meta: dict[str, Any] = {"path": str(p), "format": "fits", "bitpix": int(header["BITPIX"])}
    for key, name in (("EXPTIME", "exposure"), ("EXPOSURE", "exposure"), ("ISOSPEED", "iso")):
        if key in header and name not in meta:
            try:
                meta[name] = float(header[key])
            except (TypeError, ValueError):
                pass
    if "GAIN" in header:
        meta["gain_keyword"] = header["GAIN"]
    if np.issubdtype(raw.dtype, np.integer):
        ints = _integer_data(raw, bzero, bscale)
        if ints is None and bscale == 1 and float(bzero).is_integer():
            msg = (f"cannot read {p}: negative sample values (BZERO {bzero:g}); "
                   "expected unsigned data")
            raise ReadError(msg)
        data = ints if ints is not None else raw.astype(np.float64) * bscale + bzero
    else:
        data = raw.astype(np.float64) * bscale + bzero if (bscale, bzero) != (1, 0) else raw
    if np.issubdtype(data.dtype, np.floating):
        check_nonfinite(data, p, nonfinite, meta)
        full = _float_full_scale(p, data, header, bit_depth)
        scale = 1.0 / full
        meta["clip_high"] = full if full != 1.0 else None
    else:
        bits = 8 * data.dtype.itemsize  # uint8/uint16/uint32
        depth = bit_depth or bits
        if depth < 1 or depth > bits:
            msg = f"bit_depth {depth} does not fit {data.dtype} FITS data"
            raise InvalidInputError(msg)
        top = int(data.max()) if data.size else 0
        if top > 2**depth - 1:
            msg = (
                f"cannot read {p}: sample {top} above bit depth {depth}; pass the right bit_depth"
            )
            raise ReadError(msg)
        scale = 1.0 / (2**depth - 1)
        meta.update(bit_depth=depth, clip_low=0, clip_high=2**depth - 1)
    pattern = str(header.get("BAYERPAT", "")).strip().upper()
    if pattern and raw_mode == "cfa" and data.ndim == 2:
        planes, names = _cfa_planes(p, data, pattern, header)
        meta.update(channels=names, cfa_pattern=pattern)
        return planes, scale, meta
    if data.ndim == 2:
        meta["channels"] = ("Y",)
    return data, scale, meta


def _float_full_scale(p: Path, data: np.ndarray, header: Any, bit_depth: int | None) -> float:
    if bit_depth is not None:
        return float(2**bit_depth - 1)
    for key in ("SATURATE", "DATAMAX"):
        if key in header and float(header[key]) > 0:
            return float(header[key])
    finite = data[np.isfinite(data)]
    if finite.size == 0 or float(finite.max()) <= 1.0:
        return 1.0
    msg = (
        f"cannot read {p}: float samples up to {float(finite.max()):.6g} and no SATURATE/DATAMAX "
        "keyword; pass bit_depth so that they can be normalized"
    )
    raise ReadError(msg)


def _cfa_planes(p: Path, data: np.ndarray, pattern: str, header: Any
                ) -> tuple[np.ndarray, tuple[str, ...]]:
    """Split a mosaic into its four CFA planes (raster order of the 2x2 pattern)."""
    if len(pattern) != 4 or set(pattern) - set("RGB"):
        msg = f"cannot read {p}: BAYERPAT {pattern!r}; expected four of R, G, B (e.g. RGGB)"
        raise ReadError(msg)
    dx = int(header.get("XBAYROFF", 0)) % 2
    dy = int(header.get("YBAYROFF", 0)) % 2
    rows, cols = ((data.shape[0] - dy) // 2) * 2, ((data.shape[1] - dx) // 2) * 2
    mosaic = data[dy : dy + rows, dx : dx + cols]
    planes = [mosaic[i::2, j::2] for i in range(2) for j in range(2)]
    return np.stack(planes, axis=-1), number_repeated(list(pattern))
