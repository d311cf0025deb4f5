"""`omnilab bench` works (as a real process, on its cheapest benchmark), and the link-integrity
figure of bench.system counts what it claims. No machine-dependent time is asserted."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.system import link_integrity


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_omnilab_bench_quick_prints_a_table_and_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "omnilab_app.cli",
            "bench",
            "--quick",
            "--only",
            "planning",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=100,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "omnilab benchmarks" in proc.stdout and "planning" in proc.stdout
    doc = json.loads(out.read_text())
    assert doc["quick"] is True
    planning = doc["results"]["planning"]
    assert "error" not in planning, planning
    assert any("limit" in k for k in planning), sorted(planning)


def test_link_integrity_rejects_corrupted_frames_and_accepts_none() -> None:
    # ber 1e-3 on a 41-byte (410-bit) frame: 1 - (1 - 1e-3)^410 = 34 % of the frames are hit,
    # so over 5 s of scans every 30 ms (166 frames) dozens must be rejected. CRC-16 misses a
    # random corruption with probability 2^-16 and every bit pattern of up to 3 flips: none of
    # the delivered scans may differ from what was sent.
    r = link_integrity(1e-3, 5.0)
    assert r["scans_sent"] >= 160
    assert r["corrupted_rejected"] > 20, r
    assert r["corrupted_accepted"] == 0, r
    assert 0 < r["scans_accepted"] < r["scans_sent"], r


def test_a_flood_of_bad_input_is_all_answered_and_no_host_falls() -> None:
    # bench.flood's short run: 600 requests a second, 4 s, into ipc1/cmd, sim/edit and
    # link/faults, mostly bad. What it measures (the ticks' lateness) is a figure; what must
    # hold whatever the machine is that every query got an answer, the hosts are all alive,
    # nothing e-stopped the robot at rest, and the bad profiles were counted, not applied.
    from bench.flood import run

    result = run(quick=True)
    req = result["flood"]["requests"]
    assert req["cmd_sent"] > 100 and req["cmd_answered"] == req["cmd_sent"], req
    assert req["cmd_refused_with_reason"] + req["cmd_ok"] == req["cmd_answered"], req
    assert req["edit_answered"] == req["edit_sent"] == req["edit_refused"], req
    assert all(result["hosts_alive"].values()), result["hosts_alive"]
    assert result["estop_after"] is False
    assert result["faults_rejected"] == {"ipc1": req["faults_put"], "ipc2": req["faults_put"]}
