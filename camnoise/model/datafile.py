"""The model's shipped data file, ``camnoise/data/nlf_prior.npz``: name, hash check, reader.

It holds the NLF prior and the DoRF curves; its SHA-256 is checked against
``camnoise/data/registry.txt`` (pooch registry format, ``name sha256`` per line).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from camnoise._registry import DATA_DIR, parse_registry, sha256_file
from camnoise._typing import PathLike
from camnoise.errors import ReadError

__all__ = ["PRIOR_NAME", "REGISTRY_NAME", "load_npz_arrays", "read_registry", "verify_file"]

PRIOR_NAME = "nlf_prior.npz"
REGISTRY_NAME = "registry.txt"


def read_registry(path: PathLike) -> dict[str, str]:
    """Parse a pooch-format registry into file name → lower-case hex SHA-256 (ReadError if bad).

    Examples
    --------
    >>> from camnoise._registry import DATA_DIR
    >>> PRIOR_NAME in read_registry(DATA_DIR / REGISTRY_NAME)
    True
    """
    return parse_registry(path, what="registry")


def verify_file(path: Path, registry: Path) -> None:
    """Raise ReadError unless ``registry`` holds the SHA-256 of ``path``."""
    expected = read_registry(registry).get(path.name)
    if expected is None:
        msg = f"{registry} has no entry for {path.name}; rebuild with tools/build_prior.py"
        raise ReadError(msg)
    got = sha256_file(path)
    if got != expected:
        msg = (
            f"{path} is corrupt or stale: sha256 {got}, expected {expected} from {registry}; "
            "rebuild it with tools/build_prior.py or reinstall camnoise"
        )
        raise ReadError(msg)


def load_npz_arrays(keys: tuple[str, ...]) -> dict[str, Any] | None:
    """Read the arrays ``keys`` (those present) of the shipped, checked file; None if absent."""
    p = DATA_DIR / PRIOR_NAME
    if not p.is_file():
        return None
    verify_file(p, DATA_DIR / REGISTRY_NAME)
    try:
        with np.load(p, allow_pickle=False) as z:
            return {k: z[k] for k in keys if k in z.files}
    except (OSError, ValueError) as exc:
        msg = f"cannot read {p}: {exc}"
        raise ReadError(msg) from None
