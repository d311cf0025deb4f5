"""The command line: every command is listed, and a command imports only what it needs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from omnilab_app.cli import COMMANDS, main

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def test_help_lists_every_command(capsys):
    try:
        main(["--help"])
    except SystemExit as exit_:
        assert exit_.code == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


def test_check_does_not_load_zenoh_or_pymunk():
    # DESIGN.md section 9: only the command that needs a package imports it.
    square = str(EXAMPLES / "square.task")
    probe = (
        "import sys; from omnilab_app.cli import main; "
        f"code = main(['check', '-q', {square!r}]); "
        "print('zenoh' in sys.modules, 'pymunk' in sys.modules, 'textual' in sys.modules, code)"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True
    ).stdout.split()
    assert out[-4:] == ["False", "False", "False", "0"]


def test_unknown_command_is_a_usage_error(capsys):
    try:
        main(["fly"])
    except SystemExit as exit_:
        assert exit_.code == 2
    assert "invalid choice: 'fly'" in capsys.readouterr().err
