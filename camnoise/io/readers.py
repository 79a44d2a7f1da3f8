"""Image readers: PNG/TIFF/JPEG (OpenCV), OpenEXR, camera raw (rawpy), FITS -> :class:`Frame`.

A Frame keeps the samples as stored and the affine map to normalized units:
``Frame.array`` is ``data / (2**bit_depth - 1)`` for 8/16-bit images,
``(data - black[site]) / (white - black[site])`` per CFA site for raw (after LibRaw's
linearization), the stored values for float TIFF and OpenEXR.  The built-ins are
:data:`READERS`; a reader plugin (``camnoise.readers``, ``docs/plugins.md``) adds one.
"""

from __future__ import annotations

import functools
import os
import re
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from struct import error as struct_error
from typing import Any

import numpy as np

from camnoise._entrypoints import Builtin, PluginInfo, usable
from camnoise._registry import sha256_file
from camnoise._typing import PathLike
from camnoise.errors import CamnoiseError, InvalidInputError, PluginError, ReadError
from camnoise.io._codecs import check_nonfinite, number_repeated, occupied_depth, quiet_stderr
from camnoise.io.fits import FITS_SUFFIXES, decode_fits

__all__ = ["RAW_SUFFIXES", "READERS", "Frame", "read_image", "read_raw", "read_stack"]

RAW_SUFFIXES = frozenset({
    ".dng", ".nef", ".nrw", ".cr2", ".cr3", ".crw", ".arw", ".srf", ".sr2", ".raf", ".orf",
    ".rw2", ".pef", ".srw", ".3fr", ".iiq", ".erf", ".kdc", ".mos", ".mrw", ".x3f", ".raw",
})
_NONFINITE = ("raise", "keep")
_RAW_MODES = ("cfa", "rgb")
_MAGIC_BYTES = 32


@dataclass(frozen=True, eq=False)
class Frame:
    """One decoded image: stored samples, the map to normalized units, metadata.

    Attributes
    ----------
    data : ndarray of shape (M, N), (M, N, C) or (M/2, N/2, 4)
        Samples as decoded, read-only; raw CFA frames hold the four Bayer sites.
    offset : ndarray of shape (C,) or ()
        Value subtracted before scaling (the black level for raw, else 0).
    scale : ndarray of shape (C,) or ()
        Factor applied after the offset (``1 / (white - black)`` for raw).
    meta : dict
        ``path``, ``format``, ``bit_depth``, ``channels``, black/white levels,
        ``iso``, ``exposure``, ``clip_low``/``clip_high`` ... where known.
    """

    data: np.ndarray
    offset: Any = field(default_factory=lambda: np.zeros(()))  # array_like -> ndarray
    scale: Any = field(default_factory=lambda: np.ones(()))
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        data = np.asarray(self.data)
        if data.ndim not in (2, 3):
            msg = f"Frame.data must have shape (M, N) or (M, N, C); got {data.shape}"
            raise InvalidInputError(msg)
        data = data.view()  # a read-only view; the caller's array keeps its flags
        data.flags.writeable = False
        object.__setattr__(self, "data", data)
        for name in ("offset", "scale"):
            v = np.array(getattr(self, name), dtype=np.float64)
            if v.ndim > 1 or (v.ndim == 1 and v.shape[0] != self.n_channels):
                msg = (f"Frame.{name} must be a scalar or have one value per channel "
                       f"({self.n_channels})")
                raise InvalidInputError(msg)
            v.flags.writeable = False
            object.__setattr__(self, name, v)

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of ``data``."""
        return tuple(self.data.shape)

    @property
    def n_channels(self) -> int:
        """Number of channels (1 for a 2-D frame)."""
        return 1 if self.data.ndim == 2 else int(self.data.shape[2])

    @property
    def channels(self) -> tuple[str, ...]:
        """Channel or CFA-site names."""
        names = self.meta.get("channels")
        if names and len(names) == self.n_channels:
            return tuple(str(n) for n in names)
        return _default_channel_names(self.n_channels)

    @functools.cached_property
    def array(self) -> np.ndarray:
        """The frame as float64 in normalized units (read-only, cached)."""
        out = self.to_float(np.float64)
        out.flags.writeable = False
        return out

    def to_float(self, dtype: Any = np.float64, rows: slice | None = None) -> np.ndarray:
        """Return ``(data - offset) * scale`` as a new ``dtype`` array (of ``rows`` only)."""
        d = self.data if rows is None else self.data[rows]
        out = d.astype(dtype, copy=True)
        if np.any(self.offset != 0):
            out -= self.offset.astype(dtype)
        if np.any(self.scale != 1):
            out *= self.scale.astype(dtype)
        return out


def _default_channel_names(c: int) -> tuple[str, ...]:
    return {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G1", "G2", "B")}.get(
        c, tuple(f"C{i}" for i in range(c)))


def _check_path(path: PathLike) -> Path:
    try:
        p = Path(path)
    except TypeError:
        msg = f"path must be a str or os.PathLike, got {type(path).__name__}"
        raise InvalidInputError(msg) from None
    if not p.exists():
        msg = f"cannot read {p}: no such file"
        raise ReadError(msg)
    if p.is_dir():
        msg = f"cannot read {p}: it is a directory, expected an image file"
        raise ReadError(msg)
    return p


def read_image(path: PathLike, *, bit_depth: int | None = None, raw_mode: str = "cfa",
               nonfinite: str = "raise", sha256: bool = False) -> Frame:
    """Read an image file into a :class:`Frame` (which reader: ``docs/plugins.md``).

    Parameters
    ----------
    path : str or Path
        PNG, TIFF, JPEG, ``.exr``, camera raw (see :func:`read_raw`), FITS, or
        a format a reader plugin claims.
    bit_depth : int, optional
        Declared bit depth of integer data (e.g. 12 in a 16-bit PNG); values are
        divided by ``2**bit_depth - 1``. Default: the container's depth.
    raw_mode : {"cfa", "rgb"}
        For raw files: keep the four CFA sites apart or develop to linear RGB.
    nonfinite : {"raise", "keep"}
        Float data with NaN or Inf: raise :class:`ReadError`, or keep them and
        count them in ``meta["n_nonfinite"]``.
    sha256 : bool
        Also record the file's SHA-256 in ``meta["sha256"]``.

    Returns
    -------
    Frame
        ``frame.array`` is float64 in normalized units (see the module notes).

    Raises
    ------
    ReadError
        Missing, corrupt or unsupported file, samples above the declared bit
        depth, or non-finite values with ``nonfinite="raise"``.  The message
        names the file.
    InvalidInputError
        Bad option values.
    PluginError
        A reader plugin raised something other than a camnoise error, or
        returned something other than a :class:`Frame`.

    Examples
    --------
    >>> import numpy as np, cv2, tempfile, os
    >>> d = tempfile.mkdtemp()
    >>> p = os.path.join(d, "a.png")
    >>> _ = cv2.imwrite(p, np.full((4, 5), 4095, np.uint16))
    >>> f = read_image(p, bit_depth=12)
    >>> f.shape, float(f.array.max()), f.meta["bit_depth"]
    ((4, 5), 1.0, 12)
    """
    for name, v, ok in (("nonfinite", nonfinite, _NONFINITE), ("raw_mode", raw_mode, _RAW_MODES)):
        if v not in ok:
            msg = f"{name} must be one of {ok}, got {v!r}"
            raise InvalidInputError(msg)
    p = _check_path(path)
    info, reader = _reader_for(p)
    try:
        # Recorded and warned again here, so that a reader's warnings point at our caller.
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            frame = reader(p, bit_depth=bit_depth, raw_mode=raw_mode, nonfinite=nonfinite)
    except (CamnoiseError, Warning):
        raise  # bad files keep their own message; so do warnings turned into errors
    except Exception as exc:
        msg = f"{info.label()} raised {type(exc).__name__} on {p}: {exc}"
        raise PluginError(msg) from exc
    for w in caught:
        warnings.warn(w.message, w.category, stacklevel=2)
    if not isinstance(frame, Frame):
        msg = f"{info.label()} returned a {type(frame).__name__} for {p}, expected a Frame"
        raise PluginError(msg)
    if sha256:
        frame.meta["sha256"] = sha256_file(p)
    return frame


def _reader_for(p: Path) -> tuple[PluginInfo, Any]:
    found = usable("reader", READERS)
    suffix = p.suffix.lower()
    for info, reader in found:
        if suffix and suffix in tuple(reader.suffixes):
            return info, reader
    try:
        with p.open("rb") as fh:
            head = fh.read(_MAGIC_BYTES)
    except OSError:
        head = b""
    for info, reader in found:
        if any(m and head.startswith(m) for m in tuple(reader.magic)):
            return info, reader
    return next(r for r in found if r[1] is READERS["raster"])


def read_stack(paths: Iterable[PathLike], *, bit_depth: int | None = None, raw_mode: str = "cfa",
               nonfinite: str = "raise", sha256: bool = False) -> Iterator[Frame]:
    """Read frames one at a time (a generator: never all frames in memory).

    Parameters
    ----------
    paths : iterable of str or Path
        Frame files in order.
    bit_depth, raw_mode, nonfinite, sha256
        As in :func:`read_image`.

    Yields
    ------
    Frame
        One per path, with ``meta["index"]`` its position in the stack; a
        :class:`ReadError` is raised when an unreadable frame is reached.
    """
    for k, path in enumerate(paths):
        frame = read_image(path, bit_depth=bit_depth, raw_mode=raw_mode, nonfinite=nonfinite,
                           sha256=sha256)
        frame.meta["index"] = k
        yield frame


_EXIF_SUFFIXES = frozenset({".jpg", ".jpeg", ".tif", ".tiff"})


def _exif(p: Path, meta: dict[str, Any]) -> None:
    """Add ISO and exposure (seconds) from EXIF when Pillow can read them (best effort)."""
    if p.suffix.lower() not in _EXIF_SUFFIXES:
        return
    from PIL import Image

    try:
        with Image.open(p) as im:
            exif = im.getexif()
            sub = exif.get_ifd(0x8769)  # Exif sub-IFD
    except (OSError, ValueError, SyntaxError):
        return
    exposure = sub.get(0x829A, exif.get(0x829A))  # ExposureTime
    iso = sub.get(0x8827, exif.get(0x8827))  # ISOSpeedRatings / PhotographicSensitivity
    if isinstance(iso, tuple | list):
        iso = iso[0] if iso else None
    try:
        if exposure is not None and float(exposure) > 0:
            meta["exposure"] = float(exposure)
        if iso is not None and float(iso) > 0:
            meta["iso"] = float(iso)
    except (TypeError, ValueError, ZeroDivisionError):
        return


def _too_many_pixels(p: Path) -> str:
    """Say how many pixels the header of ``p`` declares, and OpenCV's limit."""
    from PIL import Image

    limit = int(os.environ.get("OPENCV_IO_MAX_IMAGE_PIXELS", 1 << 30))
    size = "more pixels than that"
    try:
        with Image.open(p) as im:
            size = f"{im.size[0]} x {im.size[1]} = {im.size[0] * im.size[1]:,} pixels"
    except Image.DecompressionBombError as exc:  # Pillow's own guard says the count
        n = re.search(r"\((\d+) pixels\)", str(exc))
        size = f"{int(n.group(1)):,} pixels" if n else size
    except (OSError, ValueError):
        pass
    return (f"cannot read {p}: its header declares {size}, above the decoder's limit of "
            f"{limit:,} (a damaged header or a decompression bomb; the environment variable "
            "OPENCV_IO_MAX_IMAGE_PIXELS raises the limit)")


def _read_raster(p: Path, *, bit_depth: int | None = None, nonfinite: str = "raise",
                 **_: Any) -> Frame:
    """PNG, TIFF, JPEG, PNM and BMP through OpenCV (8/16-bit integer or float TIFF)."""
    import cv2

    with quiet_stderr() as codec_messages:
        try:
            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        except cv2.error as exc:  # pragma: no cover - depends on the OpenCV build
            img = None
            codec_messages.append(str(exc))
    if img is None:
        detail = " ".join(" ".join(codec_messages).split())
        if "MAX_IMAGE_PIXELS" in detail:  # OpenCV's decompression-bomb guard
            raise ReadError(_too_many_pixels(p))
        msg = (f"cannot read {p}: not a readable image (corrupt, truncated or an unsupported "
               "format; supported: PNG, TIFF, JPEG, EXR, camera raw)"
               + (f"; the decoder said: {detail[:200]}" if detail else ""))
        raise ReadError(msg)
    meta: dict[str, Any] = {"path": str(p), "format": p.suffix.lower().lstrip(".") or "unknown"}
    _exif(p, meta)
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
            meta["alpha_dropped"] = True
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB, dst=img)  # in place: no second buffer
        elif img.shape[2] == 1:
            img = img[:, :, 0]
    meta["channels"] = _default_channel_names(1 if img.ndim == 2 else img.shape[2])
    if np.issubdtype(img.dtype, np.floating):
        img = img.astype(np.float32, copy=False)
        meta.update(bit_depth=int(img.dtype.itemsize * 8), clip_low=None, clip_high=None)
        check_nonfinite(img, p, nonfinite, meta)
        return Frame(img, 0.0, 1.0, meta)
    if img.dtype not in (np.uint8, np.uint16):
        msg = f"cannot read {p}: unsupported sample type {img.dtype} (expected uint8/uint16/float)"
        raise ReadError(msg)
    container = int(img.dtype.itemsize * 8)
    vmax = int(img.max()) if img.size else 0
    depth = container if bit_depth is None else int(bit_depth)
    if bit_depth is None and container == 16:
        depth = occupied_depth(p, vmax, meta)
    if not 1 <= depth <= container:
        msg = f"bit_depth must be in 1..{container} for {p.name} ({img.dtype}), got {bit_depth}"
        raise InvalidInputError(msg)
    full = float(2**depth - 1)
    if vmax > full:
        msg = (f"cannot read {p}: a sample is {vmax}, above the declared {depth}-bit full "
               f"scale {int(full)}; check bit_depth")
        raise ReadError(msg)
    meta.update(bit_depth=depth, container_bits=container, clip_low=0.0, clip_high=full,
                white_level=full, black_level=0.0)
    return Frame(img, 0.0, 1.0 / full, meta)


def _read_exr(p: Path, *, nonfinite: str = "raise", **_: Any) -> Frame:
    """OpenEXR (half or float; RGB, Y or one channel), scene-referred values as stored."""
    import OpenEXR

    try:
        with OpenEXR.File(str(p), separate_channels=True) as f:
            header = dict(f.header())
            chans = {name: np.array(c.pixels) for name, c in f.channels().items()}
    except Exception as exc:  # OpenEXR raises plain RuntimeError/Exception on bad files
        msg = f"cannot read {p}: not a readable OpenEXR file ({exc})"
        raise ReadError(msg) from None
    names = list(chans)
    if all(n in chans for n in ("R", "G", "B")):
        use = ["R", "G", "B"]
    elif "Y" in chans:
        use = ["Y"]
    elif len(names) == 1:
        use = names
    else:
        msg = f"cannot read {p}: channels {sorted(names)} are neither RGB, Y nor a single channel"
        raise ReadError(msg)
    shapes = {chans[n].shape for n in use}
    if len(shapes) != 1:  # pragma: no cover - RGB subsampled differently is exotic
        msg = f"cannot read {p}: channels {use} have different resolutions {shapes}"
        raise ReadError(msg)
    planes = [chans[n].astype(np.float32) for n in use]
    img = planes[0] if len(planes) == 1 else np.stack(planes, axis=-1)
    dw = header.get("dataWindow")
    disp = header.get("displayWindow")
    meta: dict[str, Any] = {
        "path": str(p), "format": "exr", "channels": tuple(use),
        "exr_channels": tuple(sorted(names)),
        "bit_depth": 16 if chans[use[0]].dtype == np.float16 else 32,
        "data_window": None if dw is None else [[int(v) for v in w] for w in dw],
        "display_window": None if disp is None else [[int(v) for v in w] for w in disp],
        "clip_low": None, "clip_high": None}
    tiles = header.get("tiles")
    if tiles is not None:
        meta["tiled"] = True
        meta["level_mode"] = str(getattr(tiles, "mode", ""))
    if use == ["Y"] and any(n in chans for n in ("RY", "BY")):
        meta["chroma_dropped"] = True
    check_nonfinite(img, p, nonfinite, meta)
    return Frame(img, 0.0, 1.0, meta)


def read_raw(path: PathLike, *, mode: str = "cfa", sha256: bool = False) -> Frame:
    """Read a camera raw file with rawpy, as CFA planes or developed linear RGB.

    Parameters
    ----------
    path : str or Path
        A Bayer camera raw file (DNG, NEF, CR2, ARW, ...).
    mode : {"cfa", "rgb"}
        ``"cfa"``: the four Bayer sites, (M/2, N/2, 4), black and white levels in
        ``offset``/``scale``; ``"rgb"``: linear LibRaw development, uint16 (M, N, 3).
    sha256 : bool
        Record the file's SHA-256 in ``meta["sha256"]``.

    Raises
    ------
    ReadError
        Missing, corrupt or unsupported file; in ``"cfa"`` mode, a raw that
        is not a 2x2 Bayer mosaic (e.g. a film-scanner NEF with full RGB per
        pixel) — read those with ``mode="rgb"``.

    Notes
    -----
    LibRaw applies the file's linearization table; the step may vary with level.
    """
    if mode not in _RAW_MODES:
        msg = f"mode must be 'cfa' or 'rgb', got {mode!r}"
        raise InvalidInputError(msg)
    p = _check_path(path)
    frame = _read_raw(p, raw_mode=mode)
    if sha256:
        frame.meta["sha256"] = sha256_file(p)
    return frame


def _read_raw(p: Path, *, raw_mode: str = "cfa", **_: Any) -> Frame:
    """Camera raw files through rawpy/LibRaw, as CFA planes or developed linear RGB."""
    import rawpy

    try:
        raw = rawpy.imread(str(p))
    except (rawpy.LibRawError, OSError, ValueError) as exc:
        msg = (f"cannot read {p}: not a raw file rawpy/LibRaw can decode "
               f"({type(exc).__name__}: {exc})")
        raise ReadError(msg) from None
    with raw:
        meta: dict[str, Any] = {"path": str(p), "format": p.suffix.lower().lstrip(".")}
        try:
            other = raw.other
            if other.iso_speed > 0:
                meta["iso"] = float(other.iso_speed)
            if other.shutter_speed > 0:
                meta["exposure"] = float(other.shutter_speed)
        except (AttributeError, rawpy.LibRawError):  # pragma: no cover - older rawpy
            pass
        desc = raw.color_desc.decode("ascii", "replace")
        meta["color_desc"] = desc
        meta["raw_type"] = str(raw.raw_type)
        if raw_mode == "rgb":
            try:
                rgb = raw.postprocess(gamma=(1, 1), no_auto_bright=True, output_bps=16,
                                      use_camera_wb=True)
            except rawpy.LibRawError as exc:
                msg = f"cannot develop {p}: {exc}"
                raise ReadError(msg) from None
            meta.update(channels=("R", "G", "B"), bit_depth=16, black_level=0.0,
                        white_level=65535.0, clip_low=0.0, clip_high=65535.0, developed=True)
            return Frame(np.array(rgb, dtype=np.uint16, copy=True), 0.0, 1.0 / 65535.0, meta)
        pattern = raw.raw_pattern
        if raw.raw_type != rawpy.RawType.Flat or pattern is None or np.shape(pattern) != (2, 2):
            msg = (f"cannot read {p} as CFA planes: it is not a 2x2 Bayer mosaic "
                   f"(raw type {raw.raw_type}, pattern "
                   f"{None if pattern is None else np.shape(pattern)}); "
                   "read it with mode='rgb'")
            raise ReadError(msg)
        sites = [int(c) for c in np.array(pattern).ravel()]
        img = np.array(raw.raw_image_visible, copy=True)  # view valid only while open
        blacks = [float(b) for b in raw.black_level_per_channel]
        white = float(raw.white_level)
        masked = _masked_pixels(raw.raw_image, raw.sizes)
    rows, cols = (img.shape[0] // 2) * 2, (img.shape[1] // 2) * 2
    data = np.stack([img[i:rows:2, j:cols:2] for i in range(2) for j in range(2)], axis=-1)
    names = number_repeated([desc[c] if c < len(desc) else f"C{c}" for c in sites])
    site_black = [blacks[c] if c < len(blacks) else blacks[0] for c in sites]
    black = np.array(site_black)
    if np.any(white <= black):
        msg = f"cannot read {p}: white level {white} is not above the black levels {site_black}"
        raise ReadError(msg)
    meta.update(channels=names, cfa_pattern="".join(n[0] for n in names), black_level=site_black,
                white_level=white, bit_depth=int(np.ceil(np.log2(white + 1))), clip_low=0.0,
                clip_high=white, **_camera(p))
    if masked is not None and all(abs(m - b) < 0.05 * (white - b)
                                  for m, b in zip(masked["mean"], site_black, strict=True)):
        meta["masked"] = masked  # optically black: within 5 % of full scale of black
    return Frame(data, black, 1.0 / (white - black), meta)


def _masked_pixels(full: np.ndarray, sz: Any) -> dict[str, list[float]] | None:
    """Mean, variance and count per CFA site (visible-area parity) of the masked margins."""
    mask = np.ones(full.shape, dtype=bool)
    mask[sz.top_margin : sz.top_margin + sz.height, sz.left_margin : sz.left_margin + sz.width] = 0
    r, c = np.nonzero(mask)
    site, v = ((r - sz.top_margin) % 2) * 2 + (c - sz.left_margin) % 2, full[r, c].astype(float)
    if r.size < 4000:
        return None
    return {"mean": [float(v[site == i].mean()) for i in range(4)],
            "var": [float(v[site == i].var()) for i in range(4)],
            "n": [int(np.sum(site == i)) for i in range(4)]}


def _camera(p: Path) -> dict[str, str]:
    """Maker, model (and a DNG's UniqueCameraModel) from a TIFF-based raw's IFD0, best effort."""
    from PIL import TiffImagePlugin

    try:
        with p.open("rb") as fh:
            ifd = TiffImagePlugin.ImageFileDirectory_v2(fh.read(8))
            fh.seek(ifd.next)
            ifd.load(fh)
    except (OSError, ValueError, SyntaxError, KeyError, struct_error):
        return {}
    return {k: str(ifd[t]).strip("\x00 ") for k, t in (("maker", 271), ("model", 272),
                                                       ("camera", 50708)) if str(ifd.get(t, ""))}


def _read_fits(p: Path, *, bit_depth: int | None = None, raw_mode: str = "cfa",
               nonfinite: str = "raise") -> Frame:
    """FITS frames (first image HDU) through astropy, the optional ``fits`` extra."""
    data, scale, meta = decode_fits(p, bit_depth=bit_depth, raw_mode=raw_mode,
                                    nonfinite=nonfinite)
    return Frame(data, 0.0, scale, meta)


#: The built-in readers by name; reader plugins add to them or replace one.
READERS: dict[str, Builtin] = {
    "raster": Builtin(
        _read_raster, "PNG, TIFF, JPEG, PNM, BMP through OpenCV",
        suffixes=(".png", ".tif", ".tiff", ".jpg", ".jpeg", ".pgm", ".ppm", ".pnm", ".pbm",
                  ".bmp"),
        magic=(b"\x89PNG\r\n\x1a\n", b"II*\x00", b"MM\x00*", b"\xff\xd8\xff", b"BM")),
    "exr": Builtin(_read_exr, "OpenEXR through the OpenEXR bindings", suffixes=(".exr",),
                   magic=(b"v/1\x01",)),
    # Raw containers are TIFF-like or vendor-specific: claimed by suffix only.
    "raw": Builtin(_read_raw, "camera raw (DNG, NEF, CR2, ARW, ...) through rawpy/LibRaw",
                   suffixes=tuple(sorted(RAW_SUFFIXES))),
    "fits": Builtin(_read_fits, "FITS frames through astropy (the optional 'fits' extra)",
                    suffixes=tuple(sorted(FITS_SUFFIXES)), magic=(b"SIMPLE  =",)),
}
