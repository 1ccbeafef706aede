"""The README's layout table says where every package lives, and pyproject agrees with it."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _layout_rows() -> dict[str, str]:
    """folder -> import name, from the README's "Layout" table (rows with an import name)."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for folder, name in re.findall(r"^\| `([\w/]+)/` \| `([\w.]+)` \|", section, flags=re.M):
        rows[folder] = name
    return rows


def test_layout_table_matches_the_package_map():
    package_dir = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    listed = {name: folder for folder, name in _layout_rows().items()}
    # every row of the table is a real mapping, and every mapped package of more than one level
    # below a listed one (palpate.policy itself only holds the rooms) is in the table
    for name, folder in listed.items():
        assert package_dir.get(name) == folder, f"README says {folder}/ is {name}; pyproject maps {package_dir.get(name)}"
    missing = {name for name in package_dir if name not in listed and name != "palpate.policy"}
    assert not missing, f"packages missing from the README's layout table: {sorted(missing)}"


def test_every_code_folder_is_in_the_table():
    folders = {p.name for p in ROOT.iterdir() if p.is_dir() and any(p.glob("*.py")) and p.name not in ("tests", "bench", "examples", "tools")}
    rooms = {f"policy/{p.name}" for p in (ROOT / "policy").iterdir() if p.is_dir() and any(p.glob("*.py"))}
    described = set(_layout_rows())
    assert (folders - {"policy"}) | rooms <= described, sorted(((folders - {"policy"}) | rooms) - described)
