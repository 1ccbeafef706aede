"""Freed memory stays in the process (glibc): ``batch`` for its next trial, the ``palpate`` command for its
next stage or window; a user's malloc settings are left alone."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from palpate import heap
from palpate.heap import USER_MALLOC_VARIABLES, WORKER_HEAP_VARIABLES, kept_heap
from palpate.policy.cli import main as cli_main
from palpate.policy.trials import batch

#: a block well above glibc's mmap threshold (32 MB at most), like one of an analysis's arrays
BLOCK_BYTES = 40 * 2**20
#: numpy asks for transparent huge pages (2 MB) for large arrays, so a fresh block costs a fault per 2 MB at least
#: (per 4 KB page where the kernel gives no huge pages)
FEWEST_FRESH_FAULTS = BLOCK_BYTES // (2 * 2**20) // 2


#: the minor page faults of allocating, filling and freeing one large block after one such block was freed, in a
#: fresh interpreter: glibc's malloc settings are per process, and a test worker's may have been changed by
#: whatever it ran before (the dynamic mmap threshold, a kept heap)
FAULTS_SCRIPT = (
    "import platform, resource\n"
    "import numpy as np\n"
    "from palpate.heap import keep_freed_memory, kept_heap\n"
    f"n = {BLOCK_BYTES}\n"
    "def faults():\n"
    "    np.ones(n, np.uint8)\n"
    "    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt\n"
    "    block = np.empty(n, np.uint8); block.fill(1); del block\n"
    "    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before\n"
)


def _in_a_fresh_process(steps: str) -> list[str]:
    """The words ``steps`` prints, run after :data:`FAULTS_SCRIPT` in a new interpreter (this environment's)."""
    run = subprocess.run([sys.executable, "-c", FAULTS_SCRIPT + steps], capture_output=True, text=True, check=True)
    return run.stdout.split()


def _without_user_malloc_variables(monkeypatch) -> None:
    for name in USER_MALLOC_VARIABLES:
        monkeypatch.delenv(name, raising=False)


def test_a_kept_heap_hands_the_freed_block_back_without_page_faults(monkeypatch):
    _without_user_malloc_variables(monkeypatch)
    out = _in_a_fresh_process(
        "default = faults()\n"
        "with kept_heap() as kept:\n"
        "    inside = faults()\n"
        "print(kept, default, inside, faults(), platform.libc_ver()[0])\n")
    kept, default, inside, after, libc = out[0] == "True", int(out[1]), int(out[2]), int(out[3]), out[4]
    assert default >= FEWEST_FRESH_FAULTS  # glibc's default: unmapped, then faulted in again
    if not kept:  # another C library: nothing to keep, nothing changed
        assert libc != "glibc"
        return
    assert inside <= 2
    assert after >= FEWEST_FRESH_FAULTS  # and glibc's defaults are back after it


def test_a_user_who_tunes_malloc_keeps_his_settings(monkeypatch):
    _without_user_malloc_variables(monkeypatch)
    monkeypatch.setenv("GLIBC_TUNABLES", "glibc.malloc.arena_max=2")
    with kept_heap() as kept:
        assert kept is False
    with batch._workers_environment(1):
        assert not any(name in os.environ for name in WORKER_HEAP_VARIABLES)


def test_workers_inherit_the_heap_variables_while_the_pool_lives(monkeypatch):
    _without_user_malloc_variables(monkeypatch)
    with batch._workers_environment(1):
        assert all(os.environ[name] == value for name, value in WORKER_HEAP_VARIABLES.items())
    assert not any(name in os.environ for name in WORKER_HEAP_VARIABLES)


def test_freed_memory_stays_in_a_process_for_the_rest_of_it(monkeypatch):
    _without_user_malloc_variables(monkeypatch)
    out = _in_a_fresh_process(
        "default = faults()\n"
        "kept = keep_freed_memory()\n"
        "print(kept, default, faults(), faults(), platform.libc_ver()[0])\n")
    kept, default, after, later, libc = out[0] == "True", int(out[1]), int(out[2]), int(out[3]), out[4]
    assert default >= FEWEST_FRESH_FAULTS
    if not kept:
        assert libc != "glibc"
        return
    assert after <= 2 and later <= 2


def test_the_palpate_command_keeps_freed_memory(monkeypatch):
    calls = []
    monkeypatch.setattr(heap, "keep_freed_memory", lambda: calls.append(True) or True)
    monkeypatch.setattr(sys, "argv", ["palpate", "--version"])
    with pytest.raises(SystemExit) as ended:
        cli_main.console()
    assert ended.value.code == 0 and calls == [True]
