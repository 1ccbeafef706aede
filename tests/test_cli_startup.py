"""The command line imports only the command asked for, and listing commands or options needs no numerics."""

from __future__ import annotations

import subprocess
import sys

import pytest

from palpate.policy.cli.main import COMMANDS, build_parser, main, requested_command

#: modules that take most of a start-up (numerics, OpenCV, plotting): none is needed to list commands or options
HEAVY_MODULES = ("numpy", "cv2", "scipy", "matplotlib", "sklearn", "filterpy")

_LIST_AND_REPORT = """
import contextlib, io, sys
from palpate.policy.cli.main import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    try:
        main(sys.argv[1:])
    except SystemExit as exc:
        assert exc.code == 0, exc.code
print(repr(out.getvalue()))
print("imported: " + ",".join(m for m in {heavy!r} if m in sys.modules))
"""


@pytest.mark.parametrize("argv", [["--help"], ["analyze", "--help"], ["-v", "batch", "--help"]])
def test_listing_commands_and_options_imports_no_numerics(argv):
    script = _LIST_AND_REPORT.format(heavy=HEAVY_MODULES)
    done = subprocess.run([sys.executable, "-c", script, *argv], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    help_text, heavy = done.stdout.strip().splitlines()[-2:]
    assert heavy == "imported:", f"palpate {' '.join(argv)} {heavy}"
    if argv == ["--help"]:
        assert all(name in help_text for name in COMMANDS)
    else:
        assert "--period-frames" in help_text if "analyze" in argv else "--workers" in help_text


def test_a_command_parser_built_alone_is_the_one_built_with_all_the_others():
    full, modules = build_parser()
    assert set(modules) == set(COMMANDS)
    for name in COMMANDS:
        alone, loaded = build_parser([name])
        assert set(loaded) == {name}
        sub_full = full._subparsers._group_actions[0].choices[name]
        sub_alone = alone._subparsers._group_actions[0].choices[name]
        assert sub_alone.format_help() == sub_full.format_help(), name
    assert alone.format_help() == full.format_help()  # the command list is the same whatever is loaded


def test_the_command_is_the_first_word_that_is_not_an_option():
    assert requested_command(["-v", "--debug", "analyze", "clip.mkv", "--json"]) == "analyze"
    assert requested_command(["batch", "analyze"]) == "batch"
    assert requested_command(["--help"]) is None
    assert requested_command(["analyse", "clip.mkv"]) is None  # no such command: argparse says so
    parser, _ = build_parser([])
    top_level = [a for a in parser._actions if a.option_strings]
    assert top_level and all(a.nargs == 0 for a in top_level)  # none takes a value the scan could take for a command


def test_an_unknown_command_is_a_usage_error_listing_the_commands(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["analyse", "clip.mkv"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'analyse'" in err and "analyze" in err


def test_a_command_after_the_top_level_options_runs(capsys):
    code = main(["-v", "config", "show", "mock"])
    assert code == 0 and "configs/rigs/mock.yaml" in capsys.readouterr().out
