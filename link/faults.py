"""Fault profiles of the serial line: the one syntax, its parser, and a seeded injector.

Syntax (shared by the command line, the TUI, runs and tests)::

    [up:|down:]term,term,...   [more direction parts separated by spaces or ';']

with terms ``ber=1e-4`` (bit error rate), ``drop=0.05`` (probability a chunk is lost),
``bytedrop=1e-3`` (probability each byte is lost), ``garbage=0.001`` (probability a burst of
random bytes is inserted before a chunk), ``garbage_len=16`` (longest burst, bytes),
``dup=0.01`` (chunk sent twice), ``reorder=0.01`` (chunk held back so later ones overtake it),
``delay=20ms``, ``jitter=5ms`` (extra delay, uniform in [-jitter, +jitter], never reordering by
itself), ``cut=3s@5s`` (the cable is unplugged for 3 s, starting 5 s after the profile is applied;
without ``@`` it starts at once), ``baud=9600`` (the line's rate for that direction) and
``seed=7``. ``up:`` is IPC-2 -> IPC-1, ``down:`` IPC-1 -> IPC-2, no prefix means both. An empty
text, ``none`` or ``clear`` is the fault-free line. A bad term raises `ConfigError` naming it.

Everything here is pure: `FaultInjector.apply` takes a chunk and the time since the profile was
applied and returns what goes on the wire and when, from a numpy Generator seeded by the profile
(or the endpoint), so a run is reproducible bit for bit.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, fields, replace

import numpy as np

from omnilab.errors import ConfigError

_DIRECTIONS = ("up", "down")
_DURATION = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(us|ms|s|min)?\s*$")
_UNIT_S = {"us": 1e-6, "ms": 1e-3, "s": 1.0, "min": 60.0, None: 1.0}


@dataclass(frozen=True)
class FaultProfile:
    """The faults of one direction of the line. All zero: a perfect line."""

    ber: float = 0.0  # bit error rate [1/bit]
    drop: float = 0.0  # chunk loss probability
    bytedrop: float = 0.0  # per-byte loss probability
    garbage: float = 0.0  # probability of a garbage burst before a chunk
    garbage_len: int = 16  # longest garbage burst [bytes]
    dup: float = 0.0  # chunk duplication probability
    reorder: float = 0.0  # probability a chunk is held back behind later ones
    delay_s: float = 0.0  # extra latency [s]
    jitter_s: float = 0.0  # latency spread, uniform +- [s]
    cut_s: float = 0.0  # length of the cut [s]
    cut_at_s: float = 0.0  # start of the cut after the profile is applied [s]
    baud: int = 0  # line rate override [bit/s]; 0: the robot description's
    seed: int | None = None

    @property
    def is_clear(self) -> bool:
        return self == _CLEAR

    @property
    def passes_through(self) -> bool:
        """Clear but for the line rate and seed: the injector hands every chunk on as it is."""
        return self.is_clear or bool(
            self.baud and self == replace(_CLEAR, baud=self.baud, seed=self.seed)
        )

    def cut_active(self, t_s: float) -> bool:
        """Whether the cable is unplugged `t_s` after the profile was applied."""
        return self.cut_s > 0 and self.cut_at_s <= t_s < self.cut_at_s + self.cut_s

    def text(self) -> str:
        """The profile in the shared syntax (without a direction); '' when clear."""
        out: list[str] = []
        d = _CLEAR
        for name in ("ber", "drop", "bytedrop", "garbage", "dup", "reorder"):
            v = getattr(self, name)
            if v != getattr(d, name):
                out.append(f"{name}={v:g}")
        if self.garbage_len != d.garbage_len:
            out.append(f"garbage_len={self.garbage_len}")
        if self.delay_s:
            out.append(f"delay={_fmt_s(self.delay_s)}")
        if self.jitter_s:
            out.append(f"jitter={_fmt_s(self.jitter_s)}")
        if self.cut_s:
            at = f"@{_fmt_s(self.cut_at_s)}" if self.cut_at_s else ""
            out.append(f"cut={_fmt_s(self.cut_s)}{at}")
        if self.baud:
            out.append(f"baud={self.baud}")
        if self.seed is not None:
            out.append(f"seed={self.seed}")
        return ",".join(out)


_CLEAR = FaultProfile()  # a perfect line, to compare profiles with


@dataclass(frozen=True)
class LinkFaults:
    """The profiles of both directions: `up` (IPC-2 -> IPC-1) and `down` (IPC-1 -> IPC-2)."""

    up: FaultProfile = FaultProfile()
    down: FaultProfile = FaultProfile()

    def for_direction(self, direction: str) -> FaultProfile:
        return self.up if direction == "up" else self.down

    def text(self) -> str:
        parts = [f"{d}:{p.text()}" for d in _DIRECTIONS if (p := getattr(self, d)).text()]
        return " ".join(parts) if parts else "none"

    def to_json(self) -> dict[str, str]:
        """The payload on `link/faults`: each direction's profile in the shared syntax."""
        return {"up": self.up.text(), "down": self.down.text()}

    @classmethod
    def from_json(cls, data: object) -> LinkFaults:
        if not isinstance(data, dict) or set(data) - {"up", "down"}:
            raise ConfigError('expected {"up": PROFILE, "down": PROFILE}', source="link/faults")
        up, down = data.get("up", ""), data.get("down", "")
        if not isinstance(up, str) or not isinstance(down, str):
            raise ConfigError("profiles must be strings", source="link/faults")
        return cls(
            up=parse_profile(up, source="link/faults up"),
            down=parse_profile(down, source="link/faults down"),
        )


def _fmt_s(v: float) -> str:
    return f"{v * 1000:g}ms" if v < 1 else f"{v:g}s"


def _duration(text: str, term: str, source: str) -> float:
    m = _DURATION.match(text)
    if not m:
        raise ConfigError(f"bad duration {text!r} in term {term!r} (e.g. 20ms, 3s)", source=source)
    return float(m.group(1)) * _UNIT_S[m.group(2)]


def _probability(text: str, term: str, source: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"bad number {text!r} in term {term!r}", source=source) from None
    if not 0.0 <= v <= 1.0:
        raise ConfigError(f"term {term!r}: a probability must be in [0, 1]", source=source)
    return v


def _integer(text: str, term: str, source: str, lo: int, hi: int) -> int:
    try:
        v = int(text)
    except ValueError:
        raise ConfigError(f"bad integer {text!r} in term {term!r}", source=source) from None
    if not lo <= v <= hi:
        raise ConfigError(f"term {term!r}: must be in [{lo}, {hi}]", source=source)
    return v


_PROB_TERMS = ("ber", "drop", "bytedrop", "garbage", "dup", "reorder")
_KNOWN = (*_PROB_TERMS, "garbage_len", "delay", "jitter", "cut", "baud", "seed")


def parse_profile(text: str, *, source: str = "fault profile") -> FaultProfile:
    """Parse the terms of one direction (no `up:`/`down:` prefix). Raises `ConfigError`."""
    text = text.strip()
    if text.lower() in ("", "none", "clear"):
        return FaultProfile()
    values: dict[str, object] = {}
    for raw in text.split(","):
        term = raw.strip()
        if not term:
            raise ConfigError(f"empty term in {text!r}", source=source)
        name, sep, value = term.partition("=")
        name, value = name.strip().lower(), value.strip()
        if not sep or not value:
            raise ConfigError(f"term {term!r} is not NAME=VALUE", source=source)
        if name not in _KNOWN:
            raise ConfigError(f"unknown term {term!r}; known: {', '.join(_KNOWN)}", source=source)
        if name in values or (name in ("delay", "jitter") and f"{name}_s" in values):
            raise ConfigError(f"term {term!r} given twice", source=source)
        if name in _PROB_TERMS:
            values[name] = _probability(value, term, source)
        elif name == "garbage_len":
            values[name] = _integer(value, term, source, 1, 4096)
        elif name in ("delay", "jitter"):
            values[f"{name}_s"] = _duration(value, term, source)
        elif name == "cut":
            length, _, at = value.partition("@")
            values["cut_s"] = _duration(length, term, source)
            values["cut_at_s"] = _duration(at, term, source) if at else 0.0
        elif name == "baud":
            values[name] = _integer(value, term, source, 300, 4_000_000)
        else:
            values[name] = _integer(value, term, source, 0, 2**63 - 1)
    return FaultProfile(**values)  # type: ignore[arg-type]


def parse_link_faults(text: str, *, source: str = "fault profile") -> LinkFaults:
    """Parse a whole profile: parts with an optional `up:`/`down:` prefix, space/';' separated.

    A part without a prefix applies to both directions; a direction given twice is an error.
    """
    parts = [p for p in re.split(r"[;\s]+", text.strip()) if p]
    if not parts:
        return LinkFaults()
    found: dict[str, FaultProfile] = {}
    for part in parts:
        head, sep, rest = part.partition(":")
        if sep and head.lower() in _DIRECTIONS:
            dirs: tuple[str, ...] = (head.lower(),)
            body = rest
        elif sep:
            raise ConfigError(
                f"unknown direction {head!r} in {part!r}; expected up: or down:", source=source
            )
        else:
            dirs, body = _DIRECTIONS, part
        profile = parse_profile(body, source=source)
        for d in dirs:
            if d in found:
                raise ConfigError(f"direction {d!r} given twice in {text!r}", source=source)
            found[d] = profile
    return LinkFaults(**found)


@dataclass
class FaultCounters:
    """What the injector did, for the statistics."""

    chunks_dropped: int = 0
    bytes_dropped: int = 0
    bits_flipped: int = 0
    garbage_bytes: int = 0
    duplicated: int = 0
    reordered: int = 0
    cut_bytes: int = 0

    def to_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class FaultInjector:
    """Applies one direction's `FaultProfile` to the chunks a sender puts on the line.

    `apply(chunk, t_s)` returns `[(delay_s, bytes), ...]`: what to put on the wire and how long
    after now. Delays keep the line's byte order (a later chunk is never due before an earlier
    one) except for chunks chosen by `reorder`, which are held back `reorder_hold_s` extra.
    """

    def __init__(
        self, profile: FaultProfile, seed: int | None = None, reorder_hold_s: float = 0.005
    ):
        self.profile = profile
        self._passes_through = profile.passes_through  # once: the profile is frozen
        s = profile.seed if profile.seed is not None else seed
        self.rng = np.random.default_rng(s)
        self.reorder_hold_s = reorder_hold_s
        self.counters = FaultCounters()
        self._last_delay_s = 0.0
        self._last_t_s = 0.0

    def with_profile(self, profile: FaultProfile, seed: int | None = None) -> FaultInjector:
        """A fresh injector for a new profile, keeping the counters."""
        out = FaultInjector(profile, seed, self.reorder_hold_s)
        out.counters = self.counters
        return out

    def apply(self, chunk: bytes, t_s: float) -> list[tuple[float, bytes]]:
        p = self.profile
        c = self.counters
        if self._passes_through:
            return [(0.0, chunk)]
        rng = self.rng
        if p.cut_active(t_s):
            c.cut_bytes += len(chunk)
            return []
        if p.drop and rng.random() < p.drop:
            c.chunks_dropped += 1
            c.bytes_dropped += len(chunk)
            return []
        data = np.frombuffer(chunk, dtype=np.uint8).copy()
        if p.bytedrop and data.size:
            keep = rng.random(data.size) >= p.bytedrop
            c.bytes_dropped += int(data.size - keep.sum())
            data = data[keep]
        if p.ber and data.size:
            nbits = data.size * 8
            flips = int(rng.binomial(nbits, p.ber))
            if flips:
                pos = rng.choice(nbits, size=flips, replace=False)
                np.bitwise_xor.at(data, pos // 8, (1 << (pos % 8)).astype(np.uint8))
                c.bits_flipped += flips
        out = data.tobytes()
        if p.garbage and rng.random() < p.garbage:
            n = int(rng.integers(1, p.garbage_len + 1))
            out = rng.integers(0, 256, n, dtype=np.uint8).tobytes() + out
            c.garbage_bytes += n
        delay = p.delay_s
        if p.jitter_s:
            delay += float(rng.uniform(-p.jitter_s, p.jitter_s))
        delay = max(0.0, delay)
        # Keep byte order: never due before the previous chunk (its due time, seen from now).
        prev_due = self._last_delay_s - (t_s - self._last_t_s)
        delay = max(delay, prev_due)
        self._last_delay_s, self._last_t_s = delay, t_s
        result = [(delay, out)]
        if p.reorder and rng.random() < p.reorder:
            c.reordered += 1
            result = [(delay + self.reorder_hold_s, out)]
        if p.dup and rng.random() < p.dup:
            c.duplicated += 1
            result.append((result[0][0], out))
        return result
