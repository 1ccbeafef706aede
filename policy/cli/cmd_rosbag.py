"""``palpate rosbag``: being built (placeholder so the command table is fixed)."""

from __future__ import annotations

import argparse

from palpate.errors import UserError

HELP = "(being built)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """No arguments yet."""


def run(args: argparse.Namespace) -> int:
    """Not built yet."""
    raise UserError("palpate rosbag: not built yet")
