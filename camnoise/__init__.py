"""camnoise: camera noise level functions.

Estimate a noise level function (NLF, noise σ against intensity per channel)
from a single image by Bayesian MAP (Liu, Freeman, Szeliski & Kang, CVPR 2006),
measure ground-truth NLFs from exposure stacks, and sample the posterior for
credible bands.

The public names are resolved lazily, so ``import camnoise`` stays fast and
heavy dependencies (OpenCV, rawpy, OpenEXR, emcee, matplotlib) load only when
used.
"""

from __future__ import annotations

import importlib
from typing import Any

from camnoise import _moved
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
from camnoise.nlf import NLF, NoiseSamples, PosteriorNLF, StackNLF

_moved.install()

_LAZY = {
    "read_image": "camnoise.io",
    "read_stack": "camnoise.io",
    "read_raw": "camnoise.io",
    "Frame": "camnoise.io",
    "measure_session": "camnoise.stacks.session",
    "estimate_nlf": "camnoise.single.estimate",
    "EstimateOptions": "camnoise.single.options",
    "PosteriorOptions": "camnoise.single.posterior",
    "measure_stack_nlf": "camnoise.stacks.stack",
    "StackOptions": "camnoise.stacks.stack",
    "sample_posterior": "camnoise.single.posterior",
    "compare": "camnoise.outputs.compare",
    "load_prior": "camnoise.model.prior",
    "simulate_noise": "camnoise.model.simulate",
    "true_nlf": "camnoise.model.simulate",
    "denoise_bilateral": "camnoise.apply",
    "detect_edges": "camnoise.apply",
}

__all__ = [
    "NLF",
    "CamnoiseError",
    "CamnoiseWarning",
    "EstimationError",
    "InvalidInputError",
    "NoiseSamples",
    "PosteriorNLF",
    "ReadError",
    "StackMismatchError",
    "StackNLF",
    "__version__",
    *sorted(_LAZY),
]


_lazy_getattr, __dir__ = lazy_attributes(__name__, _LAZY)


def __getattr__(name: str) -> Any:
    if name not in _LAZY and f"camnoise.{name}" in _moved.MOVED:
        return importlib.import_module(f"camnoise.{name}")  # warns: the module moved
    return _lazy_getattr(name)
