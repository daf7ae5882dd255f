"""The world's FIFO is bounded: a world that lags holds the robot's motion stream back, never drops
a motion and never holds more than ``max_backlog_steps`` steps (`sim_mocks.world.Backlog`)."""

from __future__ import annotations

import queue
import threading
import time
from multiprocessing import Pipe

import numpy as np

from sim_mocks.config import WorldConfig
from sim_mocks.world import Backlog, WorldServer


def test_a_motion_waits_until_it_fits_and_a_longer_one_goes_alone():
    backlog = Backlog(limit=10)
    backlog.admit(6)
    admitted = threading.Event()
    t = threading.Thread(target=lambda: (backlog.admit(6), admitted.set()))
    t.start()
    assert not admitted.wait(0.2)  # 6 + 6 > 10: it waits for the world
    backlog.done(6)
    assert admitted.wait(5)
    t.join()
    backlog.done(6)
    backlog.admit(25)  # longer than the limit, into an empty backlog: admitted alone
    assert backlog.pending == 25


def _server_without_simulator(limit: int) -> WorldServer:
    """The world's transport (handler, FIFO, backlog) without its Taichi simulator."""
    server = object.__new__(WorldServer)
    server.config = WorldConfig(max_backlog_steps=limit)
    server.fifo = queue.Queue()
    server.backlog = Backlog(limit)
    return server


def test_a_lagging_world_stops_reading_the_stream_and_loses_no_motion():
    server = _server_without_simulator(limit=20)
    robot_end, world_end = Pipe()
    handler = threading.Thread(target=server._handle, args=(world_end,), daemon=True)
    handler.start()
    motions = [np.full((5, 4, 4), float(i)) for i in range(10)]  # 50 steps of motion, 5 per message
    sender = threading.Thread(target=lambda: [robot_end.send(("motion", m)) for m in motions], daemon=True)
    sender.start()
    deadline = time.monotonic() + 5
    while server.backlog.pending < 20 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)  # the stream is held: nothing more is admitted while the world does not simulate
    assert server.backlog.pending == 20 and server.fifo.qsize() == 4
    received = []
    while len(received) < len(motions):  # the world simulates, one message at a time
        kind, poses = server.fifo.get(timeout=5)
        assert kind == "motion"
        received.append(poses)
        server.backlog.done(len(poses))
    assert server.backlog.largest == 20
    assert [float(p[0, 0, 0]) for p in received] == list(range(10))  # all of them, in order
    sender.join(5)
    robot_end.send(("shutdown",))
    handler.join(5)
    robot_end.close()
