"""The settings of the single-image estimator, :class:`EstimateOptions`, validated once.

This module imports no stage (the constants and validators the options need live here).
The measured reason for each default: ``docs/single-image-estimator.md``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from camnoise._validate import check_choice, check_positive, check_sigma
from camnoise.errors import InvalidInputError

__all__ = [
    "DEFAULT_BLOCK_SIZES",
    "DEFAULT_MAX_PIXELS",
    "DEFAULT_TOL",
    "ENVELOPES",
    "EXTRAPOLATIONS",
    "LIKELIHOODS",
    "NOISE_MODELS",
    "RGB_SIMILARITY",
    "SHARED_TEXTURE",
    "SMALL_BLOCK_SIZES",
    "TILE",
    "WHITE_AREA",
    "EstimateOptions",
    "check_block_sizes",
    "check_fit_order",
    "check_tol",
    "is_white",
]

ENVELOPES = ("mixture", "min")
"""Lower-envelope rules (:data:`camnoise.single.envelope.ENVELOPE_METHODS`)."""
LIKELIHOODS = ("mixture", "liu2006")
"""Envelope likelihoods (:data:`camnoise.single.mapfit.LIKELIHOOD_METHODS`)."""
EXTRAPOLATIONS = ("local", "prior")
"""Ways past the data (:data:`camnoise.single.extrapolate.EXTRAPOLATION_METHODS`)."""
NOISE_MODELS = ("auto", "pca-prior", "poisson-gaussian")
"""What σ(I) may look like: developed images (the PCA prior) or linear sensor data."""

DEFAULT_BLOCK_SIZES: tuple[int, ...] = (16, 24, 32)
"""Block sides in pixels (chosen on BSDS500 train images)."""

RGB_SIMILARITY = (1e5, 1e2)
"""(γ1, γ2) of eq. 12 when the channels' curves are tied (noise that is not white)."""

WHITE_AREA = 4.0
"""The noise is white when every channel's measured correlation area is at most this
(white noise reads 1-3; bilinear-demosaiced noise ≥ 6 in its red and blue channels)."""

SMALL_BLOCK_SIZES: tuple[int, ...] = (8, 12, 16)
"""Block sides for white noise whose default blocks supported no intensity bin."""
SHARED_TEXTURE = 0.4
"""…unless the blocks' cross-channel ``shared`` measure (the confidence's) is at least
this: texture shared by R, G and B, which smaller blocks read as noise (fitted on
synthetic white noise of small CBSD68 images; the phones held out)."""

TILE = 192
"""Side in pixels of the tiles that sub-sample large images (a multiple of 16, 24, 32
and 48, so that every block grid fits a tile)."""

DEFAULT_MAX_PIXELS = 2_000_000
"""Images above this many pixels are examined on random 192×192 tiles."""

DEFAULT_TOL = 0.02
"""Default ``examine_tol``: stop when σ moved by at most 2 % (mean over common valid bins)
and the valid support by at most 10 %."""


def is_white(correlation_area: Any) -> bool:
    """Return True when every channel (RGB) measured an area of at most WHITE_AREA."""
    a = np.asarray([] if correlation_area is None else correlation_area, dtype=np.float64)
    return a.size >= 2 and bool(np.all(np.isfinite(a))) and float(a.max()) <= WHITE_AREA


def check_fit_order(fit_order: object) -> int:
    """Return ``fit_order`` as an int; raise unless it is 1 or 2."""
    if fit_order not in (1, 2) or isinstance(fit_order, bool):
        msg = f"fit_order must be 1 (affine) or 2 (quadratic), got {fit_order!r}"
        raise InvalidInputError(msg)
    return int(fit_order)  # type: ignore[call-overload]


def check_block_sizes(
    block_sizes: object, shape: tuple[int, ...] | None = None
) -> tuple[int, ...]:
    """Return ``block_sizes`` as a tuple of ints, checked (and against ``shape`` if given).

    Raises InvalidInputError unless a non-empty sequence of multiples of 4 that
    are ≥ 8 whose smallest fits in ``shape``.
    """
    try:
        sizes = tuple(int(b) for b in block_sizes)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        msg = f"block_sizes must be a tuple of ints, got {block_sizes!r}"
        raise InvalidInputError(msg) from None
    if not sizes or any(b < 8 or b % 4 for b in sizes):
        msg = (
            f"block_sizes must be non-empty, every size a multiple of 4 and >= 8 px; "
            f"got {block_sizes!r}"
        )
        raise InvalidInputError(msg)
    if shape is not None and min(sizes) > min(shape[0], shape[1]):
        msg = (
            f"image is {shape[0]}x{shape[1]} pixels, smaller than the smallest block "
            f"({min(sizes)} px); use smaller block_sizes"
        )
        raise InvalidInputError(msg)
    return sizes


def check_tol(tol: object) -> float | None:
    """Return ``tol`` as a float in (0, 1), or None; raise InvalidInputError otherwise."""
    if tol is None:
        return None
    if isinstance(tol, str | bytes | bool):
        msg = f"examine_tol must be None or a number in (0, 1), got {tol!r}"
        raise InvalidInputError(msg)
    v = check_positive(tol, "examine_tol")  # type: ignore[arg-type]
    if v >= 1.0:
        msg = f"examine_tol must be None or in (0, 1), got {tol!r}"
        raise InvalidInputError(msg)
    return v


def _check_count(name: str, value: object, minimum: int) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        msg = f"{name} must be None or an int >= {minimum}, got {value!r}"
        raise InvalidInputError(msg)
    return int(value)


@dataclass(frozen=True)
class EstimateOptions:
    """Settings of the single-image MAP estimator (Liu et al. 2006, §4).

    Attributes
    ----------
    block_sizes : tuple of int
        Block sides in pixels, multiples of 4, each ≥ 8 (§4.1); smaller for
        small images or fine detail.
    fit_order : {1, 2}
        Polynomial fitted per block: 2 (default) removes more shading, 1 is the
        paper's affine fit.
    envelope : {"mixture", "min"}
        Lower-envelope rule (§4.2): maximum-likelihood lower edge of a
        smooth/textured mixture, or the paper's (biased-low) minimum.
    likelihood : {"mixture", "liu2006"}
        Envelope likelihood: ``"liu2006"`` is eq. 9; ``"mixture"`` lets a point
        lie above the curve by texture.
    extrapolation : {"local", "prior"}
        σ outside the covered intensities: ``"local"`` re-solves under a prior
        centred on the nearest cameras; ``"prior"`` is the paper's.
    texture_test : float or None
        z of the cross-channel texture test (RGB only): blocks correlated above
        the baseline by ``z / sqrt(k_eff)`` are dropped; None keeps all.
    texture_subtraction : float or None
        z of the texture subtraction (RGB only): variance shared by R, G, B is
        removed from such blocks; None keeps the residuals whole.
    fine_scale_samples : bool
        Also take 3×3 high-pass samples where the noise is white-ish
        (:mod:`camnoise.single.finescale`); helps at low noise.
    processed_noise : bool
        Raise the curve toward the pixel-average noise where the noise shows
        JPEG-like processing (:mod:`camnoise.single.processed`).
    remove_quantization : bool
        On 8-bit data, take the rounding's Δ²/12 out of every variance; default
        False (noise as delivered).
    components : int or None
        m, the prior components per channel (eq. 11); None: the prior's own.
    rgb_similarity : "auto" or tuple of float
        (γ1, γ2) of eq. 12, ≥ 0; ``"auto"``: :data:`RGB_SIMILARITY`, or (0, 0) (independent)
        for white noise (areas ≤ :data:`WHITE_AREA`: no sign of demosaicing); one channel: ignored.
    max_pixels : int or None
        Examine at most about this many pixels (random 192×192 tiles); None
        examines the whole image.
    examine_tol : float or None
        Adaptive examination above ``max_pixels`` (:mod:`camnoise.single.examine`):
        stop once σ moves ≤ this between rounds; None: one go.
    noise_model : {"auto", "pca-prior", "poisson-gaussian"}
        Developed images, or linear CFA data (:mod:`camnoise.single.raw`); ``"auto"`` picks.

    Raises
    ------
    InvalidInputError
        Any value of the wrong type or out of range (the message names it).

    Examples
    --------
    >>> opts = EstimateOptions(extrapolation="prior", envelope="min")
    >>> opts.rgb_similarity, opts.similarity([1.5, 1.2, 1.6])
    ('auto', (0.0, 0.0))
    >>> EstimateOptions.from_dict(opts.to_dict()) == opts
    True
    """

    block_sizes: tuple[int, ...] = DEFAULT_BLOCK_SIZES
    fit_order: int = 2
    envelope: str = "mixture"
    likelihood: str = "mixture"
    extrapolation: str = "local"
    texture_test: float | None = 5.0
    texture_subtraction: float | None = 4.0
    fine_scale_samples: bool = True
    processed_noise: bool = True
    remove_quantization: bool = False
    components: int | None = None
    rgb_similarity: tuple[float, float] | str = "auto"
    max_pixels: int | None = DEFAULT_MAX_PIXELS
    examine_tol: float | None = DEFAULT_TOL
    noise_model: str = "auto"

    def __post_init__(self) -> None:
        check_choice("noise_model", self.noise_model, NOISE_MODELS)
        check_choice("envelope", self.envelope, ENVELOPES)
        check_choice("likelihood", self.likelihood, LIKELIHOODS)
        check_choice("extrapolation", self.extrapolation, EXTRAPOLATIONS)
        put = object.__setattr__
        put(self, "block_sizes", check_block_sizes(self.block_sizes))
        put(self, "fit_order", check_fit_order(self.fit_order))
        for name in ("texture_test", "texture_subtraction"):
            v = getattr(self, name)
            put(self, name, None if v is None else check_positive(v, name))
        for name in ("fine_scale_samples", "processed_noise", "remove_quantization"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                msg = f"{name} must be True or False, got {getattr(self, name)!r}"
                raise InvalidInputError(msg)
            put(self, name, bool(getattr(self, name)))
        put(self, "components", _check_count("components", self.components, 1))
        if self.rgb_similarity != "auto":
            pair: Any = self.rgb_similarity
            try:
                slope, curvature = pair
                if isinstance(pair, str):
                    raise TypeError
            except (TypeError, ValueError):
                msg = ("rgb_similarity must be 'auto' or a pair (slope, curvature), got "
                       f"{self.rgb_similarity!r}")
                raise InvalidInputError(msg) from None
            put(self, "rgb_similarity", (check_sigma(slope, "rgb_similarity slope"),
                                         check_sigma(curvature, "rgb_similarity curvature")))
        put(self, "max_pixels", _check_count("max_pixels", self.max_pixels, TILE * TILE))
        put(self, "examine_tol", check_tol(self.examine_tol))

    def similarity(self, correlation_area: Any = None) -> tuple[float, float]:
        """Return (γ1, γ2) for an image whose noise measured ``correlation_area`` (C,).

        An explicit pair as given; ``"auto"``: (0, 0) when every channel's area is at
        most :data:`WHITE_AREA`, else :data:`RGB_SIMILARITY` (also without an area).
        """
        if self.rgb_similarity != "auto":
            return self.rgb_similarity  # type: ignore[return-value]  # a checked pair
        return (0.0, 0.0) if is_white(correlation_area) else RGB_SIMILARITY

    def for_noise(self, correlation_area: Any) -> EstimateOptions:
        """Return these options with the RGB similarity resolved for the measured noise."""
        return dataclasses.replace(self, rgb_similarity=self.similarity(correlation_area))

    def for_support(self, correlation_area: Any, valid: Any,
                    shared: float) -> EstimateOptions:
        """Return the options to measure again an image whose blocks supported ``valid``.

        Blocks of :data:`SMALL_BLOCK_SIZES` when ``rgb_similarity`` is ``"auto"``, the blocks
        default, the noise white and the blocks supported no bin (``valid``) without shared
        texture (:data:`SHARED_TEXTURE`); else these options.
        """
        v = np.atleast_2d(np.asarray(valid, dtype=bool))
        if (self.rgb_similarity != "auto" or not is_white(correlation_area)
                or self.block_sizes != DEFAULT_BLOCK_SIZES or not shared < SHARED_TEXTURE
                or np.count_nonzero(v.any(axis=1)) > v.shape[0] // 2):
            return self
        return dataclasses.replace(self, block_sizes=SMALL_BLOCK_SIZES)

    def to_dict(self) -> dict[str, Any]:
        """Return the options as a JSON-compatible dict."""
        out = dataclasses.asdict(self)
        out["block_sizes"] = [int(b) for b in self.block_sizes]
        if self.rgb_similarity != "auto":
            out["rgb_similarity"] = [float(v) for v in self.rgb_similarity]
        return out

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> EstimateOptions:
        """Return the options recorded in an estimate's ``NLF.params`` (other keys are ignored).

        ``sample_posterior(image, options=EstimateOptions.from_params(nlf.params))``
        refits an image with the options of a deserialized estimate.
        """
        names = {f.name for f in dataclasses.fields(cls)}
        return cls.from_dict({k: v for k, v in params.items() if k in names})

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EstimateOptions:
        """Rebuild options from :meth:`to_dict` output (unknown keys are an error).

        Raises
        ------
        InvalidInputError
            ``data`` is not a dict, has an unknown key or a bad value.
        """
        if not isinstance(data, dict):
            msg = f"EstimateOptions.from_dict expects a dict, got {type(data).__name__}"
            raise InvalidInputError(msg)
        names = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(data) - names)
        if bad:
            msg = f"unknown estimator options {bad}; valid: {sorted(names)}"
            raise InvalidInputError(msg)
        kw = dict(data)
        for name in ("block_sizes", "rgb_similarity"):
            if name in kw and not isinstance(kw[name], str):  # "auto" stays a word
                kw[name] = tuple(kw[name])
        return cls(**kw)
