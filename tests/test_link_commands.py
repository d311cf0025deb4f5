"""IPC-1's command requests as typed records (link/commands.py): what a client sends reads back
as the same request on IPC-1; a request from a newer client is refused, not half understood."""

from __future__ import annotations

import json

import pytest

from link.commands import (
    COMMAND_VERSION,
    REQUESTS,
    JogRequest,
    PoseRequest,
    RecordRequest,
    Request,
    RequestError,
    SpeedRequest,
    StartRequest,
    TeachRequest,
    VelocityRequest,
    request_from_dict,
)

SAMPLES: list[Request] = [
    JogRequest("forward_left"),
    VelocityRequest(0.2, -0.1, 0.5),
    SpeedRequest(0.35),
    PoseRequest(1.0, -2.0, 1.5708),
    TeachRequest("save", "points.jsonl"),
    TeachRequest("point"),
    StartRequest(text="line by 1 0\n"),
    StartRequest(file="/tmp/square.task"),
    RecordRequest("start", "run.mcap"),
    RecordRequest("stop"),
    *(cls() for name, cls in REQUESTS.items() if name in ("stop", "pause", "resume", "abort",
                                                           "estop", "reset", "status",
                                                           "blackbox")),
]  # fmt: skip


@pytest.mark.parametrize("request_", SAMPLES, ids=lambda r: f"{r.cmd}-{sorted(r.args())}")
def test_a_request_reads_back_as_itself(request_: Request) -> None:
    wire = json.loads(json.dumps(request_.to_dict()))  # what IPC-1's queryable receives
    assert wire["cmd"] == request_.cmd and wire["version"] == COMMAND_VERSION
    assert request_from_dict(wire) == request_


def test_every_command_has_a_sample() -> None:
    assert {r.cmd for r in SAMPLES} == set(REQUESTS)


def test_a_newer_request_is_refused_naming_both_versions() -> None:
    with pytest.raises(
        RequestError, match=r"'jog': request version 2 is newer than this IPC-1's 1"
    ):
        request_from_dict({"cmd": "jog", "dir": "forward", "version": COMMAND_VERSION + 1})
    assert request_from_dict({"cmd": "jog", "dir": "back"}) == JogRequest("back")  # no version: 1
