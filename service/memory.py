"""Giving freed memory back to the operating system (glibc's ``malloc_trim``).

A large request (big images, many parts) grows the heap; glibc keeps the freed pages for reuse, so the
process's RSS stays high after a burst. :func:`trim` returns them; the service calls it when it has been
idle for a moment after serving (``service.api.app``). Elsewhere than glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools


@functools.cache
def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        libc = ctypes.CDLL(name)
        libc.malloc_trim  # noqa: B018 - glibc only
    except (OSError, AttributeError):
        return None
    return libc


def trim() -> bool:
    """Return the free memory at the top and inside of glibc's heaps to the OS; True if glibc did."""
    libc = _libc()
    return bool(libc is not None and libc.malloc_trim(0))
