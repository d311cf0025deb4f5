"""The firing schedule: acoustics respected, disabled sensors skipped, period changes applied.

Expected figures come from the acoustics: listening window = 2 r_max / c = 2 * 5 / 343 =
29.155 ms; on a 1 ms tick a window closes at the first tick at or after its end, i.e. after
30 ms. A cycle of G groups therefore lasts 30 G ms and each sensor updates at 1 / (0.030 G) Hz.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from ipc2_sonar.schedule import (
    Firing,
    FiringSchedule,
    check_groups,
    opposite_groups,
    ring_neighbours,
)
from omnilab.robot import Robot

TICK_S = 0.001
WINDOW_S = 2 * 5.0 / 343.0  # 29.155 ms
WINDOW_ON_TICKS_S = math.ceil(WINDOW_S / TICK_S) * TICK_S  # 30 ms


def run(sched: FiringSchedule, duration_s: float, start_s: float = 0.0) -> list[Firing]:
    """Drive the schedule on a 1 ms tick; return every firing in order."""
    fired = []
    for k in range(round(duration_s / TICK_S)):
        step = sched.step(start_s + k * TICK_S)
        if step.fired is not None:
            fired.append(step.fired)
    return fired


def ring_pairs_by_index(n: int) -> set[tuple[int, int]]:
    """On the default ring (45 deg * i), the neighbours of i are i - 1 and i + 1 (mod n)."""
    return {(min(i, (i + 1) % n), max(i, (i + 1) % n)) for i in range(n)}


def test_default_robot_listen_window_and_neighbours(robot: Robot) -> None:
    assert robot.sonar.listen_window_s == pytest.approx(WINDOW_S)
    angles = [t.angle_deg for t in robot.sonar.transducer]
    assert ring_neighbours(angles) == ring_pairs_by_index(8)


def test_no_two_neighbours_listen_in_one_window(robot: Robot) -> None:
    sched = FiringSchedule.from_sonar(robot.sonar)
    fired = run(sched, 1.0)
    neighbours = ring_pairs_by_index(8)
    assert len(fired) > 20
    for f in fired:
        for a in f.sensors:
            for b in f.sensors:
                assert (min(a, b), max(a, b)) not in neighbours or a == b, f
    # windows never overlap: each group fires only after the previous window has ended
    for prev, nxt in itertools.pairwise(fired):
        assert nxt.t_fire_s >= prev.t_fire_s + WINDOW_S - 1e-9
    # every sensor fires once per cycle: 4 groups of 2
    assert sorted(s for f in fired[:4] for s in f.sensors) == list(range(8))


def test_neighbours_in_one_group_are_refused(robot: Robot) -> None:
    neighbours = ring_pairs_by_index(8)
    assert check_groups([[0, 1]], 8, frozenset(neighbours)) is not None
    assert check_groups([[0, 4], [1, 5]], 8, frozenset(neighbours)) is None
    sched = FiringSchedule.from_sonar(robot.sonar)
    with pytest.raises(ValueError, match="neighbours"):
        sched.set_groups([[0, 4], [2, 3]])
    with pytest.raises(ValueError, match="no transducer 9"):
        sched.set_groups([[9]])


def test_default_groups_are_opposite_pairs(robot: Robot) -> None:
    angles = [t.angle_deg for t in robot.sonar.transducer]
    groups = opposite_groups(angles)
    assert sorted(tuple(sorted(g)) for g in groups) == [(0, 4), (1, 5), (2, 6), (3, 7)]
    assert groups == robot.sonar.firing_groups  # the same sweep as the shipped description


def test_full_rate_matches_the_acoustic_limit(robot: Robot) -> None:
    sched = FiringSchedule.from_sonar(robot.sonar)
    run(sched, 2.0)
    # 4 groups -> 1 / (4 * 29.155 ms) = 8.575 Hz acoustically, 1 / 120 ms = 8.333 Hz on 1 ms ticks
    assert sched.acoustic_limit_hz() == pytest.approx(np.full(8, 1 / (4 * WINDOW_S)))
    assert sched.rates_hz() == pytest.approx(np.full(8, 1 / (4 * WINDOW_ON_TICKS_S)), rel=1e-6)


def test_disabling_sensors_shortens_the_cycle(robot: Robot) -> None:
    sched = FiringSchedule.from_sonar(robot.sonar)
    run(sched, 0.5)
    # the odd sensors off: groups (1,5) and (3,7) are empty, 2 groups remain -> 60 ms cycle
    sched.set_enabled([i % 2 == 0 for i in range(8)])
    fired = run(sched, 2.0, start_s=0.5)
    assert all(s % 2 == 0 for f in fired[1:] for s in f.sensors)
    rates = sched.rates_hz(now_s=2.5)
    assert rates[[0, 2, 4, 6]] == pytest.approx(np.full(4, 1 / (2 * WINDOW_ON_TICKS_S)), rel=1e-6)
    assert np.all(rates[[1, 3, 5, 7]] < 1.0)  # stopped: at most 1 / (time since last firing)
    assert sched.cycle_s() == pytest.approx(2 * WINDOW_S)
    # one sensor of a pair off: its partner still fires alone, the cycle keeps its 2 groups
    sched.set_enabled([i in (0, 2, 6) for i in range(8)])
    fired = run(sched, 1.0, start_s=2.5)
    assert {s for f in fired[1:] for s in f.sensors} == {0, 2, 6}
    assert sched.rates_hz(now_s=3.5)[0] == pytest.approx(1 / (2 * WINDOW_ON_TICKS_S), rel=1e-6)


def test_all_disabled_fires_nothing_and_resumes(robot: Robot) -> None:
    sched = FiringSchedule.from_sonar(robot.sonar)
    sched.set_enabled([False] * 8)
    assert run(sched, 0.3) == []
    sched.set_enabled([True] * 8)
    assert len(run(sched, 0.3, start_s=0.3)) == 10  # 300 ms / 30 ms per group


def test_changing_the_period_takes_effect(robot: Robot) -> None:
    sched = FiringSchedule.from_sonar(robot.sonar)
    run(sched, 1.0)
    sched.set_period(0.25)  # a cycle starts every 250 ms: each sensor at 4 Hz
    fired = run(sched, 3.0, start_s=1.0)
    assert sched.rates_hz() == pytest.approx(np.full(8, 4.0), rel=1e-6)
    starts = [f.t_fire_s for f in fired if f.group_index == 0]
    gaps = np.diff(starts[1:])
    assert gaps == pytest.approx(np.full(gaps.size, 0.25), abs=1e-9)
    # a period shorter than acoustics allow is the acoustic limit
    sched.set_period(0.01)
    run(sched, 2.0, start_s=4.0)
    assert sched.rates_hz() == pytest.approx(np.full(8, 1 / (4 * WINDOW_ON_TICKS_S)), rel=1e-6)


def test_changing_the_groups_takes_effect(robot: Robot) -> None:
    sched = FiringSchedule.from_sonar(robot.sonar)
    run(sched, 0.5)
    sched.set_groups([[0, 4], [2, 6]])  # sensors in no group never fire
    fired = run(sched, 1.0, start_s=0.5)
    assert {s for f in fired[1:] for s in f.sensors} == {0, 2, 4, 6}
    assert sched.rates_hz(now_s=1.5)[0] == pytest.approx(1 / (2 * WINDOW_ON_TICKS_S), rel=1e-6)


def test_windows_close_on_a_coarse_tick(robot: Robot) -> None:
    """On a 5 ms tick the 29.155 ms window closes after 30 ms; no window is ever shortened."""
    sched = FiringSchedule.from_sonar(robot.sonar)
    closes = []
    for k in range(400):
        step = sched.step(k * 0.005)
        if step.closed is not None:
            closes.append(k * 0.005 - step.closed.t_fire_s)
    assert closes and min(closes) >= WINDOW_S - 1e-9
    assert max(closes) == pytest.approx(0.030)


def test_next_event_is_the_window_close_then_the_next_group(robot: Robot) -> None:
    """What a sparse scheduler sleeps until: a window closes WINDOW_S after its group fired,
    and the next group fires in the same step; with everything disabled, nothing is due."""
    sched = FiringSchedule.from_sonar(robot.sonar)
    assert sched.next_event_s() == -math.inf  # nothing fired yet: the first group is due now
    first = sched.step(0.0).fired
    assert first is not None
    assert sched.next_event_s() == pytest.approx(WINDOW_S)
    assert sched.step(0.010).fired is None  # mid-window: nothing happens
    step = sched.step(WINDOW_ON_TICKS_S)
    assert step.closed is not None and step.fired is not None
    assert sched.next_event_s() == pytest.approx(WINDOW_ON_TICKS_S + WINDOW_S)
    sched.set_enabled([False] * 8)
    sched.step(1.0)  # closes the open window and ends the cycle
    assert sched.next_event_s() == math.inf
