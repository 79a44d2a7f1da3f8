"""Exception and warning classes of camnoise.

All errors derive from :class:`CamnoiseError`, so a caller can catch every
camnoise failure with one clause while the specific classes stay usable with
the standard-library ones they extend (``ValueError``, ``OSError``).
"""

from __future__ import annotations

from typing import Any

__all__ = ["CamnoiseError", "CamnoiseWarning", "EstimationError", "InvalidInputError",
           "PluginError", "ReadError", "StackMismatchError"]


class CamnoiseError(Exception):
    """Base class of every error raised by camnoise.

    Examples
    --------
    >>> from camnoise.errors import InvalidInputError
    >>> try:
    ...     raise InvalidInputError("window must be odd, got 4; pass an odd window")
    ... except CamnoiseError as exc:
    ...     print(type(exc).__name__, isinstance(exc, ValueError))
    InvalidInputError True
    """


class InvalidInputError(CamnoiseError, ValueError):
    """An argument has the wrong shape, dtype, range or value."""


class StackMismatchError(InvalidInputError):
    """Frames of a stack disagree in size, bit depth, channels or exposure."""


class ReadError(CamnoiseError, OSError):
    """A file could not be read: missing, corrupt or of an unsupported kind."""


class EstimationError(CamnoiseError):
    """An estimate could not be made.

    Parameters
    ----------
    msg : str
        What went wrong and how to fix it.
    partial : object, optional
        Whatever partial result existed when the estimate failed (for example
        the noise samples), so that the caller can inspect it.
    """

    def __init__(self, msg: str, partial: Any = None) -> None:
        super().__init__(msg)
        self.partial = partial


class PluginError(CamnoiseError):
    """A plugin is missing, cannot be loaded, or misbehaved (the message names it)."""


class CamnoiseWarning(UserWarning):
    """A result was produced, but something about it deserves attention."""
