"""Agents that are alive but answer late (the injected latency of the simulated robot and camera): the
client waits up to its timeout, says the agent is alive but slow, and sends nothing twice.

Run: ``.venv/bin/python -m pytest tests/agents/test_agent_latency.py -q -p no:xdist``.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from agents.transport import messages as m
from agents.transport.errors import AgentReplyError, RequestRefusedError
from celebi.perception import default_grid
from tests.agents.conftest import module_cell
from tests.agents.test_agents import OVER_THE_SOIL, WAIT_S, Listener, _result_of, _results

LATENCY_S = 3.0  # each status answer, each capture, and before each motion
RESULT = m.msg_class("celebi_msgs/msg/ExecuteResult")
SLOW = f"[robot.faults]\nlatency_s = {LATENCY_S}\n[camera.faults]\nlatency_s = {LATENCY_S}\n"
TIMEOUT_S = 0.5  # the client's, shorter than the latency


@pytest.fixture(scope="module")
def slow_cell(tmp_path_factory, request):
    with module_cell(tmp_path_factory, request, SLOW) as cell:
        yield cell


def _late(call):
    """The `AgentReplyError` of ``call`` and how long the client waited for it."""
    t0 = time.monotonic()
    with pytest.raises(AgentReplyError) as e:
        call()
    return e.value, time.monotonic() - t0


def test_a_slow_capture_is_reported_after_the_timeout_and_not_captured_twice(slow_cell):
    grid = default_grid()
    clouds = Listener(slow_cell, "camera/points", "sensor_msgs/msg/PointCloud2")
    with slow_cell.client() as client, clouds:
        error, waited = _late(lambda: client.capture(grid, timeout_s=TIMEOUT_S))
        assert TIMEOUT_S <= waited < LATENCY_S  # it waited its timeout, not the agent's latency
        assert f"did not answer {slow_cell.prefix}/camera/capture within {TIMEOUT_S:g} s" in str(error)
        assert "it is alive" in str(error) and error.exit_code == 6
        # the late capture still happens, once; the next one (a timeout that covers the latency) is the second
        assert client.capture(grid, timeout_s=WAIT_S).heights.shape == grid.shape
        assert len(clouds.until(lambda items: len(items) >= 2, "two clouds")) == 2


def test_a_slow_robot_is_reported_after_the_timeout_and_executes_a_request_once(slow_cell):
    with slow_cell.client() as client, _results(slow_cell) as results:
        error, waited = _late(lambda: client.robot_status(timeout_s=TIMEOUT_S))
        assert TIMEOUT_S <= waited < LATENCY_S and "it is alive" in str(error)
        assert client.robot_status(timeout_s=WAIT_S).ready  # a timeout that covers the latency
        with Listener(slow_cell, "robot/request", "celebi_msgs/msg/ExecuteRequest") as requests:
            req = client.request(path=OVER_THE_SOIL)
            error, waited = _late(lambda: client.submit(req, timeout_s=TIMEOUT_S))
            assert TIMEOUT_S <= waited < LATENCY_S
            assert f"request {req.request_id} was not sent again" in str(error) and error.exit_code == 6
            # the agent accepts it late (its status check is slow) and the robot moves it, once
            late_result = WAIT_S + 4 * LATENCY_S
            got = results.until(_result_of(req.request_id), "the late request's result", late_result)
            sent = requests.until(lambda items: len(items) >= 1, "the request")
        mine = [r for r in got if r.request_id == req.request_id]
        assert len(mine) == 1 and mine[0].status == 0 and mine[0].samples_sent == mine[0].n_samples > 0
        assert [r.request_id for r in sent] == [req.request_id]


def test_a_client_that_goes_while_its_request_is_planned_is_refused_and_nothing_moves(slow_cell):
    """The robot takes the request (registers it) before it checks the client, so a token that goes
    after that check — here while the slow robot answers its status, before planning — aborts it: the
    request is refused and the arm does not move (it used to run to the end with nothing watching)."""
    with slow_cell.client() as client, _results(slow_cell) as results:
        q0 = np.asarray(client.robot_status(timeout_s=WAIT_S).q)
        req = client.request(path=OVER_THE_SOIL)
        other = zenoh.open(slow_cell.settings.build())  # the client whose token goes
        try:
            token = other.liveliness().declare_token(f"{slow_cell.prefix}/clients/doomed")
            req.client_key = f"{slow_cell.prefix}/clients/doomed"
            timer = threading.Timer(1.0, token.undeclare)  # within the robot's 3 s status latency
            timer.start()
            try:
                with pytest.raises(RequestRefusedError) as e:
                    client.submit(req, timeout_s=WAIT_S)
            finally:
                timer.cancel()
        finally:
            other.close()
        assert "vanished" in e.value.ack.reason or "not alive" in e.value.ack.reason, e.value.ack.reason
        got = results.until(_result_of(req.request_id), "the refused result")
        assert [r.status for r in got if r.request_id == req.request_id] == [RESULT.STATUS_REFUSED]
        np.testing.assert_array_equal(np.asarray(client.robot_status(timeout_s=WAIT_S).q), q0)


MEASURE_SCRIPT = """
import sys
from agents.transport.client import CelebiClient
from agents.transport.zenoh_config import ZenohSettings
from celebi.perception import default_grid
with CelebiClient(ZenohSettings(connect=tuple(sys.argv[2:4])), sys.argv[1]) as c:
    print("measured", c.measure(default_grid()).heights.shape, flush=True)
"""


def test_a_clear_move_cut_off_by_a_frozen_client_is_made_again_and_measure_completes(slow_cell, tmp_path):
    """The client freezes (SIGSTOP) for longer than the lease once the robot accepted its move to the
    camera-clear pose (the injected latency holds the motion back): the robot stops it (its client
    vanished); once the client runs again it asks for the move once more — a move that changes nothing
    but where the tool waits — and captures."""
    script = tmp_path / "measure.py"
    script.write_text(MEASURE_SCRIPT)
    plans = Listener(slow_cell, "robot/trajectory", "trajectory_msgs/msg/JointTrajectory")
    with plans, _results(slow_cell) as results:
        proc = subprocess.Popen(
            [sys.executable, str(script), slow_cell.prefix, *slow_cell.endpoints.values()],
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            plans.until(lambda items: len(items) >= 1, "the plan of the clear move", WAIT_S + 2 * LATENCY_S)
            proc.send_signal(signal.SIGSTOP)
            results.until(lambda items: len(items) >= 1, "the stop", WAIT_S + 2 * LATENCY_S)
            proc.send_signal(signal.SIGCONT)
            out, _ = proc.communicate(timeout=120)
        finally:
            proc.kill()
            proc.wait()
        got = results.until(lambda items: len(items) >= 2, "the second clear move")
    assert proc.returncode == 0 and "measured (48, 24)" in out, out
    stopped, again = got[:2]
    assert stopped.status == RESULT.STATUS_ABORTED and "vanished" in stopped.reason
    assert again.status == RESULT.STATUS_COMPLETED and again.request_id != stopped.request_id
    assert len(plans.items) == 2  # the clear move twice, nothing else
