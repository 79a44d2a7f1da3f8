"""Uses of an NLF (Liu et al. 2006, §6): noise-adaptive bilateral denoising and Canny edges."""

from camnoise.apply.denoise import denoise_bilateral
from camnoise.apply.edges import canny_thresholds, detect_edges

__all__ = ["canny_thresholds", "denoise_bilateral", "detect_edges"]
