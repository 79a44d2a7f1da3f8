"""Shared fixtures: seeded generators, synthetic images of known NLF, shared data.

Hypothesis profiles: "ci" draws the same examples on every run (``derandomize``, no
example database), "dev" (the default) draws new ones. ``HYPOTHESIS_PROFILE`` picks one;
without it, "ci" when ``CI`` is set (``.ci/run`` sets ``HYPOTHESIS_PROFILE=ci``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

_HERE = Path(__file__).resolve().parent

settings.register_profile("ci", parent=settings.get_profile("default"), derandomize=True,
                          database=None, print_blob=True)
settings.register_profile("dev", parent=settings.get_profile("default"))
_DEFAULT_PROFILE = "ci" if os.environ.get("CI") else "dev"
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE") or _DEFAULT_PROFILE)


def shared_data_dir() -> Path | None:
    """Return ``../shared/data`` (or ``$CAMNOISE_SHARED_DATA``) if it exists."""
    env = os.environ.get("CAMNOISE_SHARED_DATA")
    candidates = [Path(env)] if env else []
    candidates += [_HERE.parent.parent / "shared" / "data", _HERE.parent / "shared" / "data"]
    for c in candidates:
        if c.is_dir():
            return c
    return None


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of the shared data folder; skips with a reason when it is missing."""
    d = shared_data_dir()
    if d is None:
        pytest.skip(
            "../shared/data not found (set CAMNOISE_SHARED_DATA to its path); "
            "this test needs the project's shared data"
        )
    return d


@pytest.fixture
def rng() -> np.random.Generator:
    # Seed drawn at random once, then fixed.
    return np.random.default_rng(20261213)


@pytest.fixture
def text_file(tmp_path: Path):
    """Write a file of known content: ``text_file(name, text)`` returns ``tmp_path / name``."""

    def write(name: str, text: str) -> Path:
        path = tmp_path / name
        path.write_text(text)
        return path

    return write
