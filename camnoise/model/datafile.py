"""The model's shipped data file, ``camnoise/data/nlf_prior.npz``: its name, hash check, reader.

The file holds the NLF prior (:mod:`camnoise.model.prior`) and the 201 DoRF
response curves (:mod:`camnoise.model.crf`); both read it through
:func:`load_npz_arrays`, which checks the SHA-256 of the shipped file against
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
    """Parse a pooch-format registry (``name sha256`` per line, ``#`` comments).

    Parameters
    ----------
    path : str or Path
        The registry file.

    Returns
    -------
    dict
        File name to lower-case hex SHA-256.

    Raises
    ------
    ReadError
        The file is missing, or a line is malformed (the message names the
        file, the line number and the entry).

    Examples
    --------
    >>> from camnoise._registry import DATA_DIR
    >>> PRIOR_NAME in read_registry(DATA_DIR / REGISTRY_NAME)
    True
    """
    return parse_registry(path, what="registry")


def verify_file(path: Path, registry: Path) -> None:
    """Check the SHA-256 of ``path`` against its entry in ``registry``.

    Parameters
    ----------
    path : Path
        The data file.
    registry : Path
        Its registry.

    Raises
    ------
    ReadError
        The registry has no entry for the file, or the hash differs (the file
        is corrupt or stale).

    Examples
    --------
    >>> from camnoise._registry import DATA_DIR
    >>> verify_file(DATA_DIR / PRIOR_NAME, DATA_DIR / REGISTRY_NAME)
    """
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


def load_npz_arrays(path: PathLike | None, keys: tuple[str, ...]) -> dict[str, Any] | None:
    """Read the arrays ``keys`` (those present) from the prior's npz file.

    Parameters
    ----------
    path : str, Path or None
        An npz file, or None for the shipped one (hash-checked).
    keys : tuple of str
        Names of the arrays wanted.

    Returns
    -------
    dict or None
        Name to array for the keys the file has; None when ``path`` is None
        and the package has no shipped file.

    Raises
    ------
    ReadError
        An explicit ``path`` is missing, the file is unreadable, or the
        shipped file fails its hash check.

    Examples
    --------
    >>> arrays = load_npz_arrays(None, ("mean", "no_such_array"))
    >>> sorted(arrays), arrays["mean"].shape
    (['mean'], (256,))
    """
    p = DATA_DIR / PRIOR_NAME if path is None else Path(path)
    if not p.is_file():
        if path is None:
            return None
        msg = f"prior file {p} not found"
        raise ReadError(msg)
    if path is None:
        verify_file(p, DATA_DIR / REGISTRY_NAME)
    try:
        with np.load(p, allow_pickle=False) as z:
            return {k: z[k] for k in keys if k in z.files}
    except (OSError, ValueError) as exc:
        msg = f"cannot read {p}: {exc}"
        raise ReadError(msg) from None
