"""Keep freed memory in a process that analyses one video after another (``palpate batch``, the loop's windows).

An analysis of a 640x480x243 video allocates and frees about 1.6 GB of
large arrays.  glibc's malloc gives large blocks (above its mmap threshold)
and the heap's free top back to the kernel when they are freed, so the next
video's arrays are new memory that the kernel hands over one page fault at
a time: measured 0.6-2.6 s of system time per video (20-40 % of a
one-thread analysis's CPU, more on two threads), against 0.1 s from the
second video on when freed memory stays in the process.  The peak memory is
the same (a process reaches it on its first video anyway).

Three ways, one setting: :data:`WORKER_HEAP_VARIABLES` for a worker process
started by this one (glibc reads them when the worker starts),
:func:`kept_heap` for this process (``mallopt``) while a batch runs in it,
and :func:`keep_freed_memory` for the rest of this process (the ``palpate``
command: the loop analyses window after window, ``analyze`` frees and
allocates the same large arrays stage after stage).
Other C libraries ignore the variables, and :func:`kept_heap` does nothing
there; both leave alone a process whose user set glibc's malloc variables.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import platform
from collections.abc import Iterator

__all__ = ["WORKER_HEAP_VARIABLES", "keep_freed_memory", "kept_heap", "user_tuned_malloc"]

log = logging.getLogger(__name__)

#: glibc's malloc environment for a worker: no block is given its own mapping (so none is unmapped when freed),
#: and the heap's free top is never trimmed (1 TiB: larger than any heap)
WORKER_HEAP_VARIABLES = {"MALLOC_MMAP_MAX_": "0", "MALLOC_TRIM_THRESHOLD_": str(1 << 40)}
#: variables through which a user tunes glibc's malloc; when one is set, palpate leaves malloc as the user has it
USER_MALLOC_VARIABLES = ("GLIBC_TUNABLES", "MALLOC_MMAP_MAX_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_",
                         "MALLOC_TOP_PAD_", "MALLOC_ARENA_MAX")

# mallopt's parameters (glibc's malloc.h) and glibc's defaults, restored after a batch in this process
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_DEFAULT_TRIM_THRESHOLD = 128 * 1024
_DEFAULT_MMAP_MAX = 65536
#: the largest trim threshold mallopt takes (an int): larger than any analysis's heap
_KEPT_TRIM_THRESHOLD = 2**31 - 1


def user_tuned_malloc() -> bool:
    """True when the environment tunes glibc's malloc (then palpate does not)."""
    return any(name in os.environ for name in USER_MALLOC_VARIABLES)


def _glibc() -> ctypes.CDLL | None:
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    try:
        return ctypes.CDLL("libc.so.6")
    except OSError:  # pragma: no cover - a glibc system without the usual soname
        return None


def _tunable_glibc() -> ctypes.CDLL | None:
    """glibc, unless this is another C library or the user tunes malloc."""
    return None if user_tuned_malloc() else _glibc()


def _keep(libc: ctypes.CDLL) -> None:
    libc.mallopt(_M_MMAP_MAX, 0)
    libc.mallopt(_M_TRIM_THRESHOLD, _KEPT_TRIM_THRESHOLD)


def keep_freed_memory() -> bool:
    """From now on, memory freed by this process stays in it (glibc only; for the rest of the process).

    Returns
    -------
    bool
        Whether malloc was changed (False: not glibc, or the user tunes malloc).
    """
    libc = _tunable_glibc()
    if libc is not None:
        _keep(libc)
    return libc is not None


@contextlib.contextmanager
def kept_heap() -> Iterator[bool]:
    """Within the block, memory freed by this process stays in it (glibc only); after it, glibc's defaults.

    Yields
    ------
    bool
        Whether malloc was changed (False: not glibc, or the user tunes malloc).
    """
    libc = _tunable_glibc()
    if libc is None:
        yield False
        return
    _keep(libc)
    try:
        yield True
    finally:
        libc.mallopt(_M_MMAP_MAX, _DEFAULT_MMAP_MAX)
        libc.mallopt(_M_TRIM_THRESHOLD, _DEFAULT_TRIM_THRESHOLD)
        libc.malloc_trim(0)  # what the batch kept goes back now
        log.debug("batch: malloc back to glibc's defaults")
