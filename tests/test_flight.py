"""IPC-1's flight recorder (ipc1_control/flight.py): the ring, the frozen record, the reply."""

from __future__ import annotations

import json
from typing import Any

import pytest

from ipc1_control.flight import NO_FLIGHT, FlightRecorder, flight_reply


def tick(k: int) -> tuple[Any, ...]:
    """`note`'s arguments for tick k of a made-up run: every figure a different function of k,
    so that a column holding another's values, or a row out of place, shows; no drive state
    yet at tick 0."""
    world_t_s = None if k == 0 else 0.001 * k - 0.002
    return (
        0.001 * k,
        world_t_s,
        2,
        0.001 if k % 3 else 0.0,
        (0.01 * k, -0.01 * k),  # duties
        (1.0 * k, 2.0 * k),  # targets
        (1.0 * k - 0.5, 2.0 * k - 0.5),  # positions
        (3.0 * k, 4.0 * k),  # velocities
        (0.1 * k, 0.2 * k),  # currents
    )


def test_the_record_holds_the_last_ticks_oldest_first_one_column_per_figure() -> None:
    rec = FlightRecorder(("w1", "w2"), capacity_ticks=5)
    for k in range(12):
        rec.note(*tick(k))
    record = rec.freeze(0.011, "load", "E-STOP overload on wheel w1")
    cols = record.columns
    kept = range(7, 12)  # the ring keeps the last 5 of ticks 0 ... 11
    assert cols["t_s"] == [0.001 * k for k in kept]
    assert cols["world_t_s"] == [0.001 * k - 0.002 for k in kept]
    assert cols["lag_ticks"] == [2] * 5
    assert cols["controller_dt_s"] == [0.001 if k % 3 else 0.0 for k in kept]
    assert cols["duty_w2"] == [-0.01 * k for k in kept]
    assert cols["target_rad_w1"] == [1.0 * k for k in kept]
    assert cols["position_rad_w2"] == [2.0 * k - 0.5 for k in kept]
    assert cols["velocity_rad_s_w1"] == [3.0 * k for k in kept]
    assert cols["current_a_w2"] == [0.2 * k for k in kept]
    per_wheel = {"duty", "target_rad", "position_rad", "velocity_rad_s", "current_a"}
    assert set(cols) == {"t_s", "world_t_s", "lag_ticks", "controller_dt_s"} | {
        f"{q}_{w}" for q in per_wheel for w in ("w1", "w2")
    }
    head = record.header()
    assert head == {
        "t": 0.011,
        "reason": "load",
        "message": "E-STOP overload on wheel w1",
        "wheels": ["w1", "w2"],
        "ticks": 5,
    }


def test_a_frozen_record_stays_as_it_was_while_the_ring_goes_on() -> None:
    rec = FlightRecorder(("w1", "w2"), capacity_ticks=3)
    for k in range(3):
        rec.note(*tick(k))
    record = rec.freeze(0.002, "operator", "operator emergency stop")
    for k in range(3, 10):
        rec.note(*tick(k))
    assert record.columns["t_s"] == [0.001 * k for k in range(3)]
    assert record.columns["world_t_s"] == [None, -0.001, 0.0]  # None: no drive state yet
    assert rec.freeze(0.009, "operator", "").columns["t_s"] == [0.001 * k for k in range(7, 10)]


def test_the_reply_is_the_record_as_json_or_a_refusal_naming_why() -> None:
    rec = FlightRecorder(("w1", "w2"), capacity_ticks=4)
    for k in range(6):
        rec.note(*tick(k))
    record = rec.freeze(0.005, "stall", "E-STOP stall")
    reply = json.loads(flight_reply(record))  # built a column at a time: still one JSON object
    assert reply == {
        "ok": True,
        "cmd": "blackbox",
        "record": json.loads(json.dumps(record.to_dict())),
    }
    refusal = json.loads(flight_reply(None))
    assert refusal["ok"] is False and NO_FLIGHT in refusal["reason"]


def test_a_ring_without_room_is_a_configuration_error() -> None:
    with pytest.raises(ValueError, match="capacity_ticks"):
        FlightRecorder(("w1",), capacity_ticks=0)
