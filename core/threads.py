"""How many threads one palpate process gives its numerics (flow pairs, FFTs, per-frame statistics).

All the cores by default.  A process that shares the machine with other
palpate processes (``palpate batch``'s workers) is given its share with
:func:`set_thread_budget`, so that two workers on two cores run two
threads, not four or eight that take turns.  The environment variable
``PALPATE_THREADS`` sets it for a whole process from outside.
"""

from __future__ import annotations

import os

__all__ = ["THREADS_VARIABLE", "set_thread_budget", "thread_budget"]

#: the environment variable that sets a process's budget (a whole number >= 1)
THREADS_VARIABLE = "PALPATE_THREADS"

_budget: int | None = None


def _cores() -> int:
    """The cores this process may run on (its CPU affinity where the platform tells it)."""
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity is not None else (os.cpu_count() or 1)


def thread_budget() -> int:
    """Threads this process's numerics may use at once, >= 1."""
    if _budget is not None:
        return _budget
    given = os.environ.get(THREADS_VARIABLE, "").strip()
    if given.isdigit() and int(given) >= 1:
        return int(given)
    return _cores()


def set_thread_budget(threads: int | None) -> None:
    """Give this process ``threads`` threads (None: back to the environment's or all the cores)."""
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise ValueError(f"a thread budget is a whole number >= 1, got {threads!r}")
    global _budget
    _budget = threads
