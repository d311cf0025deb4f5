"""The soak (bench/soak.py) in its short form: it runs over real processes with the fault
profile changing, and its counters add up (issue 14, item 5). The long run's figures are a
benchmark (bench/soak.json), not asserted here."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration


@pytest.mark.timeout(400)
def test_a_two_minute_soak_runs_and_accounts_for_every_frame(tmp_path: Path) -> None:
    out = tmp_path / "soak.json"
    proc = subprocess.run(
        [sys.executable, "-m", "bench.soak", "--minutes", "2", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=360,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    doc = json.loads(out.read_text())
    # Two profiles in two minutes (one a minute), at least one square mission done (24 s each).
    assert doc["profiles"][:2] == ["none", "ber=1e-4,drop=0.02"], doc["profiles"]
    assert doc["missions"]["completed"] >= 1, doc["missions"]
    samples = doc["samples"]
    assert len(samples) >= 10  # every 10 s, and one at the end
    hosts = {"sim", "ipc2", "ipc1"}
    assert all(set(s["rss_kb"]) == hosts and all(s["rss_kb"].values()) for s in samples)
    assert all(all(s["fds"].values()) for s in samples)
    # Every frame each end's peer says it sent is received or counted lost, at the end and in
    # every sample that had a heartbeat; no corrupted reading was taken for a good one (each
    # end refuses what fails its checks: counted `invalid`, never delivered).
    assert doc["frames_unaccounted"] == {"ipc1_link": 0, "ipc2_link": 0}, doc["frames_unaccounted"]
    for s in samples:
        for end in ("ipc1_link", "ipc2_link"):
            assert s[end]["frames_unaccounted"] in (None, 0), (s["t_s"], end, s[end])
    # The drop profile (the second minute) lost frames, and they were counted.
    assert samples[-1]["ipc1_link"]["lost_frames"] > 0, samples[-1]
