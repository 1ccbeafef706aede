"""Shared fixtures: real data location, hardware options, seeded RNG."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--dxl-port", default=None, help="serial port of a real Dynamixel gripper")
    parser.addoption("--baxter-host", default=None, help="host:port of a real rosbridge on a Baxter")


@pytest.fixture
def rng() -> np.random.Generator:
    """A local, seeded random generator (never the global one)."""
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` (or ``$PALPATE_DATA``); skips with a reason when absent."""
    root = Path(os.environ.get("PALPATE_DATA", PROJECT_ROOT.parent / "shared" / "data"))
    if not root.is_dir():
        pytest.skip(f"real data folder {root} is absent (set PALPATE_DATA)")
    return root


@pytest.fixture
def dxl_port(request: pytest.FixtureRequest) -> str:
    port = request.config.getoption("--dxl-port")
    if not port:
        pytest.skip("needs a real Dynamixel: pass --dxl-port")
    return port


@pytest.fixture
def baxter_host(request: pytest.FixtureRequest) -> str:
    host = request.config.getoption("--baxter-host")
    if not host:
        pytest.skip("needs a real Baxter rosbridge: pass --baxter-host")
    return host
