"""Uses of an NLF: noise-adaptive bilateral filtering and Canny (Liu et al. 2006, §6)."""

from camnoise.apply.filters import denoise_bilateral, detect_edges

__all__ = ["denoise_bilateral", "detect_edges"]
