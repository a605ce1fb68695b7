"""Read-only containers for frozen results: arrays made read-only views, and a read-only mapping
that pickles (results cross process boundaries in batch jobs)."""

from __future__ import annotations

from collections.abc import Iterator, Mapping

import numpy as np

__all__ = ["readonly", "FrozenMap", "freeze"]


# --------------------------------------------------------------------------------------------
def readonly(a) -> np.ndarray | None:
    """A read-only view of ``a`` as an ndarray (no copy; the caller's own array stays writable)."""
    if a is None:
        return None
    v = np.asarray(a).view()
    v.flags.writeable = False
    return v


class FrozenMap(Mapping):
    """A read-only mapping (a frozen result's dict): lookups as a dict, no item assignment.

    Unlike :class:`types.MappingProxyType` it pickles, so results can cross process boundaries.
    """

    __slots__ = ("_d",)

    def __init__(self, data=()) -> None:
        self._d = dict(data)

    def __getitem__(self, key):
        return self._d[key]

    def __iter__(self) -> Iterator:
        return iter(self._d)

    def __len__(self) -> int:
        return len(self._d)

    def __repr__(self) -> str:
        return f"FrozenMap({self._d!r})"

    def __eq__(self, other) -> bool:
        return dict(self._d) == dict(other) if isinstance(other, Mapping) else NotImplemented

    def __hash__(self):
        raise TypeError("FrozenMap is not hashable")

    def __reduce__(self):
        return FrozenMap, (self._d,)


def freeze(obj, *names: str) -> None:
    """Replace the named fields of a frozen dataclass by read-only views."""
    for n in names:
        object.__setattr__(obj, n, readonly(getattr(obj, n)))
