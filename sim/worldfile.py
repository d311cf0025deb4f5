"""World files: the room, its obstacles, the robot's start pose and timed events, in TOML.

Loaded through omnilab.schema into frozen dataclasses, so every error names the file, the dotted
key and the problem, and a world is either complete or not loaded at all. Experiments are
repeatable because everything that changes during a run (an obstacle appearing in front of the
robot and going away again) is written down here as a timed event. Also the floor's parameters
(tyre stiffness, drag) and the sonar's simulation settings (rays, crosstalk, seed) live here: they
describe the world, not the robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import ClassVar, Literal

from omnilab.schema import FieldProblem, load, read_toml, spec

DEFAULT_WORLD = "empty"

ShapeKind = Literal["wall", "box", "circle"]


@dataclass(frozen=True, kw_only=True)
class Wall:
    """A straight wall from a to b (a capsule of the given thickness in pymunk)."""

    id: str
    a_m: tuple[float, float] = spec(unit="m")
    b_m: tuple[float, float] = spec(unit="m")
    thickness_m: float = spec(0.1, min=0.001, max=5.0, unit="m")

    kind: ClassVar[ShapeKind] = "wall"

    def check(self) -> None:
        if math.dist(self.a_m, self.b_m) < 1e-6:
            raise FieldProblem("b_m", "a wall needs two distinct end points")


@dataclass(frozen=True, kw_only=True)
class Box:
    """A rectangular obstacle (furniture) centred at `center_m`, turned by `angle_deg`."""

    id: str
    center_m: tuple[float, float] = spec(unit="m")
    size_m: tuple[float, float] = spec(unit="m")  # width along its x, depth along its y
    angle_deg: float = spec(0.0, min=-360.0, max=360.0, unit="deg")

    kind: ClassVar[ShapeKind] = "box"

    def check(self) -> None:
        if min(self.size_m) <= 0.0:
            raise FieldProblem("size_m", f"both sides must be positive, got {list(self.size_m)}")


@dataclass(frozen=True, kw_only=True)
class Circle:
    """A round obstacle (a bin, a pillar, a person's legs)."""

    id: str
    center_m: tuple[float, float] = spec(unit="m")
    radius_m: float = spec(min=0.001, max=50.0, unit="m")

    kind: ClassVar[ShapeKind] = "circle"


Shape = Wall | Box | Circle


@dataclass(frozen=True, kw_only=True)
class Start:
    """Where the robot is at t = 0, world frame."""

    x_m: float = spec(0.0, unit="m")
    y_m: float = spec(0.0, unit="m")
    heading_deg: float = spec(0.0, min=-360.0, max=360.0, unit="deg")


@dataclass(frozen=True, kw_only=True)
class Event:
    """At world time `at` [s]: add a shape, remove one, or move one to `to_m`."""

    at: float = spec(min=0.0, max=1e6, unit="s")
    action: Literal["add", "remove", "move"]
    id: str | None = spec(None)  # remove, move
    wall: Wall | None = spec(None)  # add: exactly one of wall, box, circle
    box: Box | None = spec(None)
    circle: Circle | None = spec(None)
    to_m: tuple[float, float] | None = spec(None, unit="m")  # move
    angle_deg: float | None = spec(None, min=-360.0, max=360.0, unit="deg")  # move (boxes)

    @property
    def shape(self) -> Shape | None:
        return self.wall or self.box or self.circle

    @property
    def target(self) -> str:
        """The id this event acts on."""
        shape = self.shape
        return shape.id if shape is not None else (self.id or "")

    def check(self) -> None:
        shapes = [k for k in ("wall", "box", "circle") if getattr(self, k) is not None]
        if self.action == "add":
            if len(shapes) != 1:
                raise FieldProblem("action", "'add' needs exactly one of wall, box, circle")
            if self.id is not None or self.to_m is not None:
                raise FieldProblem(
                    "id" if self.id is not None else "to_m",
                    "not used by 'add' (the id goes inside the shape table)",
                )
        else:
            if shapes:
                raise FieldProblem(shapes[0], f"'{self.action}' takes an id, not a shape")
            if not self.id:
                raise FieldProblem("id", f"'{self.action}' needs the id of an obstacle")
            if self.action == "move" and self.to_m is None:
                raise FieldProblem("to_m", "'move' needs to_m = [x, y]")
            if self.action == "remove" and (self.to_m is not None or self.angle_deg is not None):
                raise FieldProblem(
                    "to_m" if self.to_m is not None else "angle_deg", "not used by 'remove'"
                )


@dataclass(frozen=True, kw_only=True)
class Physics:
    """The floor and the simulation's numerics. Sources and derivations: docs/SIM.md."""

    gravity_m_s2: float = spec(9.81, min=0.1, max=100.0, unit="m/s^2")  # for mu m g / n only
    # Tyre model: traction force per metre per second of slip, before friction saturation.
    tyre_stiffness_n_s_m: float = spec(10000.0, min=1.0, max=1e6, unit="N s/m")
    drag_n_s_m: float = spec(2.0, min=0.0, max=1e4, unit="N s/m")  # rolling resistance, linear
    drag_n_m_s: float = spec(0.2, min=0.0, max=1e4, unit="N m s/rad")  # rolling resistance, yaw
    substeps: int = spec(2, min=1, max=100)  # pymunk steps per physics period
    wall_friction: float = spec(0.3, min=0.0, max=3.0)  # chassis rubbing along a wall
    collision_slop_m: float = spec(0.0005, min=0.0, max=0.05, unit="m")  # allowed overlap


@dataclass(frozen=True, kw_only=True)
class SonarSim:
    """How the world computes echoes (the transducers themselves are in the robot)."""

    rays: int = spec(9, min=1, max=181)  # rays across the beam cone
    crosstalk: bool = False  # a neighbour's echo heard within its listen window
    seed: int = spec(1, min=0, max=2**63 - 1)  # range noise, reproducible


@dataclass(frozen=True, kw_only=True)
class World:
    """One world file."""

    name: str
    description: str = ""
    start: Start = spec(default_factory=Start)
    wall: tuple[Wall, ...] = spec(default_factory=tuple)
    box: tuple[Box, ...] = spec(default_factory=tuple)
    circle: tuple[Circle, ...] = spec(default_factory=tuple)
    event: tuple[Event, ...] = spec(default_factory=tuple)
    physics: Physics = spec(default_factory=Physics)
    sonar: SonarSim = spec(default_factory=SonarSim)

    @property
    def shapes(self) -> tuple[Shape, ...]:
        return (*self.wall, *self.box, *self.circle)

    def events_in_order(self) -> tuple[Event, ...]:
        """Events by time; equal times keep file order."""
        return tuple(sorted(self.event, key=lambda e: e.at))

    def check(self) -> None:
        where: dict[str, str] = {}
        counters: dict[str, int] = {}
        for shape in self.shapes:
            i = counters.get(shape.kind, 0)
            counters[shape.kind] = i + 1
            key = f"{shape.kind}[{i}].id"
            if not shape.id:
                raise FieldProblem(key, "an obstacle needs a non-empty id")
            if shape.id in where:
                raise FieldProblem(key, f"duplicate id '{shape.id}' (also {where[shape.id]})")
            where[shape.id] = key
        # Replay the events in time order, so an event can only touch what exists at its time.
        present = set(where)
        order = sorted(range(len(self.event)), key=lambda i: self.event[i].at)
        for i in order:
            ev = self.event[i]
            if ev.action == "add":
                added = ev.shape
                assert added is not None  # Event.check
                key = f"event[{i}].{added.kind}.id"
                if not added.id:
                    raise FieldProblem(key, "an obstacle needs a non-empty id")
                if added.id in present:
                    raise FieldProblem(key, f"'{added.id}' already exists at t = {ev.at} s")
                present.add(added.id)
            else:
                if ev.target not in present:
                    raise FieldProblem(
                        f"event[{i}].id", f"no obstacle '{ev.target}' exists at t = {ev.at} s"
                    )
                if ev.action == "remove":
                    present.discard(ev.target)


def world_path(name_or_path: str | Path | None) -> Path:
    """A world file by path, or by name: shipped (`empty`, the default), else ./examples/worlds."""
    if name_or_path is None:
        name_or_path = DEFAULT_WORLD
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists() or "/" in str(name_or_path):
        return path
    shipped = Path(str(resources.files("omnilab") / "worlds" / f"{name_or_path}.toml"))
    example = Path("examples") / "worlds" / f"{name_or_path}.toml"
    return example if not shipped.exists() and example.exists() else shipped


def list_worlds(examples: Path | None = None) -> list[tuple[str, Path]]:
    """Shipped worlds, then those in `examples` (default: ./examples/worlds if it exists)."""
    shipped = Path(str(resources.files("omnilab") / "worlds"))
    found = [(p.stem, p) for p in sorted(shipped.glob("*.toml"))]
    folder = examples if examples is not None else Path("examples") / "worlds"
    if folder.is_dir():
        found += [(p.stem, p) for p in sorted(folder.glob("*.toml"))]
    return found


def load_world(name_or_path: str | Path | None = None) -> World:
    """Load and validate a world file; raise one ConfigError naming the file and key."""
    path = world_path(name_or_path)
    return load(World, read_toml(path), source=path)
