"""The process's thread budget (``palpate.threads``) and what ``batch`` hands its workers."""

from __future__ import annotations

import os

import pytest

from palpate.policy.trials import batch
from palpate.threads import THREADS_VARIABLE, set_thread_budget, thread_budget


@pytest.fixture(autouse=True)
def _budget_restored():
    yield
    set_thread_budget(None)


def test_the_budget_is_the_cores_then_the_environment_then_what_was_set(monkeypatch):
    monkeypatch.delenv(THREADS_VARIABLE, raising=False)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert thread_budget() == cores
    monkeypatch.setenv(THREADS_VARIABLE, "3")
    assert thread_budget() == 3
    monkeypatch.setenv(THREADS_VARIABLE, "zero")  # not a count: ignored, not a crash deep in an analysis
    assert thread_budget() == cores
    set_thread_budget(1)
    assert thread_budget() == 1
    for bad in (0, -2, 1.5):
        with pytest.raises(ValueError, match="whole number >= 1"):
            set_thread_budget(bad)


def test_batch_workers_inherit_their_share_of_the_blas_threads_and_the_user_keeps_his(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "7")  # set by the user: left alone
    with batch._workers_environment(2):
        assert os.environ["OMP_NUM_THREADS"] == os.environ["OPENBLAS_NUM_THREADS"] == "2"
        assert os.environ["MKL_NUM_THREADS"] == "7"
    assert "OMP_NUM_THREADS" not in os.environ and "OPENBLAS_NUM_THREADS" not in os.environ
    assert os.environ["MKL_NUM_THREADS"] == "7"
