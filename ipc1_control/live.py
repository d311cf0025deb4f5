"""IPC-1's live stream: the recording taps' channels on Zenoh while a viewer listens.

`omnilab foxglove` and `omnilab ros2` need the odometer, the plan, the wheels and the scans at
a viewer's rate, not the report's 200 ms. `LiveSink` is a sink for `Ipc1Taps` (the same records
the recorder gets, the same shapes as in a recording) that puts each channel on
`ipc1/live/<channel>` as JSON, but only while a subscriber matches it: Zenoh's matching
listener keeps a flag per channel, so with nobody listening a write costs one dict lookup.
"""

from __future__ import annotations

from typing import Any

import zenoh

from link.keys import Keys
from link.live import LIVE_CHANNELS
from omnilab.recording import dumps


class LiveSink:
    """A `RecordSink` that publishes; `active` while any channel has a subscriber."""

    def __init__(self, session: zenoh.Session, keys: Keys):
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._matched: dict[str, bool] = {}
        self._listeners: list[Any] = []
        self.sent = 0
        for channel in LIVE_CHANNELS:
            pub = session.declare_publisher(
                keys.ipc1_live(channel), congestion_control=zenoh.CongestionControl.DROP
            )
            self._pubs[channel] = pub
            self._matched[channel] = False

            def on_matching(status: zenoh.MatchingStatus, channel: str = channel) -> None:
                self._matched[channel] = bool(status.matching)

            self._listeners.append(pub.declare_matching_listener(on_matching))

    @property
    def active(self) -> bool:
        return any(self._matched.values())

    def write(self, channel: str, t_s: float, record: dict[str, Any]) -> None:
        if not self._matched.get(channel):
            return
        self._pubs[channel].put(dumps(record))  # non-finite numbers as null
        self.sent += 1

    def close(self) -> None:
        for listener in self._listeners:
            listener.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()
