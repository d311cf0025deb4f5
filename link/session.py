"""The one way every omnilab process opens Zenoh.

Peer mode, multicast scouting off, each process listening on its own loopback endpoint from the
robot description and connecting to the others, so any two processes talk without the third and a
restarted process rejoins by itself. A short lease makes a hung peer visible in about a second.
TLS and user/password authentication come from an optional JSON5 file named in the robot
description (`network.zenoh_config`), merged on top.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import zenoh

from omnilab.errors import ConfigError
from omnilab.robot import Network

PROCESSES = ("world", "ipc1", "ipc2", "console")


def key_prefix(network: Network) -> str:
    """All keys of one robot live under `omnilab/<robot-id>/`."""
    return f"omnilab/{network.robot_id}"


def zenoh_config(
    network: Network, process: str, *, connect_to: Iterable[str] | None = None
) -> zenoh.Config:
    """The Zenoh configuration for `process` (world, ipc1, ipc2 or console)."""
    if process not in PROCESSES:
        raise ValueError(f"unknown process {process!r}; expected one of {PROCESSES}")
    endpoints = network.endpoints
    listen = [endpoints[process]] if endpoints.get(process) else []
    peers = [p for p in (connect_to or PROCESSES) if p != process and endpoints.get(p)]
    connect = [endpoints[p] for p in peers]
    lease_ms = int(network.lease_s * 1000)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    # Peers that are not up yet are retried instead of failing the open.
    conf.insert_json5("connect/exit_on_failure", json.dumps({"peer": False, "client": False}))
    conf.insert_json5("connect/timeout_ms", json.dumps({"peer": 0, "client": 0}))
    conf.insert_json5(
        "connect/retry",
        json.dumps({"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2}),
    )
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", json.dumps(lease_ms))
    conf.insert_json5("transport/link/tx/keep_alive", json.dumps(4))
    if network.zenoh_config:
        _merge_file(conf, Path(network.zenoh_config))
    return conf


def _merge_file(conf: zenoh.Config, path: Path) -> None:
    """Merge a user's JSON5 fragment (e.g. TLS, auth) into `conf`, key by top-level key."""
    try:
        extra = zenoh.Config.from_file(str(path))
    except Exception as exc:
        raise ConfigError(f"cannot read Zenoh config: {exc}", source=path) from None
    data: dict[str, Any] = json.loads(extra.get_json(""))
    text = path.read_text()
    for top, value in data.items():
        if top in text:  # only the sections the user actually wrote
            conf.insert_json5(top, json.dumps(value))


_open_lock = threading.Lock()


def open_session(
    network: Network, process: str, *, connect_to: Iterable[str] | None = None
) -> zenoh.Session:
    """Open the Zenoh session of `process`. Close it with `session.close()` (or `with`)."""
    conf = zenoh_config(network, process, connect_to=connect_to)
    with _open_lock:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            where = network.endpoints.get(process)
            raise ConfigError(
                f"cannot open Zenoh session for {process} on {where!r}: {exc}",
                source="network",
            ) from None
