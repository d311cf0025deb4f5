"""The fault-profile syntax and the seeded injector (pure)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from link.faults import (
    FaultInjector,
    FaultProfile,
    LinkFaults,
    parse_link_faults,
    parse_profile,
)
from omnilab.errors import ConfigError


def test_the_issue_example_parses_to_what_it_says() -> None:
    p = parse_profile(
        "ber=1e-4,drop=0.05,delay=20ms,jitter=5ms,dup=0.01,reorder=0.01,"
        "garbage=0.001,cut=3s@5s,baud=9600"
    )
    assert p == FaultProfile(
        ber=1e-4,
        drop=0.05,
        delay_s=0.020,
        jitter_s=0.005,
        dup=0.01,
        reorder=0.01,
        garbage=0.001,
        cut_s=3.0,
        cut_at_s=5.0,
        baud=9600,
    )
    # the text form parses back to the same profile
    assert parse_profile(p.text()) == p


def test_directions() -> None:
    both = parse_link_faults("drop=0.1")
    assert both.up == both.down == FaultProfile(drop=0.1)
    split = parse_link_faults("up:ber=1e-3 down:cut=1s")
    assert split == LinkFaults(up=FaultProfile(ber=1e-3), down=FaultProfile(cut_s=1.0))
    assert parse_link_faults(split.text()) == split
    assert LinkFaults.from_json(split.to_json()) == split
    assert parse_link_faults("none") == parse_link_faults("") == LinkFaults()


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("ber=1e-4,dorp=0.05", "dorp=0.05"),
        ("drop=1.5", "drop=1.5"),
        ("delay=20parsecs", "delay=20parsecs"),
        ("baud=fast", "baud=fast"),
        ("ber", "ber"),
        ("sideways:drop=0.1", "sideways"),
        ("up:drop=0.1 up:ber=0.1", "up"),
        ("drop=0.1,,ber=0.1", "empty term"),
    ],
)
def test_a_bad_profile_names_the_offending_term(text: str, named: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_link_faults(text)
    assert named in str(err.value)


def _run(profile: str, seed: int, n: int = 2000) -> list[tuple[float, bytes]]:
    inj = FaultInjector(parse_profile(profile), seed)
    out: list[tuple[float, bytes]] = []
    for i in range(n):
        out += inj.apply(bytes([i % 251 + 1]) * 12, i * 0.001)
    return out


def test_same_seed_same_faults_other_seed_other_faults() -> None:
    prof = "ber=1e-3,drop=0.05,dup=0.02,reorder=0.02,garbage=0.01,delay=5ms,jitter=2ms"
    assert _run(prof, 7) == _run(prof, 7)
    assert _run(prof, 7) != _run(prof, 8)


def test_rates_match_the_profile() -> None:
    # 20,000 chunks: drop=0.1 loses 10 % +- 3 sigma (sigma = sqrt(0.09 / 20000) = 0.2 %)
    inj = FaultInjector(parse_profile("drop=0.1"), 1)
    kept = sum(len(inj.apply(b"x" * 10, i * 1e-3)) for i in range(20_000))
    assert abs(1 - kept / 20_000 - 0.1) < 0.006
    # BER: 10 Mbit at 1e-4 flips 1000 +- 3 * sqrt(1000) bits
    inj = FaultInjector(parse_profile("ber=1e-4"), 2)
    data = np.zeros(12_500, dtype=np.uint8).tobytes()
    flipped = sum(
        int(np.unpackbits(np.frombuffer(d, dtype=np.uint8)).sum())
        for i in range(100)
        for _, d in inj.apply(data, 0.0)
    )
    assert abs(flipped - 1000) < 95 and inj.counters.bits_flipped == flipped


def test_cut_starts_at_its_time_and_lasts_its_length() -> None:
    inj = FaultInjector(parse_profile("cut=2s@1s"), 0)
    alive = [bool(inj.apply(b"abc", t)) for t in (0.0, 0.99, 1.0, 2.99, 3.0, 5.0)]
    assert alive == [True, True, False, False, True, True]


def test_delay_and_jitter_keep_byte_order() -> None:
    out = _run("delay=20ms,jitter=15ms", 3, n=500)
    due = [i * 0.001 + d for i, (d, _) in enumerate(out)]
    assert all(b >= a - 1e-12 for a, b in itertools.pairwise(due))
    assert min(d for d, _ in out) >= 0.005 - 1e-12 and max(d for d, _ in out) <= 0.035 + 1e-9
