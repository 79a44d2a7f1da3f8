"""The options of the single-image estimator, in one frozen, validated object.

:class:`EstimateOptions` holds every setting of
:func:`camnoise.single.estimate.estimate_nlf` with its one default; each is
checked once, when the object is made.  The paper's symbols (Liu et al. 2006)
are given beside the names; the measured reasons for the defaults are in
``docs/single-image-estimator.md``.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from camnoise._validate import check_choice, check_positive, check_sigma
from camnoise.errors import InvalidInputError
from camnoise.single.examine import DEFAULT_TOL, check_tol
from camnoise.single.segment import DEFAULT_BLOCK_SIZES, TILE, check_block_sizes, check_fit_order
from camnoise.single.weaktex import WEAK_TEXTURE_METHODS

__all__ = [
    "ABSCISSAE",
    "DEFAULT_MAX_PIXELS",
    "ENVELOPES",
    "EXTRAPOLATIONS",
    "LIKELIHOODS",
    "METHODS",
    "EstimateOptions",
]

METHODS = ("liu2006",)
ENVELOPES = ("mixture", "trimmed", "min")
LIKELIHOODS = ("mixture", "liu2006")
EXTRAPOLATIONS = ("local", "prior", "dictionary")
ABSCISSAE = ("clean", "mean")
WEAK_TEXTURE_COMBINES = ("lower", "replace")

DEFAULT_MAX_PIXELS = 2_000_000
"""Images above this many pixels are examined on random 192×192 tiles."""



@dataclass(frozen=True)
class EstimateOptions:
    """Settings of the single-image MAP estimator (Liu et al. 2006, §4).

    Every field has one default; the object validates itself when made and
    is immutable (use :func:`dataclasses.replace` for a variant).

    Attributes
    ----------
    method : {"liu2006"}
        Estimator.
    block_sizes : tuple of int
        Segment (block) sides in pixels, multiples of 4, each ≥ 8 (§4.1).
    fit_order : {1, 2}
        Polynomial fitted per block: 1 is the paper's affine fit, 2 (default)
        a quadratic, which removes more smooth shading.
    envelope : {"mixture", "trimmed", "min"}
        Lower-envelope rule (§4.2; :func:`camnoise.single.envelope.lower_envelope`);
        ``"min"`` is the paper's.
    envelope_bin_width : float
        Bin width h of the envelope in intensity, in (0, 0.5].
    envelope_smooth_fraction : float
        w of the mixture envelope: the fraction of a bin's samples taken as
        smooth, in (0, 1).
    envelope_texture_range : float
        R of the mixture envelope: a textured sample's excess is uniform on
        [0, R · median σ̂ of the bin].
    trim_width : float
        Window of the ``"trimmed"`` envelope, in standard errors.
    likelihood : {"mixture", "liu2006"}
        Envelope likelihood; ``"liu2006"`` is eq. 9.
    envelope_closeness : float
        s in eq. 9: the closeness width of an envelope point to the curve, in
        units of σ̂ (in the mixture likelihood, a relative model-error floor).
    likelihood_smooth_fraction : float
        w of the mixture likelihood: the weight of "this envelope point is on
        the curve", in (0, 1).
    likelihood_texture_range : float
        R of the mixture likelihood: a textured point lies up to R · σ̂ above
        the curve.
    rgb_similarity_slope, rgb_similarity_curvature : float
        γ1 and γ2 of eq. 12: weights of the first and second derivatives of
        the channel differences (RGB similarity), ≥ 0; ignored for one channel.
    components : int or None
        m, the prior components per channel (eq. 11); None: the prior's own.
    extrapolation : {"local", "prior", "dictionary"}
        How σ is carried outside the bins the data support: ``"local"``
        re-solves the MAP with the prior centred on the nearest simulated
        cameras; ``"prior"`` is the paper's (the PCA prior extrapolates);
        ``"dictionary"`` joins the nearest camera curves outside the data.
    abscissa : {"clean", "mean"}
        ``"clean"``: envelope intensities are read as clean intensities (the
        paper's model; with ``"local"`` the dark samples are first moved from
        their noisy block mean).  ``"mean"``: the likelihood compares the
        envelope with the prior curve re-indexed by the noisy mean.
    texture_test : float or None
        z of the cross-channel texture test (RGB only): a block whose residuals
        correlate across channels above the image's noise baseline by more
        than ``z / sqrt(k_eff)`` is left out of the envelope; None disables it.
    texture_subtraction : float or None
        z of the texture subtraction (RGB only): the residual variance shared
        by R, G and B is taken out of blocks whose pair correlations all
        exceed the baseline by ``z / sqrt(k_eff)``; None disables it.
    fine_scale_samples : bool
        Also take a fine-scale noise sample per block and channel: the 3×3
        high-pass residual of Immerkær (1996) divided by its noise gain from
        the measured correlation (:mod:`camnoise.single.finescale`); made only
        where the gain is at least 0.5 (white-ish noise).
    remove_quantization : bool
        When the data lie on the 8-bit grid, take the rounding's Δ²/12 out
        of every sample's variance, i.e. estimate the camera's noise before
        its output was rounded.  Default False: the NLF is the noise of the
        data as delivered, rounding included (what a multi-frame ground
        truth of the same file measures).
    weak_texture_correlation : bool
        Where the block measurement reads the noise as white-ish (the fine
        operator at spacing 1 sees at least 0.4 of it), also measure the noise
        correlation on weak-texture patches and keep, per channel, the reading
        of higher fine-operator gain (texture only lowers it); it sets the
        fine samples' gain and the blocks' degrees of freedom
        (:func:`camnoise.single.weaktex.weak_texture_correlation`).
    weak_texture : {None, "lto", "pca"}
        A second estimator family per channel and envelope bin
        (:mod:`camnoise.single.weaktex`): ``"lto"`` selects weak-texture patches
        whose gradient energy is below the pure-noise quantile at the current
        σ, iterated to a fixed point (Liu, Tanaka & Okutomi 2013); ``"pca"``
        takes the noise eigenvalues of whitened fine-residual patches (Chen,
        Zhu & Heng 2015).  None (default) uses the block envelope alone.
    weak_texture_combine : {"lower", "replace"}
        How a weak-texture level enters its envelope point: ``"lower"``
        replaces the point only where significantly lower, ``"replace"``
        wherever the bin has one.
    max_pixels : int or None
        Examine at most about this many pixels (random 192×192 tiles); None
        examines the whole image.
    examine_tol : float or None
        Adaptive examination of images above ``max_pixels``
        (:mod:`camnoise.single.examine`): stop once σ moved by at most this
        relative amount between two rounds; None takes ``max_pixels`` of
        tiles in one go.
    processed_noise : bool
        Correct the envelope curve for in-camera processing
        (:mod:`camnoise.single.processed`): where the noise's correlation area
        shows JPEG-like processing, the curve is raised toward the
        pixel-average noise a stack measures; plain demosaiced noise is left
        as it is.

    Raises
    ------
    InvalidInputError
        Any value of the wrong type or out of range (the message names it).

    Examples
    --------
    >>> opts = EstimateOptions(extrapolation="prior", envelope="min")
    >>> opts.envelope_closeness
    0.1
    >>> EstimateOptions.from_dict(opts.to_dict()) == opts
    True
    """

    method: str = "liu2006"
    block_sizes: tuple[int, ...] = DEFAULT_BLOCK_SIZES
    fit_order: int = 2
    envelope: str = "mixture"
    envelope_bin_width: float = 1 / 32
    envelope_smooth_fraction: float = 0.15
    envelope_texture_range: float = 1.5
    trim_width: float = 1.0
    likelihood: str = "mixture"
    envelope_closeness: float = 0.1
    likelihood_smooth_fraction: float = 0.9
    likelihood_texture_range: float = 1.0
    rgb_similarity_slope: float = 1e5
    rgb_similarity_curvature: float = 1e2
    components: int | None = None
    extrapolation: str = "local"
    abscissa: str = "clean"
    texture_test: float | None = 5.0
    texture_subtraction: float | None = 4.0
    fine_scale_samples: bool = True
    remove_quantization: bool = False
    weak_texture_correlation: bool = True
    weak_texture: str | None = None
    weak_texture_combine: str = "lower"
    max_pixels: int | None = DEFAULT_MAX_PIXELS
    examine_tol: float | None = DEFAULT_TOL
    processed_noise: bool = True

    def __post_init__(self) -> None:
        check_choice("method", self.method, METHODS)
        check_choice("envelope", self.envelope, ENVELOPES)
        check_choice("likelihood", self.likelihood, LIKELIHOODS)
        check_choice("extrapolation", self.extrapolation, EXTRAPOLATIONS)
        check_choice("abscissa", self.abscissa, ABSCISSAE)
        check_fit_order(self.fit_order)
        if self.weak_texture is not None:
            check_choice("weak_texture", self.weak_texture, WEAK_TEXTURE_METHODS)
        check_choice("weak_texture_combine", self.weak_texture_combine, WEAK_TEXTURE_COMBINES)
        sizes = check_block_sizes(self.block_sizes)
        put = object.__setattr__
        put(self, "block_sizes", sizes)
        put(self, "fit_order", int(self.fit_order))
        for name in ("envelope_bin_width", "envelope_texture_range", "trim_width",
                     "envelope_closeness", "likelihood_texture_range"):
            put(self, name, check_positive(getattr(self, name), name))
        if self.envelope_bin_width > 0.5:
            msg = f"envelope_bin_width must be in (0, 0.5], got {self.envelope_bin_width!r}"
            raise InvalidInputError(msg)
        for name in ("envelope_smooth_fraction", "likelihood_smooth_fraction"):
            v = check_positive(getattr(self, name), name)
            if v >= 1.0:
                msg = f"{name} must be in (0, 1), got {getattr(self, name)!r}"
                raise InvalidInputError(msg)
            put(self, name, v)
        for name in ("rgb_similarity_slope", "rgb_similarity_curvature"):
            put(self, name, check_sigma(getattr(self, name), name))
        for name in ("texture_test", "texture_subtraction"):
            v = getattr(self, name)
            put(self, name, None if v is None else check_positive(v, name))
        for name in ("fine_scale_samples", "remove_quantization", "weak_texture_correlation",
                     "processed_noise"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                msg = f"{name} must be True or False, got {getattr(self, name)!r}"
                raise InvalidInputError(msg)
            put(self, name, bool(getattr(self, name)))
        if self.components is not None:
            if isinstance(self.components, bool) or not isinstance(
                self.components, int | np.integer
            ) or int(self.components) < 1:
                msg = f"components must be None or an int >= 1, got {self.components!r}"
                raise InvalidInputError(msg)
            put(self, "components", int(self.components))
        mp = self.max_pixels
        if mp is not None:
            if isinstance(mp, bool) or not isinstance(mp, int | np.integer) or mp < TILE * TILE:
                msg = f"max_pixels must be None or an int >= {TILE * TILE}, got {mp!r}"
                raise InvalidInputError(msg)
            put(self, "max_pixels", int(mp))
        put(self, "examine_tol", check_tol(self.examine_tol))

    @property
    def block_overlap(self) -> float:
        """How many samples cover each pixel: two grid offsets per block size."""
        return 2.0 * len(set(self.block_sizes))

    def to_dict(self) -> dict[str, Any]:
        """Return the options as a JSON-compatible dict."""
        out = dataclasses.asdict(self)
        out["block_sizes"] = [int(b) for b in self.block_sizes]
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
        if "block_sizes" in kw:
            kw["block_sizes"] = tuple(kw["block_sizes"])
        return cls(**kw)


LEGACY_NAMES = {
    "bin_width": "envelope_bin_width",
    "s": "envelope_closeness",
    "gamma1": "rgb_similarity_slope",
    "gamma2": "rgb_similarity_curvature",
    "m": "components",
    "extrapolate": "extrapolation",
    "texture_z": "texture_test",
    "texture_subtract": "texture_subtraction",
}
"""Keyword names of ``estimate_nlf`` before :class:`EstimateOptions`, and their new names
(names that did not change map to themselves, see :func:`legacy_options`)."""


def legacy_options(
    options: EstimateOptions | None, legacy: dict[str, Any], *, caller: str,
    stacklevel: int = 3,
) -> EstimateOptions:
    """Fold keyword arguments of the old signature into ``options`` (deprecated path).

    Old names (``s``, ``m``, ``gamma1``, ``bin_width``...) and the option names
    themselves are accepted for one release with a :class:`DeprecationWarning`
    saying what to write instead; anything else is a ``TypeError``, as for any
    unknown keyword.

    Raises
    ------
    TypeError
        A keyword that is neither an option nor an old name.
    """
    base = EstimateOptions() if options is None else options
    if not legacy:
        return base
    fields = {f.name for f in dataclasses.fields(EstimateOptions)}
    new: dict[str, Any] = {}
    for key, value in legacy.items():
        name = LEGACY_NAMES.get(key, key)
        if name not in fields:
            msg = (
                f"{caller}() got an unexpected keyword argument {key!r}; estimator settings "
                f"go in options=EstimateOptions(...) (fields: {sorted(fields)})"
            )
            raise TypeError(msg)
        new[name] = value
    hint = ", ".join(f"{n}={v!r}" for n, v in new.items())
    warnings.warn(
        f"{caller}({', '.join(legacy)}=...) is deprecated and will be removed in the next "
        f"release; pass options=EstimateOptions({hint})",
        DeprecationWarning, stacklevel=stacklevel,
    )
    if "block_sizes" in new:
        new["block_sizes"] = tuple(new["block_sizes"])
    return dataclasses.replace(base, **new)
