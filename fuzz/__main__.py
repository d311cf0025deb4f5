"""Run one harness under atheris: `python -m fuzz NAME [libFuzzer arguments]` (`make fuzz`).

The harness module is imported with our receive path's packages instrumented for coverage
(only `link`, which the serial line's code is: instrumenting every loaded module took 23 s),
and its `check(data)` is the fuzz target: an AssertionError or any other exception is a find.
"""

from __future__ import annotations

import importlib
import sys

HARNESSES = ("serial_rx",)


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in HARNESSES:
        print(f"usage: python -m fuzz {{{'|'.join(HARNESSES)}}} [libFuzzer args]", file=sys.stderr)
        return 2
    import atheris

    with atheris.instrument_imports(include=["link"]):
        harness = importlib.import_module(f"fuzz.{argv[0]}")
    harness.check(b"")  # load the robot description before the first timed input
    # libFuzzer runs argv[0] again through the shell for -merge and -fork: this command.
    atheris.Setup([f"{sys.executable} -m fuzz {argv[0]}", *argv[1:]], harness.check)
    atheris.Fuzz()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
