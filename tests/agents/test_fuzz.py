"""Malformed input, fuzzed (hypothesis): every queryable of both agents, as processes over Zenoh, fed
random bytes, mutated CDR and well-formed messages with extreme or broken fields.

The agents stay up; each query gets an answer naming the problem — a refusal or an error reply,
never "internal error" (a zero quaternion is a validation error) — and the robot never moves.
The suite runs a small budget per property; the long run is the same test with more examples, a
benchmark that writes the "fuzz" block of docs/benchmarks.md: ``python -m agents.fuzz_bench
--examples 1000`` (or ``CELEBI_FUZZ_EXAMPLES=5000 .venv/bin/python -m pytest tests/agents/test_fuzz.py``).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.transport import messages as m
from tests.agents.test_agents import OVER_THE_SOIL, WAIT_S, _q

EXAMPLES = int(os.environ.get("CELEBI_FUZZ_EXAMPLES", "60"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
ACK = m.msg_class(m.T.EXECUTE_ACK)
NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([0.0, -0.0, 1e308, -1e308]))


@pytest.fixture(scope="module")
def fuzz_client(agent_cell):
    with agent_cell.client() as client:
        client.q0 = _q(client)
        yield client
        np.testing.assert_array_equal(_q(client), client.q0)  # nothing of it all moved the robot
        assert client.robot_status().ready and client.agents() == {"robot", "camera"}  # both still up


def _ask(client, suffix: str, payload: bytes) -> list:
    replies = list(client.session.get(client.keys(suffix), payload=payload, timeout=WAIT_S))
    assert len(replies) == 1, f"{suffix}: {len(replies)} replies"
    return replies


def _refused(client, payload: bytes) -> object:
    (reply,) = _ask(client, "robot/execute", payload)
    assert reply.ok is not None, reply.err.payload.to_string()
    ack = m.deserialize(reply.ok.payload.to_bytes(), m.T.EXECUTE_ACK)
    assert not ack.accepted and ack.reason, ack
    assert ack.refusal != ACK.REFUSAL_INTERNAL, ack.reason  # a bad input is named, not a crash
    return ack


def _valid_request(client, live: bool):
    req = client.request(path=OVER_THE_SOIL)
    if not live:
        req.client_key = f"{client.keys.prefix}/clients/nobody"  # no such token: never accepted
    return req


@FUZZ
@given(data=st.binary(max_size=4096))
def test_random_bytes_to_every_queryable_get_an_answer_naming_the_problem(fuzz_client, data):
    _refused(fuzz_client, data)
    for suffix in ("robot/stop", "robot/reserve", "camera/capture"):
        (reply,) = _ask(fuzz_client, suffix, data)
        if reply.err is not None:
            assert "internal error" not in reply.err.payload.to_string()


@FUZZ
@given(cut=st.integers(min_value=0), flips=st.lists(st.tuples(st.integers(min_value=0), st.integers(1, 255)),
                                                    max_size=8))
def test_truncated_or_mutated_execute_requests_are_refused(fuzz_client, cut, flips):
    raw = bytearray(m.serialize(_valid_request(fuzz_client, live=False)))
    for index, value in flips:
        raw[index % len(raw)] ^= value
    raw = raw[: len(raw) - cut % len(raw)] if cut % 3 else raw  # a third of them whole
    _refused(fuzz_client, bytes(raw))


@st.composite
def broken_requests(draw, client):
    """A well-formed ExecuteRequest from a live client with at least one field broken."""
    req = _valid_request(client, live=True)
    broken = draw(st.sampled_from(["quaternion", "position", "speed", "dt", "mode", "theta", "stages",
                                   "skill", "version", "request_id"]))
    poses = list(req.waypoints.poses)
    i = draw(st.integers(0, len(poses) - 1))
    if broken == "quaternion":
        q = poses[i].orientation
        q.x, q.y, q.z, q.w = draw(st.sampled_from([(0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0),
                                                   (0.0, 0.0, 0.0, 2.0), (1e-9, 0.0, 0.0, 0.0)]))
    elif broken == "position":
        p = poses[i].position
        p.x, p.y, p.z = draw(st.sampled_from([(math.nan, 0.0, 0.0), (math.inf, 0.0, 0.0), (0.0, 0.0, 1e308)]))
    elif broken == "speed":
        req.translational_speed_mps = draw(st.sampled_from([0.0, -0.1, math.inf, math.nan, 1e-12, 1e6]))
    elif broken == "dt":
        req.dt_s = draw(st.sampled_from([0.0, -0.01, math.nan, math.inf]))
    elif broken == "mode":
        req.mode = draw(st.integers(3, 255))
    elif broken == "theta":
        req.mode = m.msg_class(m.T.EXECUTE_REQUEST).MODE_SKILL
        req.skill.skill = draw(st.sampled_from(["excavate", "level"]))
        n = draw(st.integers(0, 8))
        req.skill.theta = np.array([draw(NUMBERS) for _ in range(n)], dtype=float)
        if n in (4, 5) and np.all(np.isfinite(req.skill.theta)) and np.all(np.abs(req.skill.theta) <= 1):
            req.skill.theta[0] = math.nan  # a valid Θ would be a valid request
    elif broken == "stages":
        req.waypoint_stages = list(req.waypoint_stages)[:-1]
    elif broken == "skill":
        req.mode = m.msg_class(m.T.EXECUTE_REQUEST).MODE_SKILL
        req.skill.skill = draw(st.text(max_size=40).filter(lambda s: s not in ("excavate", "level")))
    elif broken == "version":
        req.version = draw(st.integers(0, 65535).filter(lambda v: v != req.version))
    else:
        req.request_id = ""
    req.waypoints.poses = poses
    return req


@FUZZ
@given(data=st.data())
def test_well_formed_requests_with_a_broken_field_are_refused_naming_it(fuzz_client, data):
    req = data.draw(broken_requests(fuzz_client))
    _refused(fuzz_client, m.serialize(req))


@FUZZ
@given(nx=st.integers(-2**31, 2**31 - 1), ny=st.integers(-2**31, 2**31 - 1), cell=NUMBERS, origin=NUMBERS)
def test_capture_grids_out_of_bounds_get_an_error_naming_the_bounds(fuzz_client, nx, ny, cell, origin):
    from agents.transport.messages import T

    in_bounds = (1 <= nx <= 4096 and 1 <= ny <= 4096 and nx * ny <= 10**6 and math.isfinite(cell)
                 and 1e-4 <= cell <= 1.0 and math.isfinite(origin))
    if in_bounds:
        nx = 5000  # a valid grid would be a capture: keep every example out of bounds
    req = m.make(T.CAPTURE_REQUEST, header=m.header(), request_id="fuzz", origin_x_m=origin, origin_y_m=0.0,
                 cell_size_m=cell, nx=int(np.clip(nx, 0, 2**32 - 1)), ny=int(np.clip(ny, 0, 2**32 - 1)))
    (reply,) = _ask(fuzz_client, "camera/capture", m.serialize(req))
    assert reply.err is not None and "capture grid must have" in reply.err.payload.to_string()
