"""The serial line's receive side against inputs a fuzzer chose (fuzz/serial_rx.py, issue 14,
item 4): every input kept in fuzz/corpus/serial_rx (the seeds, and any input that once broke a
property, kept with its fix), and a short coverage-guided atheris run from them (5,000 inputs;
`make fuzz` runs for minutes). The properties are the harness's: nothing raises in the receive
task, the two good frames after any garbage both come through (resynchronisation within one
frame), every byte and frame is counted."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from fuzz.serial_rx import check

REPO = Path(__file__).resolve().parents[1]
CORPUS = REPO / "fuzz" / "corpus" / "serial_rx"
KEPT = sorted(CORPUS.iterdir())


def test_every_kept_input_keeps_every_property() -> None:
    assert len(KEPT) >= 10, KEPT  # the corpus is there
    broken = {}
    for path in KEPT:
        try:
            check(path.read_bytes())
        except Exception as exc:  # every input's failure, named, not the first
            broken[path.name] = repr(exc)
    assert not broken, broken


@pytest.mark.timeout(120)
def test_five_thousand_guided_inputs_break_nothing(tmp_path: Path) -> None:
    # New inputs go to tmp_path (read the corpus, never write it); any failing input would be
    # written as crash-* in tmp_path and the run would exit non-zero.
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "fuzz",
            "serial_rx",
            str(tmp_path),
            str(CORPUS),
            "-runs=5000",
            f"-artifact_prefix={tmp_path}/",
            "-seed=1",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=110,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Done 5000 runs" in done.stderr, done.stderr[-2000:]
    assert not list(tmp_path.glob("crash-*"))
