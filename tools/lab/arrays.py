"""Images as the lab's functions take them: float64 (M, N, C) in normalized units."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from camnoise import InvalidInputError

__all__ = ["ArrayLike", "FloatArray", "RNGLike", "as_float3"]

FloatArray = NDArray[np.float64]
#: A seed or generator, as ``numpy.random.default_rng`` takes it.
RNGLike = int | np.integer | np.random.Generator | None


def as_float3(image: Any, *, min_size: int = 8, name: str = "image") -> np.ndarray:
    """``image`` (array or Frame) as a new float64 (M, N, C) array.

    Integers are scaled by their dtype's maximum (uint8 by 255, uint16 by 65535),
    floats are taken as they are; a 2-D image gets one channel.  Raises
    ``InvalidInputError`` for a non-numeric, too small (< ``min_size`` rows or
    columns) or non-finite image.
    """
    a = np.asarray(getattr(image, "array", image))
    if np.issubdtype(a.dtype, np.integer):
        a = a.astype(np.float64) / float(np.iinfo(a.dtype).max)
    elif np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float64)
    else:
        msg = f"{name} must be a numeric array, got dtype {a.dtype}"
        raise InvalidInputError(msg)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or min(a.shape[:2]) < min_size:
        msg = (f"{name} must have shape (M, N) or (M, N, C) with M, N >= {min_size}, "
               f"got {np.shape(image)}")
        raise InvalidInputError(msg)
    if not np.all(np.isfinite(a)):
        msg = f"{name} holds NaN or Inf; expected finite values in normalized units"
        raise InvalidInputError(msg)
    return a
