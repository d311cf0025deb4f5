"""The chipmunk calls the plant and the sonar make every substep, past pymunk's Python wrappers.

Each pymunk property and `Space.step` wraps one C call in Python: a `Vec2d` built for every
velocity read, an assert per force written, a try/finally, four container sweeps and a callback
loop per step. The plant reads three and writes two of them and steps once per substep, 2000
substeps a simulated second, and the sonar casts 600 rays a simulated second (9 a ping): on this
machine, in a slow phase, a substep's six calls took 8.4 us through the properties and 3.4 us as
the C calls themselves, a ray 8.1 and 2.6 us (bench/sim.py, `chipmunk_calls`): about 12 us of the
virtual run's 160 a simulated millisecond.

The C library under pymunk (its cffi `lib`, and each object's `_body` / `_space` handle) is
pymunk's private API: this module is the one place that reaches it. It checks at import that
the calls are there, and for each body that its handle reads what the public properties read,
and otherwise hands out the public properties themselves, so a pymunk that changes them is
slower, never wrong. The tests hold both sets of calls to the same bits (tests/test_chipmunk.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pymunk


@dataclass(frozen=True, slots=True)
class BodyCalls:
    """The per-substep calls on one body in one space, each taking its handle first.

    `velocity(body)` returns an object with `.x` and `.y` [m/s]; `step(space, dt_s)` is
    `Space.step` for a space with nothing pending (see `settled`)."""

    body: Any  # the handle each body call takes: chipmunk's cpBody* or the pymunk Body
    space: Any  # the handle `step` takes: chipmunk's cpSpace* or the pymunk Space
    angle: Callable[[Any], float]  # [rad]
    velocity: Callable[[Any], Any]  # [m/s], world frame
    angular_velocity: Callable[[Any], float]  # [rad/s]
    set_force: Callable[[Any, tuple[float, float]], None]  # [N], world frame, at the centre
    set_torque: Callable[[Any, float], None]  # [N m]
    step: Callable[[Any, float], None]
    direct: bool  # the C calls (True) or pymunk's public properties (False)


def public_calls(body: pymunk.Body, space: pymunk.Space) -> BodyCalls:
    """pymunk's own properties and `Space.step` as `BodyCalls`: the fallback, and the reference
    the direct calls are held to."""
    props = pymunk.Body.__dict__
    return BodyCalls(
        body=body,
        space=space,
        angle=props["angle"].fget,
        velocity=props["velocity"].fget,
        angular_velocity=props["angular_velocity"].fget,
        set_force=props["force"].fset,
        set_torque=props["torque"].fset,
        step=pymunk.Space.step,
        direct=False,
    )


def _library() -> Any:
    """pymunk's cffi library if it has every call used here, else None."""
    try:
        from pymunk._chipmunk_cffi import lib
    except ImportError:
        return None
    names = (
        "cpBodyGetAngle",
        "cpBodyGetVelocity",
        "cpBodyGetAngularVelocity",
        "cpBodySetForce",
        "cpBodySetTorque",
        "cpSpaceStep",
        "cpSpaceSegmentQueryFirst",
    )
    return lib if all(hasattr(lib, name) for name in names) else None


def _direct(lib: Any, body: pymunk.Body, space: pymunk.Space) -> BodyCalls | None:
    handles = (getattr(body, "_body", None), getattr(space, "_space", None))
    if handles[0] is None or handles[1] is None:
        return None
    calls = BodyCalls(
        body=handles[0],
        space=handles[1],
        angle=lib.cpBodyGetAngle,
        velocity=lib.cpBodyGetVelocity,
        angular_velocity=lib.cpBodyGetAngularVelocity,
        set_force=lib.cpBodySetForce,
        set_torque=lib.cpBodySetTorque,
        step=lib.cpSpaceStep,
        direct=True,
    )
    # The handles are this body's: the C reads equal the properties'.
    v = calls.velocity(calls.body)
    same = (
        calls.angle(calls.body) == body.angle
        and (v.x, v.y) == tuple(body.velocity)
        and calls.angular_velocity(calls.body) == body.angular_velocity
    )
    return calls if same else None


_LIB = _library()


def body_calls(body: pymunk.Body, space: pymunk.Space) -> BodyCalls:
    """The C calls on `body` in `space` where this pymunk has them, its properties otherwise."""
    direct = None if _LIB is None else _direct(_LIB, body, space)
    return direct if direct is not None else public_calls(body, space)


def settled(space: pymunk.Space) -> bool:
    """Whether `Space.step` would be the C step alone: nothing added, removed or scheduled
    since the last step (a body added waits for its mass check, a removed shape is kept alive
    until a step, callbacks run after it). The plant's substeps change none of these, so one
    look before them holds for all of them."""
    return not (
        space.threaded
        or space._bodies_to_check
        or space._add_later
        or space._remove_later
        or space._removed_shapes
        or space._post_step_callbacks
    )


class RayCaster:
    """`Space.segment_query_first` for the sonar's rays: (alpha, normal x, normal y) of the
    first shape the segment meets, or None, without the `SegmentQueryInfo`, the two `Vec2d`
    and the shape lookup the public call builds for each ray."""

    def __init__(self, space: pymunk.Space, shape_filter: pymunk.ShapeFilter) -> None:
        self.space = space
        self.filter = shape_filter
        handle = getattr(space, "_space", None)
        self.direct = _LIB is not None and handle is not None
        if self.direct:
            from pymunk._chipmunk_cffi import ffi

            self._query = _LIB.cpSpaceSegmentQueryFirst
            self._handle = handle
            self._info = ffi.new("cpSegmentQueryInfo *")  # one, reused: written by each query
            self._null = ffi.NULL

    def first(
        self, start: tuple[float, float], end: tuple[float, float]
    ) -> tuple[float, float, float] | None:
        """The nearest hit of a zero-radius ray from `start` to `end` [m]."""
        if not self.direct:
            hit = self.space.segment_query_first(start, end, 0.0, self.filter)
            if hit is None or hit.shape is None:
                return None
            return hit.alpha, hit.normal.x, hit.normal.y
        info = self._info
        if self._query(self._handle, start, end, 0.0, self.filter, info) == self._null:
            return None
        return info.alpha, info.normal.x, info.normal.y
