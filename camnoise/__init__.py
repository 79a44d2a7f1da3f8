"""camnoise: camera noise level functions.

Estimate a noise level function (NLF, noise σ against intensity per channel)
from a single image by Bayesian MAP (Liu, Freeman, Szeliski & Kang, CVPR 2006),
measure ground-truth NLFs from exposure stacks, and sample the posterior for
credible bands.

``__all__`` is the top-level API (``docs/api.md``); the functions and options
are imported on first use, so that ``import camnoise`` stays light.
"""

from __future__ import annotations

from camnoise._lazy import lazy_attributes
from camnoise._version import __version__
from camnoise.errors import (
    CamnoiseError,
    CamnoiseWarning,
    EstimationError,
    InvalidInputError,
    ReadError,
    StackMismatchError,
)
from camnoise.nlf import NLF, PosteriorNLF, StackNLF

_LAZY = {
    "Frame": "camnoise.io",
    "read_image": "camnoise.io",
    "read_raw": "camnoise.io",
    "read_stack": "camnoise.io",
    "EstimateOptions": "camnoise.single.options",
    "estimate_nlf": "camnoise.single.estimate",
    "PosteriorOptions": "camnoise.single.posterior",
    "sample_posterior": "camnoise.single.posterior",
    "StackOptions": "camnoise.stacks.stack",
    "measure_stack_nlf": "camnoise.stacks.stack",
    "measure_session": "camnoise.stacks.session",
    "compare": "camnoise.outputs.compare",
    "load_prior": "camnoise.model.prior",
    "denoise_bilateral": "camnoise.apply",
    "detect_edges": "camnoise.apply",
}

__all__ = [
    "NLF", "CamnoiseError", "CamnoiseWarning", "EstimateOptions", "EstimationError", "Frame",
    "InvalidInputError", "PosteriorNLF", "PosteriorOptions", "ReadError", "StackMismatchError",
    "StackNLF", "StackOptions", "__version__", "compare", "denoise_bilateral", "detect_edges",
    "estimate_nlf", "load_prior", "measure_session", "measure_stack_nlf", "read_image",
    "read_raw", "read_stack", "sample_posterior",
]

__getattr__, __dir__ = lazy_attributes(__name__, _LAZY)
