"""Shared fixtures: seeded generators, synthetic images of known NLF, shared data."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

_HERE = Path(__file__).resolve().parent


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
