"""Compiled kernels: the pure-Python modules of the 1 ms paths, compiled by mypyc where it can.

The modules in `MODULES` are plain typed Python and stay the source and the reference. `make
kernels` (part of the Makefile's set-up: `omnilab.kernels.main(["build"])`) compiles those same
files with mypyc (it ships with mypy) into extension modules beside them, which Python imports
before the .py. Two kinds: the arithmetic of the 1 ms paths (the servo's tick, the odometer, the
overload check, the world's plant step: about two thirds of their interpreted price, the virtual
square 1.45-1.6 times faster), and the code that runs it every tick (the scheduler, the serial
endpoint, the hosts' tasks, the virtual run's loop), whose calls between objects were then most
of a tick (1.2-1.5 times faster again).

A compiled module is used only while it, and every other, is what its source says (all or none:
they are compiled against each other's native classes): the build writes the SHA-256
of each source it compiled to `MANIFEST`, and `KernelGuard` (a meta-path finder that `omnilab`,
`link`, `ipc1_control`, `sim`, `ipc2_sonar` and `omnilab_app` install on import) imports the
pure sources instead when a source has changed since (with one warning naming it),
when there is no extension, or when OMNILAB_PURE=1 asks for the reference. No C compiler, no
mypyc: the build says so and the pure modules run, with the same results (tests/test_kernels.py
holds the two to the same bytes).

A compiled class is a native class: interpreted code cannot subclass it, nor replace a method on
an instance, nor put a wrapper where a compiled attribute is typed with it (count or observe
through the object's own fields instead); it has no __dict__ (`dataclasses.asdict`, not
`vars()`), a module function assigned in a compiled class body does not bind as a method (write
the method), and a compiled function checks its arguments' declared types. Code that must do
otherwise runs with OMNILAB_PURE=1.
A compiled frozen dataclass keeps the __init__ that `dataclass` generates, interpreted, ~20 times
the cost of a compiled one: the records made every millisecond (`Pose2D`, `Twist`,
`DriveCommand`, `DriveState`, `Tick`) write theirs out with `object.__setattr__`, still frozen,
equal and hashed as dataclasses; `RECORDS` lists them and a test holds each __init__ to its fields.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

# The hot paths of a tick, in dependency order: the arithmetic of the 1 ms paths first, then
# the code that runs it every tick (the scheduler, the serial line's endpoint, the three hosts'
# tasks and the virtual run's loop), whose calls between objects were most of a tick's cost once
# the arithmetic was compiled. Left out: ipc1_control.servo (its parameter dataclasses' Literal
# annotations, which the schema loader reads, do not survive compilation; the PID's law is
# ipc1_control.pid for that reason) and link.frames (mypyc rejects the frame records' layout).
MODULES = (
    "omnilab.geometry",
    "link.bus",
    "ipc1_control.kinematics",
    "ipc1_control.pid",
    "ipc1_control.servo_loop",
    "ipc1_control.overload",
    "ipc1_control.flight",
    "sim.motor",
    "sim.plant",
    "omnilab.runtime",
    "link.line",
    "link.endpoint",
    "ipc1_control.bases",
    "ipc1_control.mission",
    "ipc1_control.executive",
    "sim.sonar",
    "sim.process",
    "ipc2_sonar.schedule",
    "ipc2_sonar.core",
    "omnilab_app.virtual",
)
# Frozen dataclasses of the modules above with a written-out __init__ (see the docstring).
RECORDS = (
    ("omnilab.geometry", "Pose2D"),
    ("omnilab.geometry", "Twist"),
    ("link.bus", "DriveCommand"),
    ("link.bus", "DriveState"),
    ("omnilab.runtime", "Tick"),
)
ROOT = Path(__file__).resolve().parent.parent  # the checkout: each module's source is under it
MANIFEST = Path(__file__).resolve().with_name("kernels.json")  # written by build(), not in git
PURE_ENV = "OMNILAB_PURE"


def source_path(name: str) -> Path:
    return ROOT.joinpath(*name.split(".")).with_suffix(".py")


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _extensions(source: Path) -> list[Path]:
    """The compiled module beside `source` (one per extension suffix that exists)."""
    return [
        source.with_suffix(suffix)
        for suffix in importlib.machinery.EXTENSION_SUFFIXES
        if source.with_suffix(suffix).exists()
    ]


def _manifest() -> dict[str, str]:
    try:
        data = json.loads(MANIFEST.read_text())
    except (OSError, ValueError):
        return {}
    return {str(k): str(v) for k, v in data.items()} if isinstance(data, dict) else {}


def status() -> dict[str, str]:
    """Per module: "compiled" (its extension is what its source says), "stale" (the source
    changed since the build), "pure" (no extension built) or "pure by OMNILAB_PURE"."""
    manifest = _manifest()
    out = {}
    for name in MODULES:
        source = source_path(name)
        if os.environ.get(PURE_ENV):
            out[name] = f"pure by {PURE_ENV}"
        elif not _extensions(source):
            out[name] = "pure"
        elif manifest.get(name) != _digest(source):
            out[name] = "stale"
        else:
            out[name] = "compiled"
    return out


def in_use() -> dict[str, str]:
    """Per module already imported: "compiled" or "pure", by what was actually loaded."""
    out = {}
    for name in MODULES:
        module: ModuleType | None = sys.modules.get(name)
        if module is not None:
            origin = str(getattr(module, "__file__", "") or "")
            out[name] = "pure" if origin.endswith(".py") else "compiled"
    return out


class KernelGuard(importlib.abc.MetaPathFinder):
    """Imports the pure source of a module in `MODULES` unless its extension is current."""

    def __init__(self) -> None:
        self._warned = False
        self._status: dict[str, str] | None = None

    def find_spec(
        self,
        fullname: str,
        path: Sequence[str] | None,
        target: ModuleType | None = None,
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MODULES:
            return None
        if self._status is None:
            self._status = status()
        # All or none: the kernels are compiled against each other (a compiled module reaches
        # into another's native classes directly), so one that runs pure beside a compiled one
        # that uses it crashes the interpreter. One stale or missing extension: every kernel pure.
        if all(v == "compiled" for v in self._status.values()):
            return None  # the normal path finder: extensions come before sources
        source = source_path(fullname)
        stale = [name for name, v in self._status.items() if v == "stale"]
        if stale and not self._warned:
            self._warned = True  # once: the first kernel imported says it for all
            warnings.warn(
                f"{', '.join(stale)}: compiled from another version of the source; every kernel "
                "runs its pure source, as they are compiled together (`make kernels` builds "
                "them again)",
                RuntimeWarning,
                stacklevel=2,
            )
        loader = importlib.machinery.SourceFileLoader(fullname, str(source))
        return importlib.util.spec_from_file_location(fullname, source, loader=loader)


def install() -> None:
    """Put the guard first on the meta path, once per interpreter."""
    if not any(isinstance(f, KernelGuard) for f in sys.meta_path):
        sys.meta_path.insert(0, KernelGuard())


def missing_tool() -> str | None:
    """What this machine lacks to build the kernels (None: it can build them)."""
    if shutil.which(os.environ.get("CC") or "cc") is None and shutil.which("gcc") is None:
        return "no C compiler here"
    if importlib.util.find_spec("mypyc") is None:
        return "mypyc is not installed (it comes with mypy)"
    return None


def build(modules: Sequence[str] = MODULES) -> int:
    """Compile `modules` in place with mypyc and write the manifest; 0 also when there is
    nothing to compile with (the pure modules run), 1 when the compiler failed."""
    missing = missing_tool()
    if missing is not None:
        print(f"omnilab kernels: {missing}; the pure Python modules run")
        return 0
    sources = [str(source_path(name).relative_to(ROOT)) for name in modules]
    # mypy's incremental cache, shared with `make typecheck`, once made mypyc fail on a record
    # whose __init__ had changed (an internal error); a build is rare: no cache, every time.
    sources.append("--cache-dir=/dev/null")
    digests = {name: _digest(source_path(name)) for name in modules}
    script = (
        "import sys\n"
        "from setuptools import setup\n"
        "from mypyc.build import mypycify\n"
        "setup(name='omnilab-kernels', ext_modules=mypycify(sys.argv[1:], separate=True,"
        " opt_level='3'), script_args=['build_ext', '--inplace', '--parallel', '2', '--build-temp',"
        " 'build/kernels', '--build-lib', 'build/kernels'])\n"
    )
    MANIFEST.unlink(missing_ok=True)  # no half-built set is ever taken for current
    done = subprocess.run(
        [sys.executable, "-c", script, *sources],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()[-5:]
        print("omnilab kernels: mypyc failed; the pure Python modules run\n  " + "\n  ".join(tail))
        return 1
    MANIFEST.write_text(json.dumps(digests, indent=2) + "\n")
    print(f"omnilab kernels: compiled {', '.join(modules)}")
    return 0


def clean() -> None:
    """Remove the compiled modules and the manifest (the pure sources run)."""
    MANIFEST.unlink(missing_ok=True)
    for name in MODULES:
        source = source_path(name)
        for ext in _extensions(source):
            ext.unlink()
        for suffix in importlib.machinery.EXTENSION_SUFFIXES:
            source.with_name(source.stem + "__mypyc" + suffix).unlink(missing_ok=True)


def main(argv: Sequence[str]) -> int:
    """`build`, `clean` or `status` (the Makefile calls this through `python -c`: `-m` would
    run this module a second time, beside the copy `omnilab` imported)."""
    command = list(argv[:1]) or ["status"]
    if command == ["build"]:
        return build()
    if command == ["clean"]:
        clean()
        return 0
    print(json.dumps(status(), indent=2))
    return 0
