"""Uses of an NLF: noise-adaptive bilateral filtering and Canny (Liu et al. 2006, §6).

- :mod:`~camnoise.apply.denoise`: :func:`denoise_bilateral` (eq. 14, then a
  bilateral filter whose range σ follows the noise);
- :mod:`~camnoise.apply.wiener`: the eq.-14 shrinkage;
- :mod:`~camnoise.apply.bilateral`: the per-pixel range kernels;
- :mod:`~camnoise.apply.edges`: :func:`detect_edges` (Canny with thresholds
  from the image's average noise);
- :mod:`~camnoise.apply.common`: the NLF argument and σn lookup tables they share.
"""

from camnoise.apply.denoise import denoise_bilateral
from camnoise.apply.edges import canny_thresholds, detect_edges

__all__ = ["canny_thresholds", "denoise_bilateral", "detect_edges"]
