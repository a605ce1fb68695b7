"""The ``StitchError`` family.

Every failure a user can cause (bad input, data that cannot be stitched, limits that would be
exceeded, an output that cannot be written) is raised as a subclass of :class:`StitchError` with
a message that says what failed and what to try, and a machine-readable ``code`` beside it
(programs decide by the code, never by the wording).  Nothing user-facing should ever surface as
a bare NumPy or OpenCV traceback.
"""

from __future__ import annotations

import errno as _errno

__all__ = [
    "StitchError",
    "InputError",
    "OutputError",
    "DegenerateError",
    "RegistrationError",
    "CanvasTooLargeError",
    "MemoryLimitError",
    "ClusterError",
]


class StitchError(Exception):
    """Base class of every error stitcher raises on purpose.

    Attributes
    ----------
    code : str
        The reason's code: the class's own (``invalid_input``, ``write_failed``, ``degenerate``,
        ``no_overlap``, ``canvas_too_large``, ``memory_limit``, ``batch_locked``), or a more
        specific one (``no_space``, ``read_only``).
    """

    code = "error"

    def __init__(self, message: str = "", *, code: str | None = None) -> None:
        super().__init__(message)
        if code is not None:
            self.code = code


class InputError(StitchError, ValueError):
    """The caller passed something that is not valid input (wrong shape, non-finite, unreadable).

    Also a :class:`ValueError`, so generic callers that validate arguments keep working.
    """

    code = "invalid_input"


class OutputError(InputError):
    """An output (panorama, report, batch manifest) could not be written: a full or read-only
    file system, a missing folder, no permission.  ``errno`` is the system's error number when
    the system gave one; the code is ``no_space`` for a full file system (or quota),
    ``read_only`` for a read-only one, else ``write_failed``.  (An :class:`InputError` too, as output problems were reported before.)"""

    code = "write_failed"

    def __init__(self, message: str = "", *, errno: int | None = None, code: str | None = None) -> None:
        if code is None and errno in (_errno.ENOSPC, getattr(_errno, "EDQUOT", -1)):
            code = "no_space"
        elif code is None and errno == _errno.EROFS:
            code = "read_only"
        super().__init__(message, code=code)
        self.errno = errno


#: Codes of output errors after which no later write to the same file system can succeed.
CANNOT_WRITE_MORE = ("no_space", "read_only")


class DegenerateError(StitchError):
    """The data cannot determine the model (coincident or collinear points, rank deficiency)."""

    code = "degenerate"


class RegistrationError(StitchError):
    """Images could not be registered to each other (no verified overlap)."""

    code = "no_overlap"


class CanvasTooLargeError(StitchError):
    """The output canvas would exceed the configured size limit."""

    code = "canvas_too_large"


class MemoryLimitError(StitchError):
    """The work would not fit in the memory allowed (``memory_limit``)."""

    code = "memory_limit"


class ClusterError(StitchError):
    """The Dask cluster failed a task for reasons of its own (workers lost past Dask's retries,
    a connection dropped): the message says which and what to try."""

    code = "cluster_failed"
