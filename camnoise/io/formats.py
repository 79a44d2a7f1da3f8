"""camnoise's own readers as reader plugins: raster (OpenCV), OpenEXR, raw (rawpy), FITS.

Registered in camnoise's ``pyproject.toml`` under ``camnoise.readers`` like
any third-party reader; :func:`camnoise.io.read_image` dispatches to them
through :mod:`camnoise.io.registry`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from camnoise.io.fits import FITS_SUFFIXES, decode_fits
from camnoise.io.readers import RAW_SUFFIXES, Frame, _read_cv2, _read_exr, read_raw

__all__ = ["ExrReader", "FitsReader", "RasterReader", "RawReader", "exr", "fits", "raster",
           "raw"]


class RasterReader:
    """PNG, TIFF, JPEG, PNM and BMP through OpenCV (8/16-bit integer or float TIFF)."""

    api_version = 1
    summary = "PNG, TIFF, JPEG, PNM, BMP through OpenCV"
    suffixes = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".pgm", ".ppm", ".pnm", ".pbm", ".bmp")
    magic = (b"\x89PNG\r\n\x1a\n", b"II*\x00", b"MM\x00*", b"\xff\xd8\xff", b"BM")

    def __call__(self, path: Path, /, **options: Any) -> Frame:
        """Read ``path`` (options used: ``bit_depth``, ``nonfinite``)."""
        return _read_cv2(path, bit_depth=options.get("bit_depth"),
                         nonfinite=options.get("nonfinite", "raise"))


class ExrReader:
    """OpenEXR (half or float; RGB, Y or one channel), scene-referred values as stored."""

    api_version = 1
    summary = "OpenEXR through the OpenEXR bindings"
    suffixes = (".exr",)
    magic = (b"v/1\x01",)

    def __call__(self, path: Path, /, **options: Any) -> Frame:
        """Read ``path`` (option used: ``nonfinite``)."""
        return _read_exr(path, nonfinite=options.get("nonfinite", "raise"))


class RawReader:
    """Camera raw files through rawpy/LibRaw, as CFA planes or developed linear RGB."""

    api_version = 1
    summary = "camera raw (DNG, NEF, CR2, ARW, ...) through rawpy/LibRaw"
    suffixes = tuple(sorted(RAW_SUFFIXES))
    magic = ()  # raw containers are TIFF-like or vendor-specific: claimed by suffix

    def __call__(self, path: Path, /, **options: Any) -> Frame:
        """Read ``path`` (option used: ``raw_mode``, default ``"cfa"``)."""
        return read_raw(path, mode=options.get("raw_mode", "cfa"))


class FitsReader:
    """FITS frames (first image HDU) through astropy, the optional ``fits`` extra."""

    api_version = 1
    summary = "FITS frames through astropy (the optional 'fits' extra)"
    suffixes = tuple(sorted(FITS_SUFFIXES))
    magic = (b"SIMPLE  =",)

    def __call__(self, path: Path, /, **options: Any) -> Frame:
        """Read ``path`` (options used: ``bit_depth``, ``raw_mode``, ``nonfinite``)."""
        data, scale, meta = decode_fits(path, bit_depth=options.get("bit_depth"),
                                        raw_mode=options.get("raw_mode", "cfa"),
                                        nonfinite=options.get("nonfinite", "raise"))
        return Frame(data, 0.0, scale, meta)


raster = RasterReader()
exr = ExrReader()
raw = RawReader()
fits = FitsReader()
