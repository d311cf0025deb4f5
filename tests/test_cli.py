"""The command line: every command is listed, and a command imports only what it needs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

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


def test_blackbox_without_ipc1_fails_naming_why_and_writes_nothing(tmp_path, net_overrides, capsys):
    # Nothing runs on these free loopback ports: no IPC-1 answers, so there is no record to
    # write; the command says so (exit 1, a RunFailed) instead of writing an empty file.
    sets = [a for o in net_overrides for a in ("--set", o)]
    code = main(["blackbox", "-o", str(tmp_path / "out"), "--timeout", "0.5", *sets])
    assert code == 1
    err = capsys.readouterr().err
    assert "no flight record" in err and "no reply from IPC-1" in err, err
    assert list((tmp_path / "out").iterdir()) == []


@pytest.mark.parametrize("command", ["sim", "ipc1", "ipc2", "up"])
def test_a_bad_wake_latency_stops_a_host_command_before_anything_starts(
    command, monkeypatch, capsys
):
    # Checked at the edge: exit 2 with the variable and what it takes, no host started (the
    # command's own run() is never reached, so nothing listens and nothing is written).
    from omnilab.runtime import CPU_WAKE_LATENCY_ENV

    monkeypatch.setenv(CPU_WAKE_LATENCY_ENV, "fast")
    started = []
    monkeypatch.setattr(f"omnilab_app.commands.{command}.run", lambda args: started.append(1))
    assert main([command]) == 2
    err = capsys.readouterr().err
    assert f"omnilab {command}: {CPU_WAKE_LATENCY_ENV}='fast'" in err and "'off'" in err, err
    assert started == []
