"""The serial line between two real processes over Zenoh on loopback.

IPC-2 runs as `python -m link.selftest --role ipc2` (a child process, always reaped by the
`processes` fixture); IPC-1 is a `LinkHost` in the test process, its scheduler on a thread.
"""

from __future__ import annotations

import collections
import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from link.frames import SensorCtrl, SonarScan
from link.selftest import LinkHost, synthetic_ranges
from omnilab.robot import load_robot
from omnilab_app.launcher import ProcessGroup, wait_for

pytestmark = pytest.mark.integration


def _sets(overrides: list[str]) -> list[str]:
    out: list[str] = []
    for o in overrides:
        out += ["--set", o]
    return out


def start_ipc2(processes: ProcessGroup, overrides: list[str], name: str = "ipc2") -> None:
    processes.start(
        name, [sys.executable, "-m", "link.selftest", "--role", "ipc2", *_sets(overrides)]
    )


@pytest.fixture
def ipc1(net_overrides: list[str]) -> Iterator[LinkHost]:
    host = LinkHost(load_robot(None, net_overrides), "ipc1").start()
    try:
        yield host
    finally:
        host.close()


def omnilab(overrides: list[str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "omnilab_app.cli", *args, *_sets(overrides)],
        capture_output=True,
        text=True,
        timeout=30,
    )


def test_scans_cross_and_commands_apply_exactly_once_under_30_percent_loss(
    processes: ProcessGroup, net_overrides: list[str]
) -> None:
    # 30 % of 1 ms chunks (11 bytes at 115200) lost each way: a 21-byte command touches 2-3
    # chunks, its 13-byte ACK 2, and either may share a lost chunk with a neighbour, so a try
    # succeeds with p ~ 0.7^5 = 0.17 (0.14 measured on the virtual line); 101 tries leave a
    # command unconfirmed with p ~ 0.86^101 = 2e-7.
    sets = [*net_overrides, "serial.max_retries=100", "serial.retransmit_timeout_s=0.05"]
    start_ipc2(processes, sets)
    host = LinkHost(load_robot(None, sets), "ipc1").start()
    try:
        scans: list[SonarScan] = []
        host.endpoint.on_message = lambda m: scans.append(m) if isinstance(m, SonarScan) else None
        assert wait_for(lambda: host.endpoint.state == "up" and len(scans) > 5, 15)
        # What IPC-2 sent can be recomputed from the scan id.
        assert all(s.ranges_mm == synthetic_ranges(s.scan_id, 8) for s in scans)

        r = omnilab(sets, "fault", "drop=0.3")
        assert r.returncode == 0, r.stderr
        assert wait_for(lambda: host.endpoint.stats.profile == "up:drop=0.3 down:drop=0.3", 5)
        results: list[tuple[bool, str]] = []
        ids: list[int] = []

        def send_all() -> None:
            for _ in range(20):
                ids.append(
                    host.endpoint.send_reliable(
                        SensorCtrl(0xFF), lambda ok, w: results.append((ok, w))
                    )
                )

        host.call(send_all)
        assert wait_for(lambda: len(results) == 20, 20)
        assert results == [(True, "ok")] * 20
        assert host.endpoint.stats.retransmits > 0
        log = processes.children["ipc2"].log_path.read_text()
        applied = collections.Counter(
            int(line.split()[1]) for line in log.splitlines() if line.startswith("applied ")
        )
        assert applied == collections.Counter(ids)  # every command once, none twice
    finally:
        host.close()


def test_a_cut_line_goes_down_and_comes_back(
    processes: ProcessGroup, net_overrides: list[str], ipc1: LinkHost
) -> None:
    start_ipc2(processes, net_overrides)
    ep = ipc1.endpoint
    assert wait_for(lambda: ep.state == "up", 15)
    r = omnilab(net_overrides, "fault", "up:cut=1s")
    assert r.returncode == 0 and "up:cut=1s" in r.stdout, r.stderr
    assert wait_for(lambda: any(s == "down" for _, s, _ in ep.stats.transitions), 5)
    assert wait_for(lambda: ep.state != "down", 3)
    trans = ep.stats.transitions
    t_down = next(t for t, s, _ in trans if s == "down")
    t_back = next(t for t, s, _ in trans if s != "down" and t > t_down)
    # Down at cut start + down_timeout (0.3 s), back at cut end: 1.0 - 0.3 = 0.7 s apart,
    # give or take a scan period and the scheduling of two busy processes.
    assert 0.6 <= t_back - t_down <= 0.85
    assert "no valid frame" in next(w for _, s, w in trans if s == "down")

    # Anyone can read the profile and the statistics.
    shown = omnilab(net_overrides, "fault", "--show")
    assert shown.returncode == 0, shown.stderr
    stats = json.loads(shown.stdout)
    assert stats["ipc2"]["profile"] == "up:cut=1s" and stats["ipc2"]["faults"]["cut_bytes"] > 0
    assert stats["ipc1"]["role"] == "ipc1"


def test_sigkill_of_the_peer_is_down_within_half_a_second_and_a_restart_rejoins(
    processes: ProcessGroup, net_overrides: list[str], ipc1: LinkHost
) -> None:
    start_ipc2(processes, net_overrides)
    ep = ipc1.endpoint
    assert wait_for(lambda: ep.state == "up", 15)
    processes.signal("ipc2", signal.SIGKILL)
    t_kill = time.monotonic()
    assert wait_for(lambda: ep.state == "down", 2.0, interval_s=0.005)
    assert time.monotonic() - t_kill < 0.5
    processes.stop("ipc2")
    start_ipc2(processes, net_overrides, name="ipc2-again")
    assert wait_for(lambda: ep.state == "up", 15)


def test_pacing_over_zenoh_carries_exactly_the_baud_rate(
    processes: ProcessGroup, net_overrides: list[str]
) -> None:
    # At 9600 baud the line carries 960 bytes/s; scans every 10 ms ask for 4100 B/s, so the
    # line runs full and its queue drops the oldest scans.
    sets = [*net_overrides, "serial.baud=9600"]
    processes.start(
        "ipc2",
        [
            sys.executable,
            "-m",
            "link.selftest",
            "--role",
            "ipc2",
            "--scan-period",
            "0.01",
            *_sets(sets),
        ],
    )
    host = LinkHost(load_robot(None, sets), "ipc1").start()
    try:
        ep = host.endpoint
        assert wait_for(lambda: ep.stats.bytes_rx > 2000, 15)
        b0, t0 = ep.stats.bytes_rx, time.monotonic()
        time.sleep(3.0)
        b1, t1 = ep.stats.bytes_rx, time.monotonic()
        rate = (b1 - b0) / (t1 - t0)
        assert abs(rate - 960.0) / 960.0 < 0.05
        assert ep.stats.crc_errors == 0
    finally:
        host.close()
