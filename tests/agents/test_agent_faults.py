"""Injected faults seen through the agents: a robot agent that crashes mid-motion (and its world and
planning processes end with it), a dropped capture.

Run: ``.venv/bin/python -m pytest tests/agents/test_agent_faults.py -q -p no:xdist``.
"""

from __future__ import annotations

import psutil
import pytest
from rosbags.highlevel import AnyReader

from agents.transport import messages as m
from agents.transport.errors import AgentMissingError, AgentReplyError
from agents.transport.recorder import Recorder
from celebi.perception import default_grid
from tests.agents.conftest import module_cell

FAULTS = "[robot.faults]\ncrash_after_samples = 300\n[camera.faults]\ndrop_every_n = 2\n"


@pytest.fixture(scope="module")
def faulty_cell(tmp_path_factory, request):
    with module_cell(tmp_path_factory, request, FAULTS) as cell:
        yield cell


def test_every_second_capture_is_dropped_and_reported_as_an_agent_error(faulty_cell):
    with faulty_cell.client() as client:
        assert client.capture(default_grid()).heights.shape == (48, 24)
        with pytest.raises(AgentReplyError, match="injected drop") as e:
            client.capture(default_grid())
        assert e.value.exit_code == 6


def _alive(procs: list[psutil.Process]) -> list[psutil.Process]:
    """Those of ``procs`` still running (a zombie has ended: only its parent has not reaped it yet)."""
    alive = []
    for p in procs:
        try:
            if p.status() != psutil.STATUS_ZOMBIE:
                alive.append(p)
        except psutil.NoSuchProcess:
            pass
    return alive


def test_a_robot_agent_that_crashes_mid_motion_fails_the_request_and_its_processes_end(faulty_cell, tmp_path):
    """The crash is a dead stop of the agent process (os._exit, as a SIGKILL): the client's request
    fails at once, its recording of the motion is whole, and the processes the agent started — the
    simulated world and the planning worker — see their parent go and end by themselves (the
    world's parent watch, the worker's pipe and parent watch)."""
    bag = tmp_path / "bag"
    robot = psutil.Process(faulty_cell.procs["robot"].pid)
    children = robot.children(recursive=True)
    commands = [" ".join(c.cmdline()) for c in children]
    assert any("sim_mocks.world_process" in c for c in commands), commands
    assert any("multiprocessing" in c for c in commands), commands  # the planning worker (spawned)
    with faulty_cell.client() as client:
        recorder = Recorder(client.session, client.keys, bag).start()
        req = client.request("excavate", [0.0, -0.5, 0.0, 0.0, 0.0])
        ack = client.submit(req)
        with pytest.raises(AgentMissingError, match="vanished while executing") as e:
            client.wait_result(req.request_id, timeout_s=ack.planned_duration_s + 30)
        assert e.value.exit_code == 3
        assert faulty_cell.procs["robot"].wait(timeout=10) == 70  # the injected crash's exit status
        assert "robot" not in client.agents(timeout_s=1.0)
        recorder.stop()  # the client's bag is whole: what the robot said until it died
    with AnyReader([bag], default_typestore=m.typestore()) as reader:
        counts = {c.topic.rsplit("/", 1)[-1]: c.msgcount for c in reader.connections}
    assert counts["joint_states"] > 100 and counts["trajectory"] == 1 and counts["progress"] > 0
    psutil.wait_procs(children, timeout=10)
    assert _alive(children) == [], [" ".join(p.cmdline()) for p in _alive(children)]
