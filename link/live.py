"""The platform's live sources, as the viewers' servers read them: which key carries each, and
its payload as a record of the recording's shape (omnilab/recording.py).

IPC-1's report and events and its live channels (`ipc1/live/<channel>`, ipc1_control/live.py)
are JSON records already; the world's truth (JSON, link.bus.Truth) is made the /truth
record at the time it arrives (IPC-1's clock, CLOCK_MONOTONIC, as in a recording).
"""

from __future__ import annotations

import dataclasses
import json
import time
from typing import Any

from link.bus import BusError, decode_truth
from link.keys import Keys
from omnilab.recording import truth_record

LIVE_CHANNELS = ("odometry", "plan", "wheels", "sonar")  # IPC-1's ipc1/live/<channel>
SOURCES = ("report", "events", "truth", *LIVE_CHANNELS)


def source_key(keys: Keys, source: str) -> str:
    """The Zenoh key a source comes on."""
    if source == "report":
        return keys.ipc1_status
    if source == "events":
        return keys.ipc1_events
    if source == "truth":
        return keys.sim_truth
    if source in LIVE_CHANNELS:
        return keys.ipc1_live(source)
    raise ValueError(f"unknown live source {source!r}; expected one of {', '.join(SOURCES)}")


def decode_record(source: str, payload: bytes) -> dict[str, Any] | None:
    """A source's payload as a record, or None for one that is not (dropped: the next comes)."""
    if source == "truth":
        try:
            truth = decode_truth(payload)
        except BusError:
            return None
        # asdict, not vars(): link.bus is a compiled kernel, whose records have no __dict__.
        return truth_record(time.monotonic(), dataclasses.asdict(truth))
    try:
        record = json.loads(payload)
    except ValueError:
        return None
    return record if isinstance(record, dict) else None
