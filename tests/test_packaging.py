"""The wheel installs one import package, ``palpate``, with its configs, and nothing generic at the top.

The wheel is built from a clean copy of the source tree (so no stale
``build/`` output can leak in).  The venv's own setuptools is too old for
``pyproject.toml`` (PEP 639 license string needs setuptools >= 77), so
when it is, pip builds in its usual isolated environment, fetching the
build requirements from the package index.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from importlib import metadata
from pathlib import Path

import pytest

from palpate.mocks.catalogue import load_catalogue

ROOT = Path(__file__).resolve().parents[1]
CODE_FOLDERS = ("actuators", "sensing", "perception", "policy", "mocks", "configs")
_SKIP = shutil.ignore_patterns(".venv", ".git", "build", "*.egg-info", "__pycache__", ".pytest_cache",
                               ".hypothesis", "runs", "out", "tests", "bench")


def _setuptools_is_recent() -> bool:
    try:
        return int(metadata.version("setuptools").split(".")[0]) >= 77
    except metadata.PackageNotFoundError:
        return False


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("wheel")
    source = work / "src"
    shutil.copytree(ROOT, source, ignore=_SKIP)
    command = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(work / "dist"), str(source)]
    if _setuptools_is_recent():
        command.insert(4, "--no-build-isolation")
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    (built,) = (work / "dist").glob("palpate-*.whl")
    return built


def test_only_palpate_at_the_top(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    tops = {name.split("/")[0] for name in names}
    dist_info = {t for t in tops if t.startswith("palpate-") and t.endswith(".dist-info")}
    assert len(dist_info) == 1 and tops == {"palpate"} | dist_info
    assert not tops & set(CODE_FOLDERS)
    for folder in CODE_FOLDERS:
        assert f"palpate/{folder}/__init__.py" in names


def test_configs_and_console_script_are_shipped(wheel: Path) -> None:
    archive = zipfile.ZipFile(wheel)
    names = archive.namelist()
    assert "palpate/configs/objects.yaml" in names
    assert "palpate/mocks/render.py" in names and "palpate/policy/cli/cmd_simulate.py" in names
    (entry_points,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
    assert "palpate = palpate.policy.cli.main:console" in archive.read(entry_points).decode()


def test_installed_wheel_imports_from_its_own_folder(wheel: Path, tmp_path: Path) -> None:
    target = tmp_path / "site"
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--no-index",
                           "--target", str(target), str(wheel)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert not {p.name for p in target.iterdir()} & set(CODE_FOLDERS)
    probe = (
        "import palpate.mocks, palpate.perception, palpate.mocks.catalogue as c;"
        "print(palpate.mocks.__file__); print(len(c.load_catalogue()))"
    )
    env = {**os.environ, "PYTHONPATH": str(target)}
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, env=env,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    where, count = run.stdout.split()
    assert Path(where).is_relative_to(target) and int(count) == len(load_catalogue())  # the wheel ships every object
