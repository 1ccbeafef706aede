"""Values of command-line options shared by several commands, and the parser every command uses.

Each parser raises :class:`palpate.errors.UserError` naming the option, so a
command that parses inside ``run`` reports a bad value as one line with exit
code 2 before anything is written.

:class:`PalpateArgumentParser` takes a value that starts with a minus sign
and is a number or a comma list of numbers as a value, not as an option
(``--axis -0.1,0.99``, ``--center -3,4``, ``--tilt-deg -1e-3``): plain
argparse only does so for a single plain negative number.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from palpate.errors import UserError

__all__ = ["MIN_FRAME_SIDE_PX", "NEGATIVE_VALUE", "PalpateArgumentParser", "parse_size", "rig_file"]

#: smallest frame side the renderer draws (its SceneConfig.size bound), px
MIN_FRAME_SIDE_PX = 16

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
#: a word starting with "-" that is a value: a number, or a comma list of numbers whose first is negative
NEGATIVE_VALUE = re.compile(rf"^-(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?:,{_NUMBER})*$")


class PalpateArgumentParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` that reads negative numbers and comma lists of them as values.

    argparse decides whether a word starting with ``-`` is an option with a
    pattern of its own; this parser (and every sub-parser it makes, which
    argparse builds of the same class) widens that pattern to
    :data:`NEGATIVE_VALUE`.  No palpate option looks like a negative number,
    so nothing that was an option becomes a value.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # argparse keeps this pattern as an attribute of the parser; there is no public setting for it
        self._negative_number_matcher = NEGATIVE_VALUE


def parse_size(text: str, option: str = "--size") -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)`` = (width, height) = (cols, rows) in px.

    Both sides must be even (the lossless FFV1 writer would crop an odd
    side, :func:`palpate.sensing.video_writer.write_video`) and at least
    :data:`MIN_FRAME_SIDE_PX`.

    Raises
    ------
    UserError
        Naming ``option`` and the text, for anything else.
    """
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UserError(f"{option} {text!r}: expected WIDTHxHEIGHT, e.g. 640x480") from None
    if cols < MIN_FRAME_SIDE_PX or rows < MIN_FRAME_SIDE_PX or cols % 2 or rows % 2:
        raise UserError(f"{option} {text!r}: width and height must be even and at least {MIN_FRAME_SIDE_PX} px")
    return cols, rows


def rig_file(text: str | Path | None, option: str = "--config") -> Path:
    """The rig file an option names: a shipped rig by name (``dynamixel_xm430``) or a path.

    A file that exists at ``text`` is that file; otherwise a bare name (no
    folder, no suffix) is a shipped rig
    (:func:`palpate.policy.loop.shipped_rigs.rig_path`), and anything else is
    a path (a missing one is reported when it is read, naming the file).

    Parameters
    ----------
    text : str or Path or None
        None: the shipped mock rig.
    option : str
        The option's name, for the message ("" for none).

    Raises
    ------
    ConfigError
        A bare name that is no shipped rig; the message lists the shipped ones.
    """
    from palpate.config import ConfigError
    from palpate.policy.loop.shipped_rigs import rig_path

    if text is None:
        return rig_path(None)
    if Path(text).is_file():
        return Path(text)
    try:
        return rig_path(str(text))
    except ConfigError as exc:
        raise ConfigError(f"{option} {text}: {exc}" if option else str(exc)) from None
