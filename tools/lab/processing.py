"""In-camera processing simulator: processed noise, and its truth measured like a stack.

A camera does not hand over the sensor's white noise.  Between the sensor and
the JPEG it demosaics, white-balances and colour-corrects (which correlates the
channels), denoises (most in flat areas), applies a tone curve, sharpens (most
in textured areas) and compresses (JPEG quantizes high frequencies per 8x8
block, flat blocks lose the most).  After that the noise at one intensity
depends on where in the image it is, and no analytic NLF describes it.

Pipeline (:func:`render`)
-------------------------
1. Linear scene: ``L = f^-1(clean)`` with the pipeline's camera response f
   (a DoRF row, see :mod:`camnoise.model.crf`).
2. Raw: ``raw = clip(M^-1 L / wb, 0, 1)`` (undo the colour matrix M and the
   white-balance gains wb, both optional), sampled with an RGGB mosaic when a
   demosaicer is set.
3. Sensor noise in linear raw: ``raw + N(0, raw σs² + σc²)``, clipped to [0, 1]
   (Liu et al. 2006, eq. 1).
4. Demosaic (``"bilinear"``, ``"ea"``: OpenCV's edge-aware, both on 16 bits;
   ``"vng"``: OpenCV's variable number of gradients, which accepts 8-bit data
   only, so the mosaic is square-root companded to 8 bits first, as many raw
   formats store it), or none (independent noise per pixel and channel).
5. ``lin = M (wb · raw)``, clipped to [0, 1]; tone curve ``f``.
6. Spatially adaptive denoising (a Lee / local Wiener filter): each channel
   moves towards its local mean by ``denoise · min(1, τ²/v)``, where v is the
   local variance and τ the camera's own noise level at that intensity (a
   camera's denoiser is tuned with its noise profile): full strength in flat
   areas, almost none on texture and edges.
7. Unsharp mask with gain ``sharpen · (1 − min(1, τ²/v))``: none in flat areas,
   full strength on texture.
8. 8-bit output, through JPEG at ``jpeg_quality`` (OpenCV, 4:2:0 chroma
   subsampling) when set.

Truth (:func:`measure_processed_truth`)
---------------------------------------
Once denoising, sharpening or JPEG are on, the truth is measured, not derived:
the same clean image is rendered with N independent noise draws and σ per
intensity bin is taken from (frame − mean over frames), pooled over frames
and pixels with the (N − 1) correction, binned by the mean's intensity (32
bins, bins with at least 300 pixels: the project's real-pairs protocol), so
simulator figures and real-pair figures mean the same thing.  With every
processing step off this agrees with :func:`camnoise.model.simulate.true_nlf`
(plus 8-bit quantization) within its sampling error where the response is
locally linear over the noise (both demosaic the linear mosaic before the
response).

Note OpenCV names Bayer patterns after the second row: the RGGB mosaic of
:func:`camnoise.model.simulate.bayer_mosaic` is converted with the ``BayerBG``
codes (``COLOR_BayerBG2RGB``, ``_EA``, ``_VNG``); the ``BayerRG`` codes would
swap R and B.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from camnoise import InvalidInputError
from camnoise.model.crf import CRF, as_crf
from camnoise.model.simulate import DEMOSAIC_FACTORS, bayer_mosaic, tau_white
from lab.arrays import ArrayLike, FloatArray, RNGLike, as_float3

__all__ = [
    "DEMOSAICERS",
    "DENOISERS",
    "QUANTIZATION_SIGMA",
    "TYPICAL_COLOR_MATRIX",
    "ProcessedTruth",
    "ProcessingPipeline",
    "measure_processed_truth",
    "noise_field_stats",
    "render",
    "render_with_mean",
]

#: Demosaicers of :class:`ProcessingPipeline` (None: no colour filter array).
DEMOSAICERS: tuple[str, ...] = ("bilinear", "ea", "vng")

#: Adaptive denoisers of :class:`ProcessingPipeline`: ``"lee"`` the local Wiener filter
#: (strength by local variance against the camera's τ), ``"nlm"`` OpenCV's non-local
#: means (h = 1.2 τ), ``"bilateral"`` OpenCV's bilateral filter (range σ 2.5 τ, 5 px),
#: ``"wavelet"`` scikit-image's BayesShrink wavelet shrinkage (σ = τ, soft, per subband).
DENOISERS: tuple[str, ...] = ("lee", "nlm", "bilateral", "wavelet")

#: A camera-to-sRGB-like colour matrix (rows sum to 1, so grey stays grey);
#: of the size of real cameras' matrices (off-diagonal terms up to −0.5).
TYPICAL_COLOR_MATRIX: tuple[tuple[float, float, float], ...] = (
    (1.6, -0.5, -0.1),
    (-0.25, 1.45, -0.2),
    (0.0, -0.5, 1.5),
)

#: Std of 8-bit rounding in normalized units, 1 / (255 √12).
QUANTIZATION_SIGMA = 1.0 / (255.0 * math.sqrt(12.0))

_DENOISE_SIGMA = 1.5  # Gaussian σ (pixels) of the local mean and variance windows


def _sigma(value: Any, name: str) -> float:
    """A noise parameter: a finite number >= 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and v >= 0):
        msg = f"{name} must be a finite number >= 0, got {value!r}"
        raise InvalidInputError(msg)
    return v


def _float_array(value: Any) -> np.ndarray:
    """``value`` as a float array; an empty one when it is not numeric (caller reports)."""
    try:
        return np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        return np.zeros(0)


def _as_matrix(value: Any, name: str) -> tuple[tuple[float, float, float], ...] | None:
    if value is None:
        return None
    a = _float_array(value)
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        msg = f"{name} must be a finite 3x3 matrix (or None); got {value!r}"
        raise InvalidInputError(msg)
    if abs(np.linalg.det(a)) < 1e-6:
        msg = f"{name} must be invertible; got determinant {np.linalg.det(a):.3g}"
        raise InvalidInputError(msg)
    r0, r1, r2 = ((float(r[0]), float(r[1]), float(r[2])) for r in a)
    return (r0, r1, r2)


def _as_gains(value: Any) -> tuple[float, float, float] | None:
    if value is None:
        return None
    a = _float_array(value)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(a < 1.0):
        msg = (
            "white_balance must be three finite gains >= 1 (R, G, B; the raw channel is "
            f"divided by its gain, as a sensor sees less of it); got {value!r}"
        )
        raise InvalidInputError(msg)
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class ProcessingPipeline:
    """Settings of the simulated camera: sensor noise and in-camera processing.

    Every processing step is optional; with ``demosaic="bilinear"`` and every
    other step off the output is that of
    :func:`camnoise.model.simulate.simulate_noise` with ``demosaic=True`` (but
    rendered through the mosaic, not added as a difference).

    Attributes
    ----------
    crf : int or str
        Camera response: a 0-based DoRF row or a name accepted by
        :func:`camnoise.model.crf.get_crf` (e.g. ``"gamma2.2"``).
    sigma_s, sigma_c : float
        Shot-noise scale and independent noise std, >= 0, in linear raw
        units (as in :func:`camnoise.model.simulate.simulate_noise`).
    demosaic : {"bilinear", "ea", "vng"} or None
        RGGB demosaicer, or None for independent noise per pixel and channel.
    white_balance : tuple of 3 float or None
        Gains >= 1 per R, G, B applied to the raw channels.
    color_matrix : 3x3 tuple or None
        Raw (white-balanced) to output linear RGB; see
        :data:`TYPICAL_COLOR_MATRIX`.
    denoise : float
        Strength of the adaptive denoiser in [0, 1] (0: off; 1: the denoiser's
        output; for ``"lee"`` flat areas are replaced by their local mean).
    denoiser : {"lee", "nlm", "bilateral", "wavelet"}
        The adaptive denoiser (:data:`DENOISERS`); each is strongest where the
        image is flat.
    chroma_denoise : float or None
        Strength in [0, 1] on the chroma planes (YCbCr, BT.601) when set, the
        luma plane getting ``denoise`` (phones denoise chroma hardest); None
        denoises R, G, B alike.
    tone_mapping : float
        Local shadow lift in [0, 1] after the denoiser: each pixel × ``(0.35 /
        b)^t`` (b its 10-px blurred luma, gain clipped to [1, 4]), as phones'
        local tone mapping brightens dark regions and the noise with them.
    sharpen : float
        Unsharp-mask amount >= 0 on textured areas (0: off; 1 doubles the
        detail above the blur).
    sharpen_radius : float
        Gaussian σ of the unsharp mask, pixels.
    jpeg_quality : int or None
        JPEG quality 1-100, or None for plain 8-bit rounding.
    """

    crf: int | str = 59
    sigma_s: float = 0.06
    sigma_c: float = 0.01
    demosaic: str | None = "bilinear"
    white_balance: tuple[float, float, float] | None = None
    color_matrix: tuple[tuple[float, float, float], ...] | None = None
    denoise: float = 0.0
    denoiser: str = "lee"
    chroma_denoise: float | None = None
    tone_mapping: float = 0.0
    sharpen: float = 0.0
    sharpen_radius: float = 1.0
    jpeg_quality: int | None = None

    def __post_init__(self) -> None:
        if isinstance(self.crf, bool) or not isinstance(self.crf, int | str | np.integer):
            msg = f"crf must be a DoRF row (int) or a curve name (str); got {self.crf!r}"
            raise InvalidInputError(msg)
        if isinstance(self.crf, np.integer):
            object.__setattr__(self, "crf", int(self.crf))
        as_crf(self.crf)  # raises on an unknown curve
        object.__setattr__(self, "sigma_s", _sigma(self.sigma_s, "sigma_s"))
        object.__setattr__(self, "sigma_c", _sigma(self.sigma_c, "sigma_c"))
        if self.demosaic is not None and self.demosaic not in DEMOSAICERS:
            msg = f"demosaic must be one of {DEMOSAICERS} or None; got {self.demosaic!r}"
            raise InvalidInputError(msg)
        object.__setattr__(self, "white_balance", _as_gains(self.white_balance))
        object.__setattr__(self, "color_matrix", _as_matrix(self.color_matrix, "color_matrix"))
        if self.denoiser not in DENOISERS:
            msg = f"denoiser must be one of {DENOISERS}; got {self.denoiser!r}"
            raise InvalidInputError(msg)
        if self.chroma_denoise is None:
            names: tuple[tuple[str, float], ...] = ()
        else:
            names = (("chroma_denoise", 1.0),)
        for name, hi in (("denoise", 1.0), ("sharpen", 10.0), ("tone_mapping", 1.0), *names):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v <= hi:
                msg = f"{name} must be a number in [0, {hi:g}]; got {v!r}"
                raise InvalidInputError(msg)
            object.__setattr__(self, name, float(v))
        r = self.sharpen_radius
        if isinstance(r, bool) or not isinstance(r, int | float) or not 0.3 <= r <= 10:
            msg = f"sharpen_radius must be a number of pixels in [0.3, 10]; got {r!r}"
            raise InvalidInputError(msg)
        object.__setattr__(self, "sharpen_radius", float(r))
        q = self.jpeg_quality
        if q is not None and (isinstance(q, bool) or not isinstance(q, int | np.integer)
                              or not 1 <= q <= 100):
            msg = f"jpeg_quality must be an integer in [1, 100] or None; got {q!r}"
            raise InvalidInputError(msg)
        if q is not None:
            object.__setattr__(self, "jpeg_quality", int(q))

    def label(self) -> str:
        """Return a short human-readable name of the settings, for tables."""
        parts = [self.demosaic or "nocfa"]
        if self.color_matrix is not None or self.white_balance is not None:
            parts.append("ccm")
        if self.denoise or self.chroma_denoise:
            name = "dn" if self.denoiser == "lee" else self.denoiser
            parts.append(f"{name}{self.denoise:g}")
            if self.chroma_denoise is not None:
                parts.append(f"c{self.chroma_denoise:g}")
        if self.tone_mapping:
            parts.append(f"tm{self.tone_mapping:g}")
        if self.sharpen:
            parts.append(f"sh{self.sharpen:g}")
        if self.jpeg_quality is not None:
            parts.append(f"q{self.jpeg_quality}")
        return "+".join(parts)


@dataclass(frozen=True, eq=False)
class ProcessedTruth:
    """NLF of a processed camera measured from N renders of one scene.

    Attributes
    ----------
    edges : ndarray of shape (n_bins + 1,)
        Intensity bin edges of the mean image, normalized units.
    sigma : ndarray of shape (3, n_bins)
        σ of (frame − mean over frames) per bin, pooled over frames and
        pixels with the (N − 1) correction; NaN in bins with fewer than
        ``min_count`` pixels.
    count : ndarray of shape (3, n_bins), int
        Pixels of the mean image per bin.
    n_frames : int
        Renders N.
    min_count : int
        Fewest pixels of a reported bin.
    pipeline : ProcessingPipeline
        The settings rendered.
    """

    edges: np.ndarray
    sigma: np.ndarray
    count: np.ndarray
    n_frames: int
    min_count: int
    pipeline: ProcessingPipeline
    channels: tuple[str, ...] = ("R", "G", "B")

    def __post_init__(self) -> None:
        for name in ("edges", "sigma", "count"):
            a = np.array(getattr(self, name))
            a.flags.writeable = False
            object.__setattr__(self, name, a)


# ------------------------------------------------------------------------- steps
def _demosaic(mosaic: FloatArray, method: str) -> FloatArray:
    import cv2

    m = np.clip(mosaic, 0.0, 1.0)
    if method == "vng":
        m8 = np.rint(np.sqrt(m) * 255.0).astype(np.uint8)
        rgb8 = cv2.cvtColor(m8, cv2.COLOR_BayerBG2RGB_VNG)
        return np.square(rgb8.astype(np.float64) / 255.0)
    code = cv2.COLOR_BayerBG2RGB_EA if method == "ea" else cv2.COLOR_BayerBG2RGB
    m16 = np.rint(m * 65535.0).astype(np.uint16)
    return cv2.cvtColor(m16, code).astype(np.float64) / 65535.0


def _blur(a: FloatArray, sigma: float) -> FloatArray:
    import cv2

    out = cv2.GaussianBlur(a, (0, 0), sigmaX=sigma, sigmaY=sigma,
                           borderType=cv2.BORDER_REFLECT)
    return np.asarray(out, dtype=np.float64)


def _flatness(img: FloatArray, tau_of: Any) -> tuple[FloatArray, FloatArray]:
    """Local mean and min(1, τ²/v) per pixel and channel (1 in flat areas, → 0 on texture)."""
    mean = _blur(img, _DENOISE_SIGMA)
    var = np.maximum(_blur(img * img, _DENOISE_SIGMA) - mean * mean, 0.0)
    tau2 = np.square(tau_of(mean))
    flat = np.minimum(1.0, tau2 / np.maximum(var, 1e-12))
    return mean, flat


_LUMA = np.array([0.299, 0.587, 0.114])
_TO_YCC = np.array([[0.299, 0.587, 0.114], [-0.168736, -0.331264, 0.5],
                    [0.5, -0.418688, -0.081312]])


def _filter_plane(a: FloatArray, method: str, tau: float) -> FloatArray:
    """One plane (M, N) through an edge-preserving denoiser tuned to noise σ ``tau``."""
    import cv2

    if method == "nlm":
        lo, hi = float(a.min()), float(a.max())
        span = max(hi - lo, 1e-6)
        u8 = np.rint((a - lo) / span * 255.0).astype(np.uint8)
        h = float(np.clip(1.2 * tau / span * 255.0, 0.5, 60.0))
        out = cv2.fastNlMeansDenoising(u8, None, h=h, templateWindowSize=7,
                                       searchWindowSize=21)
        return out.astype(np.float64) / 255.0 * span + lo
    if method == "bilateral":
        out = cv2.bilateralFilter(a.astype(np.float32), d=5, sigmaColor=2.5 * tau,
                                  sigmaSpace=1.5)
        return np.asarray(out, dtype=np.float64)
    from skimage.restoration import denoise_wavelet

    return np.asarray(denoise_wavelet(a, sigma=tau, mode="soft", method="BayesShrink",
                                      rescale_sigma=True), dtype=np.float64)


def _adaptive_denoise(img: FloatArray, p: ProcessingPipeline, tau_of: Any) -> FloatArray:
    """The pipeline's denoiser on RGB, or on luma and chroma with their own strengths."""
    ycc = p.chroma_denoise is not None
    planes = img @ _TO_YCC.T if ycc else img
    chroma = p.denoise if p.chroma_denoise is None else p.chroma_denoise
    strength = np.array([p.denoise, chroma, chroma] if ycc else [p.denoise] * 3)
    if p.denoiser == "lee":
        mean, flat = _flatness(img, tau_of)
        if ycc:
            mean = mean @ _TO_YCC.T
            flat = np.repeat(flat.min(axis=2, keepdims=True), 3, axis=2)
        out = planes + strength * flat * (mean - planes)
    else:
        tau = float(np.median(tau_of(img)))
        den = np.stack([_filter_plane(planes[..., c], p.denoiser, tau) for c in range(3)], -1)
        out = planes + strength * (den - planes)
    return out @ np.linalg.inv(_TO_YCC).T if ycc else out


def _jpeg(img8: np.ndarray, quality: int) -> np.ndarray:
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img8[:, :, ::-1]),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 BGR image
        msg = "OpenCV failed to encode the JPEG"
        raise InvalidInputError(msg)
    dec = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if dec is None:  # pragma: no cover - decoding what OpenCV just encoded
        msg = "OpenCV failed to decode the JPEG"
        raise InvalidInputError(msg)
    return np.ascontiguousarray(dec[:, :, ::-1])


def _uniform_interp(x: FloatArray, table: np.ndarray, lo: float, hi: float) -> FloatArray:
    """Piecewise-linear ``table`` sampled uniformly on [lo, hi], at ``x`` (clipped).

    What ``np.interp`` gives on a uniform grid, by direct indexing instead of a
    binary search (the renders evaluate it on every pixel many times).
    """
    n = table.size - 1
    t = (np.clip(x, lo, hi) - lo) * (n / (hi - lo))
    i = np.minimum(t.astype(np.int64), n - 1)
    w = t - i
    return table[i] * (1.0 - w) + table[i + 1] * w


def _noise_profile(p: ProcessingPipeline, f: CRF) -> Any:
    """τ(I) of the camera before processing (what its denoiser is tuned with)."""
    tau = tau_white(f, p.sigma_s, p.sigma_c)
    if p.demosaic is not None:
        tau = tau * float(np.mean(DEMOSAIC_FACTORS))
    half = 0.5 / tau.size

    def tau_of(i: FloatArray) -> FloatArray:
        return _uniform_interp(i, tau, half, 1.0 - half)

    return tau_of


def _render_one(L: FloatArray, p: ProcessingPipeline, f: CRF, tau_of: Any,
                gen: np.random.Generator) -> np.ndarray:
    """One frame from the linear scene ``L = f^-1(clean)``."""
    M = np.array(p.color_matrix) if p.color_matrix is not None else None
    wb = np.array(p.white_balance) if p.white_balance is not None else None
    raw = L
    if M is not None:
        raw = raw @ np.linalg.inv(M).T
    if wb is not None:
        raw = raw / wb
    raw = np.clip(raw, 0.0, 1.0)
    if p.demosaic is not None:
        raw = bayer_mosaic(raw)
    std = np.sqrt(raw * p.sigma_s**2 + p.sigma_c**2)
    noisy = np.clip(raw + std * gen.standard_normal(raw.shape), 0.0, 1.0)
    lin = _demosaic(noisy, p.demosaic) if p.demosaic is not None else noisy
    if wb is not None:
        lin = lin * wb
    if M is not None:
        lin = lin @ M.T
    out = _uniform_interp(lin, f.samples, 0.0, 1.0)  # f.forward, by direct indexing
    if p.denoise > 0 or p.chroma_denoise:
        out = _adaptive_denoise(out, p, tau_of)
    if p.tone_mapping > 0:
        base = _blur(out @ _LUMA, 10.0)
        gain = np.clip((0.35 / np.maximum(base, 1e-3)) ** p.tone_mapping, 1.0, 4.0)
        out = out * gain[..., None]
    if p.sharpen > 0:
        _, flat = _flatness(out, tau_of)
        detail = out - _blur(out, p.sharpen_radius)
        out = out + p.sharpen * (1.0 - flat) * detail
    img8 = np.rint(np.clip(out, 0.0, 1.0) * 255.0).astype(np.uint8)
    if p.jpeg_quality is not None:
        img8 = _jpeg(img8, p.jpeg_quality)
    return img8


def _check_clean(image: ArrayLike) -> FloatArray:
    img = as_float3(image, min_size=16, name="the clean image")
    if img.shape[2] != 3:
        msg = f"the clean image must be RGB of shape (M, N, 3); got shape {np.shape(image)}"
        raise InvalidInputError(msg)
    if img.min() < 0 or img.max() > 1:
        msg = f"the clean image must lie in [0, 1], got [{img.min():.4g}, {img.max():.4g}]"
        raise InvalidInputError(msg)
    return np.ascontiguousarray(img)


def render(image: ArrayLike, *, pipeline: ProcessingPipeline,
           rng: RNGLike = None) -> np.ndarray:
    """Render a clean image through the simulated camera: one noisy 8-bit frame.

    Parameters
    ----------
    image : array_like of shape (M, N, 3)
        Clean RGB image (float in [0, 1] or uint8/uint16), M, N >= 16.
    pipeline : ProcessingPipeline
        Camera noise and processing settings.
    rng : int, Generator or None
        Random generator or seed of the noise draw.

    Returns
    -------
    ndarray of shape (M, N, 3), uint8
        The processed noisy frame.

    Raises
    ------
    InvalidInputError
        A clean image that is not RGB, too small, non-finite or out of range;
        ``pipeline`` not a :class:`ProcessingPipeline`.

    Examples
    --------
    >>> import numpy as np
    >>> img = np.full((32, 32, 3), 0.5)
    >>> p = ProcessingPipeline(crf="gamma2.2", denoise=0.5, jpeg_quality=90)
    >>> render(img, pipeline=p, rng=1).dtype
    dtype('uint8')
    """
    if not isinstance(pipeline, ProcessingPipeline):
        msg = f"pipeline must be a ProcessingPipeline; got {type(pipeline).__name__}"
        raise InvalidInputError(msg)
    clean = _check_clean(image)
    f = as_crf(pipeline.crf)
    return _render_one(f.inverse(clean), pipeline, f, _noise_profile(pipeline, f),
                       np.random.default_rng(rng))


def measure_processed_truth(
    image: ArrayLike,
    *,
    pipeline: ProcessingPipeline,
    n_frames: int = 16,
    n_bins: int = 32,
    min_count: int = 300,
    rng: RNGLike = None,
) -> tuple[np.ndarray, ProcessedTruth]:
    """Render a scene ``n_frames`` times and measure its NLF the way a stack does.

    Parameters
    ----------
    image : array_like of shape (M, N, 3)
        Clean RGB image (float in [0, 1] or uint8/uint16).
    pipeline : ProcessingPipeline
        Camera noise and processing settings.
    n_frames : int
        Independent renders N >= 2 (16-32 keeps the truth's own noise at a
        few per cent).
    n_bins : int
        Intensity bins of the mean image (32: the real-pairs protocol).
    min_count : int
        Bins with fewer pixels are NaN (300: the real-pairs protocol).
    rng : int, Generator or None
        Random generator or seed: the same seed gives the same frames.

    Returns
    -------
    frame : ndarray of shape (M, N, 3), uint8
        The first render (a member of the stack: what a single-image
        estimator is given).
    truth : ProcessedTruth
        σ per bin of (frame − mean over frames), pooled over all frames with
        the (N − 1) correction, binned by the mean's intensity.

    Raises
    ------
    InvalidInputError
        Bad image or settings, ``n_frames < 2``, ``n_bins < 1``,
        ``min_count < 2``.

    Notes
    -----
    Per pixel p and channel, with frames x_1..x_N and their mean m_p, the bin
    variance is ``Σ_p Σ_k (x_k − m_p)² / (n_bin (N − 1))``: unbiased for the
    per-pixel temporal variance, averaged over the bin's pixels.  Pixels are
    binned by m_p.  Everything is in normalized 8-bit units (DN / 255), and
    includes the 8-bit (or JPEG) quantization, as real data does.
    """
    if not isinstance(pipeline, ProcessingPipeline):
        msg = f"pipeline must be a ProcessingPipeline; got {type(pipeline).__name__}"
        raise InvalidInputError(msg)
    for name, v, lo in (("n_frames", n_frames, 2), ("n_bins", n_bins, 1),
                        ("min_count", min_count, 2)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
            msg = f"{name} must be an integer >= {lo}; got {v!r}"
            raise InvalidInputError(msg)
    frames = _renders(image, pipeline, int(n_frames), rng)
    first = next(frames)
    s1 = first.astype(np.float64) / 255.0
    s2 = s1 * s1
    for frame in frames:
        x = frame.astype(np.float64) / 255.0
        s1 += x
        s2 += x * x
    N = int(n_frames)
    mean = s1 / N
    ss = np.maximum(s2 - N * mean * mean, 0.0)  # Σ_k (x_k − m)² per pixel
    nb = int(n_bins)
    sigma = np.full((3, nb), np.nan)
    count = np.zeros((3, nb), dtype=np.int64)
    for c in range(3):
        b = np.clip((mean[:, :, c].ravel() * nb).astype(np.int64), 0, nb - 1)
        count[c] = np.bincount(b, minlength=nb)
        tot = np.bincount(b, ss[:, :, c].ravel(), minlength=nb)
        ok = count[c] >= min_count
        sigma[c, ok] = np.sqrt(tot[ok] / (count[c][ok] * (N - 1)))
    truth = ProcessedTruth(
        edges=np.linspace(0.0, 1.0, nb + 1), sigma=sigma, count=count, n_frames=N,
        min_count=int(min_count), pipeline=pipeline,
    )
    return first, truth



# ------------------------------------------------------------------------- noise fields
def render_with_mean(image: ArrayLike, *, pipeline: ProcessingPipeline, n_frames: int = 8,
                     rng: RNGLike = None) -> tuple[np.ndarray, np.ndarray]:
    """Return the first of ``n_frames`` renders (uint8) and the mean of all (float, [0, 1])."""
    frames = _renders(image, pipeline, int(n_frames), rng)
    first = next(frames)
    acc = first.astype(np.float64)
    for frame in frames:
        acc += frame
    return first, acc / (255.0 * n_frames)


def _renders(image: ArrayLike, pipeline: ProcessingPipeline, n_frames: int, rng: RNGLike
             ) -> Iterator[np.ndarray]:
    """Yield ``n_frames`` independent renders (uint8) of a clean image through ``pipeline``."""
    clean = _check_clean(image)
    f = as_crf(pipeline.crf)
    tau_of = _noise_profile(pipeline, f)
    gen = np.random.default_rng(rng)
    L = f.inverse(clean)
    for _ in range(n_frames):
        yield _render_one(L, pipeline, f, tau_of, gen)


def noise_field_stats(noisy: ArrayLike, mean: ArrayLike, *, n_bins: int = 32,
                      fraction: float = 0.3, min_count: int = 1000) -> dict[str, Any]:
    """What a processing pipeline did to the noise, measured on noisy − mean.

    ``noisy``, ``mean``: (M, N, 3) in [0, 1] (a frame and its multi-frame mean, or a
    real pair).  Per channel:

    * ``flat`` / ``textured``: σ of the noise in the ``fraction`` of pixels with the
      lowest / highest local gradient of the mean (Gaussian σ 2 px, luminance) among
      those of the same intensity bin, over σ of all of them; count-weighted over bins
      with at least ``min_count`` pixels.  1 / 1 for noise that does not depend on the
      scene; adaptive denoising gives flat < 1 < textured.
    * ``area``: Σ of the noise's autocorrelation over the 5×5 lags (1: white).
    * ``high``: fraction of the noise power above half the Nyquist radius (0.80 white).
    """
    import cv2

    x = np.asarray(noisy, dtype=np.float64)
    m = np.asarray(mean, dtype=np.float64)
    d = x - m
    lum = m.mean(axis=2).astype(np.float32)
    gx = cv2.Sobel(lum, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(lum, cv2.CV_32F, 0, 1, ksize=3)
    grad = cv2.GaussianBlur(np.sqrt(gx * gx + gy * gy), (0, 0), 2.0).astype(np.float64)
    out: dict[str, Any] = {"flat": [], "textured": [], "area": [], "high": []}
    H, W = d.shape[:2]
    fr = np.fft.fftfreq(H)[:, None]
    fc = np.fft.rfftfreq(W)[None, :]
    high = np.sqrt(fr**2 + fc**2) > 0.25
    for c in range(d.shape[2]):
        dc = d[..., c] - d[..., c].mean()
        b = np.clip((m[..., c] * n_bins).astype(np.int64), 0, n_bins - 1).ravel()
        g, v = grad.ravel(), dc.ravel()
        num_f = num_t = den = 0.0
        for k in np.unique(b):
            sel = np.flatnonzero(b == k)
            if sel.size < min_count:
                continue
            order = sel[np.argsort(g[sel], kind="stable")]
            n = int(fraction * order.size)
            s_all = float(np.std(v[order]))
            if s_all <= 0:
                continue
            num_f += sel.size * float(np.std(v[order[:n]])) / s_all
            num_t += sel.size * float(np.std(v[order[-n:]])) / s_all
            den += sel.size
        out["flat"].append(num_f / den if den else float("nan"))
        out["textured"].append(num_t / den if den else float("nan"))
        P = np.abs(np.fft.rfft2(dc)) ** 2
        out["high"].append(float(P[high].sum() / P.sum()))
        acf = np.fft.irfft2(P, s=(H, W))
        lags = np.arange(-2, 3)
        win = acf[np.ix_(lags % H, lags % W)]
        out["area"].append(float(win.sum() / win[2, 2]))
    return out
