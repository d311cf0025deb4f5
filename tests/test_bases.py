"""The three shared-memory bases (paper section 4): one writer each, readers cannot write."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ipc1_control.bases import (
    Mode,
    PeriodDisplacement,
    PlanningBase,
    PlanProgress,
    SensorBase,
    SonarReading,
    SystemBase,
    WheelState,
    frozen_array,
)
from omnilab.geometry import Pose2D, Twist


def test_each_base_has_exactly_one_writer() -> None:
    for base in (SystemBase(["w1", "w2", "w3"]), PlanningBase(), SensorBase(8)):
        base.claim_writer("owner")
        with pytest.raises(RuntimeError) as info:
            base.claim_writer("intruder")
        assert "'owner'" in str(info.value) and "'intruder'" in str(info.value)
        assert base.writer_owner == "owner"


def test_system_base_is_written_through_its_writer_and_read_only_otherwise() -> None:
    base = SystemBase(["w1", "w2", "w3"])
    w = base.claim_writer("control")
    w.set_pose(Pose2D(1.0, 2.0, 0.3))
    w.set_displacement(PeriodDisplacement(7, 0.001, 0.0, 0.0))
    w.set_velocity(Twist(0.1, 0.0, 0.0))
    w.set_mode(Mode.ESTOP, "overload on wheel w2")
    state = WheelState(1.0, *(frozen_array([1.0, 2.0, 3.0]) for _ in range(6)))
    w.set_wheels(state)
    assert base.pose == Pose2D(1.0, 2.0, 0.3)
    assert base.displacement.period == 7
    assert base.mode is Mode.ESTOP and "w2" in base.mode_reason
    assert base.wheels is state
    with pytest.raises(AttributeError):
        base.pose = Pose2D(0.0, 0.0, 0.0)  # type: ignore[misc]
    with pytest.raises(ValueError):
        base.wheels.duty[0] = 0.5  # read-only array
    with pytest.raises(dataclasses.FrozenInstanceError):
        base.wheels.t_s = 2.0  # type: ignore[misc]


def test_planning_base_new_plan_gets_a_new_id() -> None:
    base = PlanningBase()
    w = base.claim_writer("mission")
    plan = object()
    first = w.set_plan(plan)
    w.set_progress(PlanProgress(periods_done=5, periods_total=20, task_index=0))
    assert base.progress.fraction == 0.25
    second = w.set_plan(plan)  # a replan with an equal object is still a new plan
    assert second == first + 1 == base.plan_id
    assert base.progress == PlanProgress()
    w.set_jog(Twist(0.2, 0.0, 0.0))
    assert base.jog == Twist(0.2, 0.0, 0.0)


def test_sensor_base_keeps_latest_valid_readings_with_age() -> None:
    base = SensorBase(8)
    w = base.claim_writer("sensor-receive")
    w.store(2, SonarReading(range_m=1.5, valid=True, t_s=10.0, scan_id=4))
    w.store(3, SonarReading(range_m=0.8, valid=True, t_s=9.0, scan_id=3))
    w.store(42, SonarReading(range_m=1.0, valid=True, t_s=10.0))  # no such transducer: dropped
    assert base.dropped == 1
    fresh = base.fresh_ranges_m(now_s=10.2, max_age_s=0.5)
    assert fresh[2] == 1.5
    assert math.isnan(fresh[3])  # 1.2 s old
    assert np.isnan(fresh[[0, 1, 4, 5, 6, 7]]).all()
    w.invalidate(2)
    assert not base.reading(2).valid
