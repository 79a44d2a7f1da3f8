"""Validation at the public boundary: bad input fails with a clear InvalidInputError.

Every public function validates its data argument once, here, not deep in the numerics.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from camnoise._typing import RNGLike
from camnoise.errors import InvalidInputError

__all__ = [
    "as_rng", "check_choice", "check_image", "check_positive", "check_sigma", "image_to_float",
]


def as_rng(rng: RNGLike) -> np.random.Generator:
    """Normalise ``rng`` (int seed, Generator or None) to a Generator."""
    if rng is not None and not isinstance(rng, int | np.integer | np.random.Generator):
        msg = f"rng must be an int seed, a numpy Generator or None; got {type(rng).__name__}"
        raise InvalidInputError(msg)
    return np.random.default_rng(rng)


def image_to_float(image: np.ndarray) -> np.ndarray:
    """Return a new float64 copy of ``image``, unsigned integers divided by their dtype's max."""
    a = np.asarray(image)
    if a.dtype == np.bool_:
        return a.astype(np.float64)
    if np.issubdtype(a.dtype, np.integer):
        info = np.iinfo(a.dtype)
        if info.min < 0:
            msg = (f"signed integer images are not supported (got {a.dtype}); "
                   "use uint8/uint16 or float")
            raise InvalidInputError(msg)
        return a.astype(np.float64) / float(info.max)
    if np.issubdtype(a.dtype, np.floating):
        return np.array(a, dtype=np.float64, copy=True)
    msg = f"image dtype must be unsigned integer, bool or float; got {a.dtype}"
    raise InvalidInputError(msg)


def check_image(image: Any, *, name: str = "image", min_size: int = 1,
                reject_constant: bool = False) -> np.ndarray:
    """Validate an image ((M, N), (M, N, 1) or (M, N, 3); float in [0, 1] or unsigned integer).

    Returns a new float64 array of shape (M, N, C) in normalized units.
    """
    if image is None:
        msg = f"{name} is None; expected an array of shape (M, N) or (M, N, 3)"
        raise InvalidInputError(msg)
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] not in (1, 3):
        msg = (f"{name} must have shape (M, N), (M, N, 1) or (M, N, 3) with RGB last; "
               f"got shape {np.shape(image)}")
        raise InvalidInputError(msg)
    if a.shape[0] < min_size or a.shape[1] < min_size:
        msg = (f"{name} is too small: {a.shape[0]}x{a.shape[1]} pixels, the method needs at "
               f"least {min_size}x{min_size}")
        raise InvalidInputError(msg)
    f = image_to_float(a)
    if not np.all(np.isfinite(f)):
        bad = int(np.count_nonzero(~np.isfinite(f)))
        msg = f"{name} contains {bad} NaN or Inf values; replace or mask them first"
        raise InvalidInputError(msg)
    if f.min() < 0.0 or f.max() > 1.0:
        msg = (f"{name} has values in [{f.min():.4g}, {f.max():.4g}], expected [0, 1] "
               "(float images are in normalized units; scale or clip first)")
        raise InvalidInputError(msg)
    if reject_constant and float(f.max() - f.min()) == 0.0:
        msg = (f"{name} is constant (every pixel is {f.flat[0]:.4g}): "
               "it carries no noise information")
        raise InvalidInputError(msg)
    return f


def check_sigma(value: float, name: str) -> float:
    """Check that a noise parameter is a finite, non-negative number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        msg = f"{name} must be a number, got {value!r}"
        raise InvalidInputError(msg) from None
    if not np.isfinite(v) or v < 0:
        msg = f"{name} must be finite and >= 0, got {value!r}"
        raise InvalidInputError(msg)
    return v


def check_positive(value: float, name: str) -> float:
    """Check that a parameter is a finite, strictly positive number."""
    v = check_sigma(value, name)
    if v == 0:
        msg = f"{name} must be > 0, got {value!r}"
        raise InvalidInputError(msg)
    return v


def check_choice(name: str, value: object, choices: Iterable[Any]) -> Any:
    """Return ``value`` if it is one of ``choices``, else raise an error that lists them."""
    options = tuple(choices)
    if isinstance(value, bool) or value not in options:
        valid = ", ".join(repr(c) for c in options)
        msg = f"{name} must be one of {valid}; got {value!r}"
        raise InvalidInputError(msg)
    return value
