"""Scene-linear (float) frames mapped onto the [0, 1] range the estimators take."""

from __future__ import annotations

import numpy as np

from camnoise.errors import InvalidInputError, ReadError
from camnoise.io.readers import Frame

__all__ = ["scene_linear_to_unit"]


def scene_linear_to_unit(frame: Frame, *, scale: float | None = None,
                         exposure: float | None = None, nonfinite: str = "raise",
                         white_percentile: float = 99.9, cli: bool = False
                         ) -> tuple[np.ndarray, list[str]]:
    """Map a float (scene-linear, e.g. OpenEXR) frame onto [0, 1] for the estimators.

    Integer frames are returned as they are; others are multiplied by ``scale`` and
    ``2**exposure``, else by the ``white_percentile`` white point when above 1.  NaN/Inf
    raise :class:`ReadError`, or with ``nonfinite="clip"`` become 0 or 1; ``cli`` names the
    flags in messages.  Returns the float64 array in [0, 1] and notes of what was done.
    """
    name = {"scale": "--scale" if cli else "scale=",
            "exposure": "--exposure" if cli else "exposure=",
            "clip": "--nonfinite clip" if cli else "nonfinite='clip'"}
    if nonfinite not in ("raise", "clip"):
        msg = f"nonfinite must be 'raise' or 'clip', got {nonfinite!r}"
        raise InvalidInputError(msg)
    a = np.array(frame.array, dtype=np.float64)
    if not np.issubdtype(frame.data.dtype, np.floating) and scale is None and exposure is None:
        return a, []
    notes: list[str] = []
    path = frame.meta.get("path", "the image")
    bad = ~np.isfinite(a)
    n_bad = int(bad.sum())
    if n_bad and nonfinite == "raise":
        msg = (f"{path} contains {n_bad} NaN or Inf samples; pass {name['clip']} to treat "
               "them as clipped (excluded from the estimate)")
        raise ReadError(msg)
    factor = 1.0
    for what, v in (("scale", scale), ("exposure", exposure)):
        if v is not None and not np.isfinite(v):
            msg = f"{name[what]} must be a finite number, got {v!r}"
            raise InvalidInputError(msg)
    if scale is not None:
        if scale <= 0:
            msg = f"{name['scale']} must be > 0, got {scale!r}"
            raise InvalidInputError(msg)
        factor *= float(scale)
    if exposure is not None:
        factor *= 2.0 ** float(exposure)
    finite = a[~bad]
    if scale is None and exposure is None and finite.size and float(finite.max()) > 1.0:
        white = float(np.percentile(finite, white_percentile))
        if white > 0:
            factor = 1.0 / white
            notes.append(f"scene-linear values up to {float(finite.max()):.4g}: white point "
                         f"{white:.4g} (the {white_percentile:g}th percentile) mapped to 1; "
                         f"pass {name['scale']} or {name['exposure']} to choose it")
    if factor != 1.0:
        a *= factor
    if n_bad:
        a[np.isnan(a) | (a == -np.inf)] = 0.0
        a[a == np.inf] = 1.0
        notes.append(f"{n_bad} NaN/Inf samples set to the clip levels")
    n_clip = int(np.count_nonzero((a < 0) | (a > 1)))
    if n_clip:
        notes.append(f"{n_clip} samples ({100 * n_clip / a.size:.2f}%) outside [0, 1] after "
                     "scaling were clipped (excluded from the estimate)")
    np.clip(a, 0.0, 1.0, out=a)
    return a, notes
