"""The ``StitchError`` family.

Every failure a user can cause (bad input, data that cannot be stitched, limits that would be
exceeded) is raised as a subclass of :class:`StitchError` with a message that says what failed and
what to try. Nothing user-facing should ever surface as a bare NumPy or OpenCV traceback.
"""

from __future__ import annotations

__all__ = [
    "StitchError",
    "InputError",
    "DegenerateError",
    "RegistrationError",
    "CanvasTooLargeError",
    "MemoryLimitError",
]


class StitchError(Exception):
    """Base class of every error stitcher raises on purpose."""


class InputError(StitchError, ValueError):
    """The caller passed something that is not valid input (wrong shape, non-finite, unreadable).

    Also a :class:`ValueError`, so generic callers that validate arguments keep working.
    """


class DegenerateError(StitchError):
    """The data cannot determine the model (coincident or collinear points, rank deficiency)."""


class RegistrationError(StitchError):
    """Images could not be registered to each other (no verified overlap)."""


class CanvasTooLargeError(StitchError):
    """The output canvas would exceed the configured size limit."""


class MemoryLimitError(StitchError):
    """The work would not fit in the memory allowed (``memory_limit``)."""
