"""sim/chipmunk.py: chipmunk's C calls read, write and step exactly as pymunk's public API does."""

from __future__ import annotations

import math

import pymunk
import pytest

from omnilab.robot import load_robot
from sim import chipmunk
from sim.plant import Plant
from sim.worldfile import Box, Event, World


def _space() -> tuple[pymunk.Space, pymunk.Body]:
    space = pymunk.Space()
    body = pymunk.Body(60.0, 1.2)
    body.position = (0.3, -0.2)
    space.add(body, pymunk.Circle(body, 0.25))
    space.add(pymunk.Segment(space.static_body, (2.0, -3.0), (2.0, 3.0), 0.0))
    return space, body


def test_the_pinned_pymunk_gets_the_direct_calls() -> None:
    # pyproject pins pymunk below 8: on it the fast path must be the one in use, so that a pymunk
    # that moved its internals shows here rather than as a silently slower world.
    space, body = _space()
    assert chipmunk.body_calls(body, space).direct
    assert chipmunk.RayCaster(space, pymunk.ShapeFilter()).direct


def test_direct_reads_and_writes_are_the_properties() -> None:
    space, body = _space()
    body.angle = 0.7345
    body.velocity = (0.1234567, -2.5e-3)
    body.angular_velocity = -1.0 / 3.0
    calls = chipmunk.body_calls(body, space)
    assert calls.angle(calls.body) == body.angle == 0.7345
    v = calls.velocity(calls.body)
    assert (v.x, v.y) == tuple(body.velocity) == (0.1234567, -2.5e-3)
    assert calls.angular_velocity(calls.body) == body.angular_velocity == -1.0 / 3.0
    calls.set_force(calls.body, (1.5, -0.25))
    calls.set_torque(calls.body, 0.125)
    assert tuple(body.force) == (1.5, -0.25) and body.torque == 0.125


def test_settled_sees_what_space_step_still_has_to_do() -> None:
    space, _body = _space()
    assert not chipmunk.settled(space)  # bodies added: Space.step checks their mass first
    space.step(1e-3)
    assert chipmunk.settled(space)
    box = pymunk.Poly.create_box(space.static_body, (0.2, 0.2))
    space.add(box)
    assert chipmunk.settled(space)  # a static shape leaves the step nothing to do
    space.remove(box)
    assert not chipmunk.settled(space)  # the removed shape is kept alive until a step
    space.step(1e-3)
    assert chipmunk.settled(space)
    space.add_post_step_callback(lambda _space: None, "key")
    assert not chipmunk.settled(space)


def _drive(plant: Plant, ticks: int) -> tuple[list[tuple[float, ...]], int]:
    """Full duty one way then a turn: the tyres slip, the body meets the pen's sides. The
    state of every tick, and how many ticks had the body in contact."""
    out, contacts = [], 0
    for k in range(ticks):
        plant.set_duties((0.9, -0.9, 0.0) if k < ticks // 2 else (0.6, 0.6, -0.3))
        plant.step(1e-3)
        truth = plant.truth()
        pose = (truth.x, truth.y, truth.heading, truth.vx, truth.vy, truth.omega)
        out.append((*pose, *plant.drive.speed_rad_s, *plant.traction_n))
        arbiters: list[pymunk.Arbiter] = []
        plant.body.each_arbiter(arbiters.append)
        contacts += bool(arbiters)
    return out, contacts


def test_a_plant_on_direct_calls_moves_bit_for_bit_as_on_the_properties() -> None:
    # A pen of four boxes 0.35 m beyond the robot's rim on each side (contacts), and a box that
    # appears under way and goes again (events: the periods after them leave Space.step's
    # bookkeeping something to do, a body to check, a removed shape to release).
    pen = tuple(
        Box(id=f"pen{i}", center_m=c, size_m=s)
        for i, (c, s) in enumerate(
            [
                ((0.0, 0.7), (1.5, 0.1)),
                ((0.0, -0.7), (1.5, 0.1)),
                ((0.7, 0.0), (0.1, 1.5)),
                ((-0.7, 0.0), (0.1, 1.5)),
            ]
        )
    )
    late = Box(id="late", center_m=(0.45, 0.45), size_m=(0.1, 0.1))
    world = World(
        name="chipmunk",
        box=pen,
        event=(Event(at=0.2, action="add", box=late), Event(at=0.5, action="remove", id="late")),
    )
    robot = load_robot()
    direct, public = Plant(robot, world), Plant(robot, world)
    assert direct._calls.direct
    public._calls = chipmunk.public_calls(public.body, public.space)
    (a, contacts), (b, _) = _drive(direct, 1500), _drive(public, 1500)
    assert a == b
    assert len(direct.events_applied) == 2 and contacts > 100  # the events and the walls met
    assert "late" not in direct.obstacles


def test_the_ray_caster_hits_what_segment_query_first_hits() -> None:
    space, _body = _space()
    space.add(pymunk.Circle(space.static_body, 0.3, (-1.0, 1.0)))
    space.step(1e-3)
    shape_filter = pymunk.ShapeFilter()
    rays = chipmunk.RayCaster(space, shape_filter)
    seen = set()
    for k in range(72):  # rays all round from a point away from the body
        a = 2 * math.pi * k / 72
        start, end = (1.0, 0.5), (1.0 + 4 * math.cos(a), 0.5 + 4 * math.sin(a))
        hit = space.segment_query_first(start, end, 0.0, shape_filter)
        got = rays.first(start, end)
        if hit is None:
            assert got is None
        else:
            assert got == (hit.alpha, hit.normal.x, hit.normal.y)
        seen.add(got is None)
    assert seen == {True, False}  # both outcomes met


@pytest.mark.parametrize("missing", ["_body", "_space"])
def test_without_the_handles_the_public_calls_serve(
    missing: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    space, body = _space()
    target = body if missing == "_body" else space
    monkeypatch.delattr(type(target), missing, raising=False)
    monkeypatch.setattr(target, missing, None)
    calls = chipmunk.body_calls(body, space)
    assert not calls.direct and calls.body is body and calls.space is space
