"""Faults a cell lives through, each through the agents as processes: a protective stop mid-skill
(reported, nothing retried), and a camera agent that crashes and is started again while a client
waits to measure (the capture is asked again once it is back; the client's recording goes on).

Run: ``.venv/bin/python -m pytest tests/agents/test_agent_restarts.py -q -p no:xdist``.
"""

from __future__ import annotations

import signal
import threading

import pytest
from rosbags.highlevel import AnyReader

from agents.sim_cell import start_agent
from agents.transport import messages as m
from agents.transport.errors import ExecutionError, RequestRefusedError
from agents.transport.recorder import Recorder
from celebi.perception import default_grid
from tests.agents.conftest import module_cell
from tests.agents.test_agents import WAIT_S, Listener

FAULTS = "[robot.faults]\nprotective_stop_after_samples = 400\n"
RESULT = m.msg_class(m.T.EXECUTE_RESULT)
ACK = m.msg_class(m.T.EXECUTE_ACK)


@pytest.fixture(scope="module")
def cell(tmp_path_factory, request):
    with module_cell(tmp_path_factory, request, FAULTS) as c:
        yield c


def test_a_camera_agent_that_crashes_and_restarts_is_waited_for_and_the_recording_goes_on(cell, tmp_path):
    with cell.client() as client:
        recorder = Recorder(client.session, client.keys, tmp_path / "bag").start()
        try:
            assert client.capture(default_grid()).heights.shape == default_grid().shape
            camera = cell.procs["camera"]
            camera.send_signal(signal.SIGKILL)
            camera.wait(timeout=10)
            got: dict = {}
            waiting = threading.Thread(target=lambda: got.update(m=client.capture(default_grid())))
            waiting.start()  # asked while the camera is gone: it waits for its return
            cell.procs["camera"] = start_agent("camera", cell.folder / "camera.toml",
                                               cell.endpoints["camera"], cell.log("camera-restarted"))
            waiting.join(timeout=3 * WAIT_S)
            assert not waiting.is_alive() and got["m"].heights.shape == default_grid().shape
        finally:
            recorder.stop()
    with AnyReader([tmp_path / "bag"], default_typestore=m.typestore()) as reader:
        clouds = [c for c in reader.connections if c.topic.endswith("/camera/points")]
        assert sum(c.msgcount for c in clouds) == 2  # before the crash and after the restart


def test_a_protective_stop_mid_skill_is_reported_and_nothing_is_retried(cell):
    with cell.client() as client, Listener(cell, "robot/trajectory", m.T.JOINT_TRAJECTORY) as plans, \
            Listener(cell, "robot/request", m.T.EXECUTE_REQUEST) as requests:
        req = client.request("level", [0.0, -1.0, 0.0, 1.0])
        ack = client.submit(req)
        with pytest.raises(ExecutionError) as e:
            client.wait_result(req.request_id, timeout_s=ack.planned_duration_s + WAIT_S)
        result = e.value.result
        assert result.status == RESULT.STATUS_FAILED and "ProtectiveStop" in result.reason
        assert 0 < result.samples_sent < result.n_samples
        status = client.robot_status()
        assert status.protective_stop and not status.ready and not status.executing
        with pytest.raises(RequestRefusedError) as refused:  # a new request while stopped: refused
            client.submit(client.request("level", [0.0, -1.0, 0.0, 1.0]))
        ack = refused.value.ack
        assert ack.refusal == ACK.REFUSAL_NOT_READY and "protective stop: True" in ack.reason
        client.robot_status()  # after everything above, on the robot's link
        assert len(plans.items) == 1  # planned once; nothing was retried
        assert len(requests.items) == 2  # the client's two requests, nothing sent again behind its back
