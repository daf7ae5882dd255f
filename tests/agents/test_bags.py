"""Bags that survive: a recording client killed with SIGKILL mid-execution leaves chunks that
`celebi-agent bag repair` makes readable; SIGTERM ends `celebi-agent execute` with its bag closed;
a write that fails makes the recorder fail instead of leaving a silent, partial bag.

Run: ``.venv/bin/python -m pytest tests/agents/test_bags.py -q -p no:xdist``.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
from rosbags.highlevel import AnyReader
from typer.testing import CliRunner

from agents.cli import app
from agents.transport import messages as m
from agents.transport.errors import RecordingError
from agents.transport.recorder import Recorder
from agents.transport.zenoh_config import ZenohSettings, open_session
from tests.agents.test_agents import WAIT_S, Listener

RECORDING_CLIENT = """
import sys, time
from agents.transport.client import CelebiClient
from agents.transport.recorder import Recorder
from agents.transport.zenoh_config import ZenohSettings
with CelebiClient(ZenohSettings(connect=tuple(sys.argv[3:5])), sys.argv[1]) as c:
    Recorder(c.session, c.keys, sys.argv[2]).start()
    c.submit(c.request("level", [0.0, -1.0, 0.0, 1.0]))  # the longest stroke: ~10 s
    print("moving", flush=True)
    time.sleep(600)  # until it is killed
"""
CHUNK_BYTES = 2**20  # rosbags' MCAP writer writes a chunk once it holds this much


def _mcap(bag):
    return next(bag.glob("*.mcap"))


def test_a_recording_client_killed_mid_execution_leaves_a_bag_repair_makes_readable(agent_cell, tmp_path):
    bag = tmp_path / "killed"
    script = tmp_path / "record.py"
    script.write_text(RECORDING_CLIENT)
    proc = subprocess.Popen([sys.executable, str(script), agent_cell.prefix, str(bag),
                             *agent_cell.endpoints.values()], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "moving"
        deadline = time.monotonic() + WAIT_S
        while _mcap(bag).stat().st_size < CHUNK_BYTES and time.monotonic() < deadline:
            time.sleep(0.05)  # at least one chunk on disk: the plan and some seconds of joint states
        assert _mcap(bag).stat().st_size >= CHUNK_BYTES, "no complete chunk within the wait"
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(Exception):  # noqa: B017 - what a killed recorder leaves, rosbags cannot open
        with AnyReader([bag]):
            pass
    result = CliRunner().invoke(app, ["bag", "repair", str(bag)])
    assert result.exit_code == 0, result.output
    repaired = tmp_path / "killed-repaired"
    assert "recovered" in result.output and str(repaired) in result.output
    with AnyReader([repaired], default_typestore=m.typestore()) as reader:
        by_topic: dict[str, list] = {}
        for conn, t_ns, raw in reader.messages():
            by_topic.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    joints = by_topic[f"/{agent_cell.prefix}/robot/joint_states"]
    assert len(joints) > 500  # seconds of 500 Hz joint states, every one decoded
    stamps = [t for t, _ in joints]
    assert stamps == sorted(stamps) and (stamps[-1] - stamps[0]) > 1e9
    (plan,) = [msg for _, msg in by_topic[f"/{agent_cell.prefix}/robot/trajectory"]]
    assert len(plan.points) > 1000  # the whole planned trajectory, as it was sent
    again = CliRunner().invoke(app, ["bag", "repair", str(bag)])
    assert again.exit_code == 8 and "exists already" in again.output  # never over a bag


def test_sigterm_ends_execute_with_its_bag_closed(agent_cell, tmp_path):
    bag = tmp_path / "terminated"
    cmd = [sys.executable, "-m", "agents.cli", "execute", "--task", "level-1", "--theta=0,-1,0,1",
           "--record", str(bag), "--out", str(tmp_path / "report"), *agent_cell.cli_args()]
    with Listener(agent_cell, "robot/progress", m.T.EXECUTE_PROGRESS) as progress:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            progress.until(lambda items: len(items) >= 3, "the execution's progress", 3 * WAIT_S)
            proc.send_signal(signal.SIGTERM)
            out, _ = proc.communicate(timeout=WAIT_S)
        finally:
            proc.kill()
            proc.wait()
    assert proc.returncode == 143, out
    assert (bag / "metadata.yaml").is_file()
    with AnyReader([bag], default_typestore=m.typestore()) as reader:
        topics = {c.topic for c in reader.connections if c.msgcount}
        assert f"/{agent_cell.prefix}/robot/joint_states" in topics
        assert sum(1 for _ in reader.messages()) > 100


def test_a_write_that_fails_makes_the_recorder_fail_naming_the_error(tmp_path):
    session = open_session(ZenohSettings())
    try:
        from agents.transport.keys import CellKeys

        recorder = Recorder(session, CellKeys("celebi/bag-errors"), tmp_path / "bag").start()
        real, written = recorder._writer.write, []

        def fails_after_two(*args):
            if len(written) >= 2:
                raise OSError(28, "No space left on device")
            written.append(args)
            real(*args)

        recorder._writer.write = fails_after_two
        for _ in range(5):
            recorder.write("robot/result", m.make(m.T.EXECUTE_RESULT, header=m.header(), request_id="r"))
        with pytest.raises(RecordingError, match=r"incomplete: OSError.*No space left.*3 message\(s\)"):
            recorder.stop()
        assert RecordingError("x").exit_code == 8
    finally:
        session.close()


def test_a_writer_that_falls_behind_drops_into_a_failed_recording_never_into_unbounded_memory(tmp_path):
    """The queue between Zenoh's threads and the writer is bounded: with the writer stalled, what does
    not fit is counted (the Zenoh thread is never blocked) and the recording fails naming it."""
    import threading

    from agents.transport import recorder as rec

    session = open_session(ZenohSettings())
    try:
        from agents.transport.keys import CellKeys

        recorder = Recorder(session, CellKeys("celebi/bag-full"), tmp_path / "bag").start()
        gate = threading.Event()
        real = recorder._writer.write
        recorder._writer.write = lambda *a: (gate.wait(), real(*a))
        msg = m.make(m.T.EXECUTE_RESULT, header=m.header(), request_id="r")
        for _ in range(rec.MAX_QUEUED + 50):
            recorder.write("robot/result", msg)  # returns at once even with the writer stalled
        assert recorder.dropped >= 49
        gate.set()
        with pytest.raises(RecordingError, match=r"message\(s\) arrived while the writer was 10000 behind"):
            recorder.stop()
    finally:
        session.close()
