"""``palpate config show|copy``: a rig file as palpate reads it, and a shipped rig copied to edit.

``palpate config show NAME|PATH`` loads and validates a rig (a shipped
rig by name, e.g. ``dynamixel_xm430``, or any rig file) and prints every
setting, defaults included, one per line as the dotted key ``probe --set``
takes, with its unit; ``--json`` prints one object (``config``, ``units``).
``palpate config copy NAME DEST`` copies a shipped rig's file (its comments
kept) to DEST (a file, or a folder to hold ``NAME.yaml``) so it can be
edited; an existing file is kept unless ``--force``.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from palpate.atomic import atomic_write_text
from palpate.errors import UserError
from palpate.jsonable import to_plain
from palpate.policy.cli.arguments import rig_file
from palpate.policy.loop.rig import RigConfig, load_rig_config
from palpate.policy.loop.shipped_rigs import rig_path, shipped_rig_names

__all__ = ["show_config", "copy_rig", "unit_of", "config_rows"]

#: unit of a setting by the end of its name (longest first: "_mm_s" before "_s"); the names follow DESIGN.md
_SUFFIX_UNITS = (
    ("_px_per_frame", "px/frame"),
    ("_n_per_ma", "N/mA"),
    ("_mm_s", "mm/s"),
    ("_ma", "mA"),
    ("_mm", "mm"),
    ("_s", "s"),
    ("_hz", "Hz"),
    ("_deg", "deg"),
    ("_px", "px"),
    ("_n", "N"),
    ("_frames", "frames"),
)
#: settings in the device's own effort unit (limits.effort_unit): their names carry no unit
_EFFORT_KEYS = ("limits.max_effort", "probe.contact.effort_threshold", "probe.damage.effort_tolerance",
                "decision.lift_effort")
#: settings whose unit their name does not say
_NAMED_UNITS = {
    "probe.ramp.energy_threshold": "px^2/frame^2 (amplified flow)",
    "fps": "Hz",
    "ticks_closed": "ticks",
    "ticks_open": "ticks",
    "baud": "bit/s",
    "camera.opencv.size": "px (width, height)",
    "camera.synthetic.size": "px (width, height)",
    "limits.effort_trip_margin": "fraction of max_effort",
    "limits.speed_margin": "fraction of max_speed_mm_s",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = f"shipped rigs: {', '.join(shipped_rig_names())}"
    sub = parser.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    show = sub.add_parser("show", help="a rig's resolved, validated settings with their units")
    show.add_argument("rig", help="a shipped rig's name (e.g. dynamixel_xm430) or a rig file")
    show.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                      help="show the rig as `probe --set` would change it (dotted key), repeatable")
    show.add_argument("--json", action="store_true", help="print one JSON object")
    copy = sub.add_parser("copy", help="copy a shipped rig's file to edit it")
    copy.add_argument("rig", help=f"a shipped rig's name ({', '.join(shipped_rig_names())})")
    copy.add_argument("dest", type=Path, help="the new rig file, or a folder to hold NAME.yaml")
    copy.add_argument("--force", action="store_true", help="overwrite DEST if it exists")


def unit_of(key: str, effort_unit: str) -> str | None:
    """The unit of a setting given by its dotted key (None: a count, a ratio, a name or a flag).

    Parameters
    ----------
    key : str
        e.g. ``"limits.max_speed_mm_s"``.
    effort_unit : str
        The rig's ``limits.effort_unit``, for the settings in the device's effort unit.
    """
    if key in _EFFORT_KEYS:
        return effort_unit
    leaf = key.rsplit(".", 1)[-1]
    for name in (key, leaf):
        if name in _NAMED_UNITS:
            return _NAMED_UNITS[name]
    for suffix, unit in _SUFFIX_UNITS:
        if leaf.endswith(suffix):
            return unit
    return None


def _flatten(value: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    if isinstance(value, dict) and value:
        for key, item in value.items():
            yield from _flatten(item, f"{prefix}.{key}" if prefix else str(key))
    else:
        yield prefix, value


def config_rows(cfg: RigConfig) -> list[tuple[str, Any, str | None]]:
    """Every setting of a validated rig as ``(dotted key, value, unit)``, in the file's order.

    The dotted keys are those ``palpate probe --set KEY=VALUE`` takes.
    """
    unit = cfg.limits.effort_unit
    return [(key, value, unit_of(key, unit)) for key, value in _flatten(to_plain(cfg))]


def show_config(rig: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """The resolved, validated rig ``rig`` (a shipped rig's name or a file) as a plain dict.

    Returns
    -------
    dict
        ``rig`` (its name), ``file``, ``shipped`` (whether it is one of the
        shipped rigs), ``effort_unit``, ``config`` (every setting, defaults
        included) and ``units`` (dotted key -> unit, for the settings that have one).

    Raises
    ------
    ConfigError
        An unknown name (the shipped ones are listed) or a file that does not validate.
    """
    path = rig_file(rig, "")
    cfg = load_rig_config(path, overrides)
    shipped = path.resolve().parent == rig_path("mock").resolve().parent
    return {
        "rig": cfg.name,
        "file": str(path),
        "shipped": shipped,
        "effort_unit": cfg.limits.effort_unit,
        "config": to_plain(cfg),
        "units": {key: unit for key, _, unit in config_rows(cfg) if unit is not None},
    }


def copy_rig(name: str, dest: str | Path, *, force: bool = False) -> Path:
    """Copy the shipped rig ``name``'s file (comments kept) to ``dest``; returns the file written.

    Parameters
    ----------
    name : str
        A shipped rig's name.
    dest : path
        The new file, or an existing folder (the file is then ``dest/name.yaml``).
    force : bool
        Overwrite an existing file.

    Raises
    ------
    UserError
        ``name`` is no shipped rig, ``dest`` exists and ``force`` is false,
        or its folder does not exist.
    """
    if name not in shipped_rig_names():
        raise UserError(f"no shipped rig {name!r} (shipped: {', '.join(shipped_rig_names())}); "
                        "any rig file can be copied as a file")
    source = rig_path(name)
    dest = Path(dest)
    if dest.is_dir():
        dest = dest / source.name
    if not dest.parent.is_dir():
        raise UserError(f"{dest}: the folder {dest.parent} does not exist")
    text = source.read_text(encoding="utf-8")
    if force:
        return atomic_write_text(dest, text)
    try:
        fd = os.open(dest, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        raise UserError(f"{dest}: the file exists; choose another name, or give --force to overwrite it") from None
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)
    return dest


def _value_text(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value_text(v) for v in value) + "]"
    return str(value)


def _show(args: argparse.Namespace) -> int:
    shown = show_config(args.rig, args.overrides)
    if args.json:
        print(json.dumps(shown, indent=1))
        return 0
    kind = "shipped rig" if shown["shipped"] else "rig"
    print(f"{kind} {shown['rig']}: {shown['file']}")
    print(f"validated; efforts in {shown['effort_unit']} (limits.effort_unit); "
        "change a value for one run with `palpate probe --set KEY=VALUE`")
    rows = [(key, value, unit_of(key, shown["effort_unit"])) for key, value in _flatten(shown["config"])]
    width = max(len(key) for key, _, _ in rows)
    for key, value, unit in rows:
        print(f"{key:<{width}}  {_value_text(value)}{'' if unit is None or value is None else ' ' + unit}")
    return 0


def _copy(args: argparse.Namespace) -> int:
    written = copy_rig(args.rig, args.dest, force=args.force)
    print(f"copied the shipped rig {args.rig} to {written}")
    print(f"edit it (the port, the calibration, the limits), then check it with `palpate config show {written}`")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.config_command == "show":
        return _show(args)
    return _copy(args)
