"""The sonar filter is IPC-2's extension point: a user's package adds one through the
`omnilab.sonar_filters` entry points and the robot file chooses it (`[sonar.filter] model`).

The package is the example, examples/filters/omnilab-median, laid out as pip would install it.
Its own behaviour is predicted here from what it is (the median of the last `window` echoes);
then IPC-2 running it in a virtual run must give exactly those readings, and the built-in
Kalman filter must not (so the choice in the robot file is what changed them).
"""

from __future__ import annotations

import importlib
import math
import shutil
import statistics
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_tasks_plugin import make_distribution

from ipc2_sonar.filter import FILTERS, FilterContext, Reading, SonarTrack, make_filters
from omnilab.errors import ConfigError
from omnilab.robot import Robot, load_robot
from omnilab_app.virtual import VirtualRun
from sim.worldfile import load_world

REPO = Path(__file__).resolve().parent.parent
MEDIAN = REPO / "examples" / "filters" / "omnilab-median"
DEFAULT_ROBOT = REPO / "omnilab" / "robots" / "default.toml"


@pytest.fixture
def median_installed(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[Path]:
    """The example package on sys.path with its dist-info, entry points from its pyproject."""
    root = tmp_path / "site"
    root.mkdir()
    project = tomllib.loads((MEDIAN / "pyproject.toml").read_text())["project"]
    shutil.copytree(MEDIAN / "src" / "omnilab_median", root / "omnilab_median")
    eps = project["entry-points"]["omnilab.sonar_filters"]
    lines = "".join(f"{k} = {v}\n" for k, v in eps.items())
    make_distribution(root, project["name"], {}, f"[omnilab.sonar_filters]\n{lines}")
    monkeypatch.syspath_prepend(str(root))
    importlib.invalidate_caches()
    yield root
    sys.modules.pop("omnilab_median", None)


def robot_file(tmp_path: Path, table: str) -> Path:
    """The default robot file with these lines at the top of its [sonar.filter] table."""
    text = DEFAULT_ROBOT.read_text()
    assert "[sonar.filter]\n" in text
    path = tmp_path / "robot.toml"
    path.write_text(text.replace("[sonar.filter]\n", f"[sonar.filter]\n{table}\n", 1))
    return path


def test_the_median_plugin_reports_the_median_of_its_window(
    median_installed: Path, tmp_path: Path
) -> None:
    robot = load_robot(robot_file(tmp_path, 'model = "median"\nparams = { window = 3 }'))
    (f,) = make_filters(robot)[:1]
    assert type(f).__name__ == "MedianFilter"
    # One spike in a window of 3 never shows; a step shows at its second echo (2 of 3).
    # Windows: [1] [1 1] [1 1 3] [1 3 1] [3 1 1] [1 1 2] [1 2 2].
    echoes = [1.0, 1.0, 3.0, 1.0, 1.0, 2.0, 2.0]
    seen = [f.update(0.1 * k, z).filtered_m for k, z in enumerate(echoes)]
    assert seen == [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0]
    # Lost echoes: still the last median up to max_misses, then no valid reading.
    misses = robot.sonar.filter.max_misses
    for k in range(misses):
        r = f.update(1.0 + k, None)
        assert r.valid and r.filtered_m == 2.0 and r.misses == k + 1
    assert not f.update(9.0, None).valid


def test_a_robot_file_choosing_the_plugin_changes_ipc2s_readings(
    median_installed: Path, tmp_path: Path, robot: Robot
) -> None:
    median_robot = load_robot(robot_file(tmp_path, 'model = "median"\nparams = { window = 5 }'))

    def readings(r: Robot) -> dict[int, list[Reading]]:
        """IPC-2's readings per sensor for 2 s of the robot standing in the lab world."""
        run = VirtualRun(r, load_world("lab"), seed=7)
        out: dict[int, list[Reading]] = {}
        for i, track in enumerate(run.sonar.filters.tracks):
            update = track.update

            def spy(t: float, raw_m: float | None, i: int = i, update=update) -> Reading:  # type: ignore[no-untyped-def]
                reading = update(t, raw_m)
                out.setdefault(i, []).append(reading)
                return reading

            track.update = spy  # type: ignore[method-assign]
        for _ in range(2000):
            run.step()
        return out

    def median_of_window(history: list[Reading]) -> list[float | None]:
        """What the plugin predicts: the median of the last 5 echoes (none missed here)."""
        raws = [r.raw_m for r in history]
        return [statistics.median([z for z in raws[max(0, k - 4) : k + 1] if z is not None])
                for k in range(len(raws))]  # fmt: skip

    with_median = readings(median_robot)
    assert len(with_median) == len(robot.sonar.transducer)
    echoed = 0
    for history in with_median.values():
        if any(r.raw_m is None for r in history):
            continue  # a sensor that sees nothing in range: no window to compare
        echoed += 1
        assert [r.filtered_m for r in history] == median_of_window(history)
    assert echoed >= 4, "the lab world should give most sensors an echo"
    # The built-in Kalman filter on the same echoes does not give the medians.
    with_kalman = readings(robot)
    assert isinstance(make_filters(robot)[0], SonarTrack)
    differs = [
        any(
            r.filtered_m is not None and not math.isclose(r.filtered_m, m, abs_tol=1e-9)
            for r, m in zip(history, median_of_window(history), strict=True)
        )
        for history in with_kalman.values()
        if all(r.raw_m is not None for r in history)
    ]
    assert differs and all(differs)


def test_bad_filter_choices_name_the_key(median_installed: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        make_filters(load_robot(robot_file(tmp_path, 'model = "medain"')))
    message = info.value.format_message()
    assert "sonar.filter.model" in message and "unknown sonar filter 'medain'" in message
    assert "kalman, kalman-filterpy, median" in message  # what is known, so the typo is obvious
    bad = robot_file(tmp_path, 'model = "median"\nparams = { window = 0 }')
    with pytest.raises(ConfigError) as info:
        make_filters(load_robot(bad))
    assert "sonar.filter.params.window" in info.value.format_message()
    assert str(bad) in info.value.format_message()
    with pytest.raises(ConfigError) as info:  # the built-in has no params of its own
        make_filters(load_robot(robot_file(tmp_path, "params = { windw = 5 }")))
    assert "sonar.filter.params.windw" in info.value.format_message()
    assert "expected none" in info.value.format_message()


def test_a_filter_registered_in_code_is_built_per_sensor(robot: Robot) -> None:
    made: list[int] = []

    def factory(settings, params, context: FilterContext):  # type: ignore[no-untyped-def]
        made.append(context.sensor)
        return SonarTrack(context.sensor, settings)

    FILTERS.register("counting", factory)
    try:
        chosen = load_robot(None, ["sonar.filter.model=counting"])
        assert len(make_filters(chosen)) == len(robot.sonar.transducer)
        assert made == list(range(len(robot.sonar.transducer)))
    finally:
        FILTERS.unregister("counting")
