"""The layers import one way: checked on the source (ast) and on what importing the loop loads.

Every ``import`` statement is read, inside functions too, so a lazy import
counts as much as one at module level.  The rules (DESIGN.md, issue 10):

* perception imports only itself and the shared base;
* actuators and sensing import neither policy nor mocks;
* the shared base (the root package ``palpate``) imports no layer;
* the loop (policy/loop) never imports mocks: it reaches the simulated
  devices through the driver registry (:mod:`palpate.drivers`) only;
* offline trials (policy/trials) do not import the command line (policy/cli).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: source folder -> import name (pyproject's package-dir)
PACKAGES = {
    "core": "palpate",
    "actuators": "palpate.actuators",
    "sensing": "palpate.sensing",
    "perception": "palpate.perception",
    "mocks": "palpate.mocks",
    "policy": "palpate.policy",
}

#: the shared base every layer may import
SHARED_BASE = frozenset({
    "palpate", "palpate.errors", "palpate.config", "palpate.clock", "palpate.atomic", "palpate.jsonable", "palpate.lazy",
    "palpate.drivers", "palpate.threads",
})

LAYERS = ("palpate.actuators", "palpate.sensing", "palpate.perception", "palpate.policy", "palpate.mocks",
          "palpate.configs")


@dataclass(frozen=True)
class Import:
    """One imported module, where it is imported."""

    importer: str  # module name of the importing file
    target: str  # absolute name of the imported module
    where: str  # path:line

    def __str__(self) -> str:
        return f"{self.where}: {self.importer} imports {self.target}"


def _module_name(path: Path) -> str:
    relative = path.relative_to(ROOT)
    package = PACKAGES[relative.parts[0]]
    parts = list(relative.with_suffix("").parts[1:])
    if parts and parts[-1] == "__init__":
        parts.pop()
    return ".".join([package, *parts])


def _is_module(name: str) -> bool:
    """Whether ``name`` is a palpate module or package in the source tree."""
    if name != "palpate" and not name.startswith("palpate."):
        return False
    for folder, package in sorted(PACKAGES.items(), key=lambda kv: -len(kv[1])):
        if name == package or name.startswith(package + "."):
            rest = name[len(package):].lstrip(".").split(".") if name != package else []
            base = ROOT / folder / Path(*rest) if rest else ROOT / folder
            return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()
    return False


def _imports_of(path: Path) -> list[Import]:
    importer = _module_name(path)
    is_package = path.name == "__init__.py"
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: list[Import] = []
    for node in ast.walk(tree):
        where = f"{path.relative_to(ROOT)}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Import):
            found += [Import(importer, alias.name, where) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = importer.split(".")
                anchor = anchor if is_package else anchor[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                module = ".".join(anchor + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            for alias in node.names:
                candidate = f"{module}.{alias.name}"
                found.append(Import(importer, candidate if _is_module(candidate) else module, where))
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if name in ("import_module", "__import__") and isinstance(node.args[0].value, str):
                found.append(Import(importer, node.args[0].value, where))  # an import by name
    return found


def _all_imports() -> list[Import]:
    files = [p for folder in PACKAGES for p in sorted((ROOT / folder).rglob("*.py"))]
    assert files, "no sources found"
    return [imp for path in files for imp in _imports_of(path)]


IMPORTS = _all_imports()


def _within(name: str, *packages: str) -> bool:
    return any(name == p or name.startswith(p + ".") for p in packages)


def _palpate(imp: Import) -> bool:
    return _within(imp.target, "palpate")


def _violations(importer_in: tuple[str, ...], forbidden) -> list[str]:
    return [str(imp) for imp in IMPORTS if _within(imp.importer, *importer_in) and _palpate(imp) and forbidden(imp)]


def test_the_walk_sees_the_known_imports():
    # a sanity check of the parser itself: lazy, relative and "from palpate import x" forms are resolved
    seen = {(imp.importer, imp.target) for imp in IMPORTS}
    assert ("palpate.policy.loop.rig", "palpate.drivers") in seen
    assert ("palpate.mocks.drivers", "palpate.mocks.gripper") in seen  # imported inside a function
    assert ("palpate.policy.loop.probe", "palpate.policy.loop.rig") in seen


def test_perception_imports_only_itself_and_the_shared_base():
    bad = _violations(("palpate.perception",),
                      lambda imp: not (_within(imp.target, "palpate.perception") or imp.target in SHARED_BASE))
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("layer", ["palpate.actuators", "palpate.sensing"])
def test_devices_import_neither_policy_nor_mocks(layer):
    bad = _violations((layer,), lambda imp: _within(imp.target, "palpate.policy", "palpate.mocks"))
    assert not bad, "\n".join(bad)


def test_the_shared_base_imports_no_layer():
    base = [imp for imp in IMPORTS if not _within(imp.importer, *LAYERS)]
    assert {"palpate.drivers", "palpate.config", "palpate.errors"} <= {imp.importer for imp in base}
    bad = [str(imp) for imp in base if _within(imp.target, *LAYERS)]
    assert not bad, "\n".join(bad)


def test_the_loop_reaches_mocks_only_through_the_registry():
    bad = _violations(("palpate.policy.loop",), lambda imp: _within(imp.target, "palpate.mocks"))
    assert not bad, "\n".join(bad)


def test_offline_trials_do_not_import_the_command_line():
    bad = _violations(("palpate.policy.trials",), lambda imp: _within(imp.target, "palpate.policy.cli"))
    assert not bad, "\n".join(bad)


HEAVY = ("dynamixel_sdk", "roslibpy", "serial", "matplotlib", "dask", "distributed")


def test_importing_the_loop_loads_no_sdk_no_figures_no_dask_and_no_mock():
    code = (
        "import json, sys\n"
        "import palpate.policy.loop.probe\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    loaded = json.loads(out.stdout)
    heavy = [m for m in loaded if m.split(".")[0] in HEAVY]
    mocks = [m for m in loaded if _within(m, "palpate.mocks")]
    assert not heavy and not mocks, (heavy, mocks)
    assert "palpate.policy.loop.rig" in loaded
