"""The compiled kernels (omnilab.kernels): the same run as the pure modules, and never stale.

mypyc compiles the very sources the pure modules are; the arithmetic is the same IEEE doubles in
the same order, so the virtual run's recording must be the same message for message, bytes and
times, not merely close. The guard is tested on a module of its own in a temporary tree.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import json
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from mcap.reader import make_reader

from omnilab import kernels

REPO = Path(__file__).resolve().parent.parent


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]


@pytest.mark.timeout(120)
def test_the_compiled_kernels_record_the_same_virtual_run_as_the_pure_modules(
    tmp_path: Path,
) -> None:
    env = {k: v for k, v in os.environ.items() if k != kernels.PURE_ENV}
    probe = (
        "import json, omnilab.kernels as k, importlib\n"
        "for m in k.MODULES: importlib.import_module(m)\n"
        "print(json.dumps(k.in_use()))"
    )
    used = json.loads(
        subprocess.run(
            [sys.executable, "-c", probe],
            env=env,
            capture_output=True,
            text=True,
            check=True,
            timeout=60,
        ).stdout
    )
    if kernels.missing_tool() is None:  # `make` built them on this machine: they must be in use
        assert set(used.values()) == {"compiled"}, (used, kernels.status(), "make kernels")
    runs = {}
    for name, extra in (("pure", {kernels.PURE_ENV: "1"}), ("default", {})):
        rec = tmp_path / f"{name}.mcap"
        done = subprocess.run(
            [
                sys.executable, "-m", "omnilab_app.cli", "run", "examples/square.task",
                "--virtual", "--seed", "1", "--record", str(rec), "--run-dir",
                str(tmp_path / name),
            ],
            cwd=REPO, env={**env, **extra}, capture_output=True, text=True, timeout=100,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr[-2000:]
        runs[name] = _messages(rec)
    pure, default = runs["pure"], runs["default"]
    assert len(pure) > 10_000  # the whole mission: ~17,000 messages
    assert [m[:2] for m in pure] == [m[:2] for m in default]
    different = [topic for (topic, _, a), (_, _, b) in zip(pure, default, strict=True) if a != b]
    assert not different, f"{len(different)} messages differ, on {sorted(set(different))}"


def _tree(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A package `kpkg` with one module `kpkg.hot`, made the guard's only kernel."""
    (tmp_path / "kpkg").mkdir()
    (tmp_path / "kpkg" / "__init__.py").write_text("")
    source = tmp_path / "kpkg" / "hot.py"
    source.write_text("WHERE = 'source'\n")
    monkeypatch.setattr(kernels, "ROOT", tmp_path)
    monkeypatch.setattr(kernels, "MANIFEST", tmp_path / "kernels.json")
    monkeypatch.setattr(kernels, "MODULES", ("kpkg.hot",))
    monkeypatch.delenv(kernels.PURE_ENV, raising=False)
    return source


def _spec(source: Path) -> importlib.machinery.ModuleSpec | None:
    return kernels.KernelGuard().find_spec("kpkg.hot", [str(source.parent)])


def test_the_guard_uses_an_extension_only_while_it_matches_its_source(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    source = _tree(tmp_path, monkeypatch)
    # No extension built: the pure source, whatever the manifest says.
    spec = _spec(source)
    assert spec is not None and spec.origin == str(source)
    assert kernels.status() == {"kpkg.hot": "pure"}
    # An extension and a manifest naming this source: the guard steps aside (None), so the
    # path finder takes the extension, which it lists before sources.
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    source.with_suffix(suffix).write_bytes(b"")  # never loaded here
    kernels.MANIFEST.write_text(json.dumps({"kpkg.hot": kernels._digest(source)}))
    assert kernels.status() == {"kpkg.hot": "compiled"}
    assert _spec(source) is None
    importlib.invalidate_caches()
    found = importlib.machinery.PathFinder.find_spec("kpkg.hot", [str(source.parent)])
    assert found is not None and str(found.origin).endswith(suffix)
    # The source edited after the build: the pure source, with one warning naming the module.
    source.write_text("WHERE = 'edited'\n")
    assert kernels.status() == {"kpkg.hot": "stale"}
    guard = kernels.KernelGuard()
    with pytest.warns(RuntimeWarning, match=r"kpkg\.hot: compiled from another version"):
        spec = guard.find_spec("kpkg.hot", [str(source.parent)])
    assert spec is not None and spec.origin == str(source)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per module: the second import says nothing
        assert guard.find_spec("kpkg.hot", [str(source.parent)]) is not None
    # OMNILAB_PURE=1 asks for the reference even when the extension is current.
    kernels.MANIFEST.write_text(json.dumps({"kpkg.hot": kernels._digest(source)}))
    monkeypatch.setenv(kernels.PURE_ENV, "1")
    spec = _spec(source)
    assert spec is not None and spec.origin == str(source)
    # Modules the guard does not know are left to the path finders.
    assert kernels.KernelGuard().find_spec("kpkg.cold", [str(source.parent)]) is None


def test_one_stale_kernel_makes_every_kernel_run_its_pure_source(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Compiled modules use each other's native classes directly: a compiled module beside the
    # pure source of one it was compiled with reads that module's objects as if they were its
    # own layout and crashes the interpreter (a segfault, seen with ipc1_control.bases edited
    # under a compiled executive). So the guard runs all pure, or none.
    source = _tree(tmp_path, monkeypatch)
    other = source.with_name("other.py")
    other.write_text("WHERE = 'source'\n")
    monkeypatch.setattr(kernels, "MODULES", ("kpkg.hot", "kpkg.other"))
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    for path in (source, other):
        path.with_suffix(suffix).write_bytes(b"")  # never loaded here
    digests = {"kpkg.hot": kernels._digest(source), "kpkg.other": kernels._digest(other)}
    kernels.MANIFEST.write_text(json.dumps(digests))
    both = kernels.KernelGuard()
    assert both.find_spec("kpkg.hot", None) is None  # both current: the extensions
    assert both.find_spec("kpkg.other", None) is None
    other.write_text("WHERE = 'edited'\n")
    assert kernels.status() == {"kpkg.hot": "compiled", "kpkg.other": "stale"}
    guard = kernels.KernelGuard()
    with pytest.warns(RuntimeWarning, match=r"kpkg\.other: compiled from another version"):
        spec = guard.find_spec("kpkg.hot", None)
    assert spec is not None and spec.origin == str(source)  # current, yet pure
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # said once, by the first kernel imported
        spec = guard.find_spec("kpkg.other", None)
    assert spec is not None and spec.origin == str(other)


def test_the_makefile_rebuilds_the_kernels_when_any_of_their_sources_changes() -> None:
    makefile = (REPO / "Makefile").read_text()
    block = re.search(r"KERNEL_SOURCES := ((?:.*\\\n)*.*)\n", makefile)
    assert block is not None
    listed = block.group(1).replace("\\\n", " ").split()
    assert listed == [str(kernels.source_path(m).relative_to(REPO)) for m in kernels.MODULES]


@pytest.mark.parametrize(("module", "name"), kernels.RECORDS)
def test_a_record_with_a_written_out_init_is_still_the_dataclass_it_declares(
    module: str, name: str
) -> None:
    # The __init__ is written out for speed (omnilab.kernels' docstring); it must take exactly
    # the fields, in their order, with their defaults, as the generated one would, and the
    # record must stay frozen, equal by value and usable by dataclasses.replace.
    import dataclasses
    import importlib
    import inspect

    cls = getattr(importlib.import_module(module), name)  # compiled where the kernels are
    fields = dataclasses.fields(cls)
    # A compiled __init__ has no signature to read: read the pure source's, loaded apart.
    alias = f"_pure_{module.replace('.', '_')}"
    spec = importlib.util.spec_from_file_location(alias, kernels.source_path(module))
    assert spec is not None and spec.loader is not None
    pure = importlib.util.module_from_spec(spec)
    sys.modules[alias] = pure
    try:
        spec.loader.exec_module(pure)
    finally:
        del sys.modules[alias]
    params = list(inspect.signature(getattr(pure, name).__init__).parameters.values())[1:]
    assert [p.name for p in params] == [f.name for f in fields]
    assert [p.default for p in params] == [
        inspect.Parameter.empty if f.default is dataclasses.MISSING else f.default for f in fields
    ]
    # Any values of the declared types (the pure source's annotations, as written).
    examples = {"float": 0.5, "int": 1, "bool": True, "tuple[float, ...]": (0.5, -0.5)}
    examples["tuple[int, ...]"] = (1, -2)
    values = [examples[str(f.type)] for f in dataclasses.fields(getattr(pure, name))]
    record = cls(*values)
    assert [getattr(record, f.name) for f in fields] == values
    assert record == cls(*values) and hash(record) == hash(cls(*values))
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(record, fields[0].name, values[0])
    assert dataclasses.replace(record) == record
