"""The "world": the soil the simulated robot digs and the simulated camera sees, in its own process.

A `celebi.sim` simulation that is *not* the optimiser's model (its TOML gives other material
parameters and particle sampling). It runs in a separate process so that neither its GIL-bound
Python nor its kernels stall the robot agent's 500 Hz loops, and so that the robot agent and the
camera agent, themselves separate processes, see one and the same soil.

The simulated robot streams the tool poses of the joint samples it executes (one per simulator
step, from forward kinematics); the world simulates them in order, as fast as it can (it may lag
behind the robot's real time). A request for the state (particles and the shovel's pose) is
answered once every motion sent before it has been simulated, so a capture after an execution
sees its result. Transport:
`multiprocessing.connection` on a loopback address (pickled numpy arrays), one handler thread
per connection feeding one FIFO that the main thread — the only one touching Taichi — drains.
The FIFO holds at most ``max_backlog_steps`` steps of motion (`Backlog`): beyond it a connection's
handler stops reading, and the robot that streams the motion waits for the world.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Client, Connection, Listener

import numpy as np

from celebi.sim.kinematics import controls_from_poses
from hw.errors import ConnectionLostError
from sim_mocks.config import WorldConfig

logger = logging.getLogger(__name__)
AUTHKEY = b"celebi-sim-world"


@dataclass(frozen=True)
class WorldState:
    """What the world shows a camera: particle positions (N, 3) and their lattice spacing (m), the
    control steps simulated so far, and the shovel's pose ``container_T_tool`` (4×4)."""

    particles: np.ndarray
    spacing_m: float
    steps: int
    container_T_tool: np.ndarray


class Backlog:
    """Control steps queued and not yet simulated, at most ``limit`` of them: `admit` waits until a
    motion fits (a motion longer than the limit waits for an empty backlog, then goes alone)."""

    def __init__(self, limit: int):
        self.limit, self.pending, self.largest = limit, 0, 0
        self._changed = threading.Condition()

    def admit(self, steps: int) -> None:
        with self._changed:
            self._changed.wait_for(lambda: self.pending == 0 or self.pending + steps <= self.limit)
            self.pending += steps
            self.largest = max(self.largest, self.pending)

    def done(self, steps: int) -> None:
        with self._changed:
            self.pending -= steps
            self._changed.notify_all()


def world_scene(config: WorldConfig):
    """The world's scene: the named scene with the config's overrides."""
    from celebi.sim import load_scene, with_overrides
    from celebi.sim.config import SCENES_DIR

    path = config.scene if config.scene.endswith(".toml") else SCENES_DIR / f"{config.scene}.toml"
    return with_overrides(load_scene(path), **config.scene_overrides)


class WorldServer:
    """Owns the simulator; serves motions and particle requests (run with `serve`)."""

    def __init__(self, config: WorldConfig, tool_pose: np.ndarray):

        from celebi.geometry import Pose
        from celebi.sim import Simulator

        self.config = config
        self.scene = world_scene(config)
        self.sim = Simulator(self.scene, arch=config.arch, precision=config.precision,
                             deterministic=config.deterministic)
        self.sim.reset(tool_pose=Pose.from_matrix(tool_pose))
        self.fifo: queue.Queue = queue.Queue()
        self.backlog = Backlog(config.max_backlog_steps)
        self.steps = 0

    def serve(self, parent: int) -> None:
        """Serve until a shutdown message, or until ``parent`` (the process that started the world,
        its pid taken when the world process started) has ended."""
        host, port = self.config.host_port
        with Listener((host, port), authkey=AUTHKEY) as listener:
            threading.Thread(target=self._accept, args=(listener,), daemon=True).start()
            threading.Thread(target=self._watch_parent, args=(parent,), daemon=True).start()
            print(f"world ready on {host}:{port}", flush=True)
            while True:  # the only thread that touches the simulator
                item = self.fifo.get()
                if item[0] == "motion":
                    self._simulate(item[1])
                    self.backlog.done(len(item[1]))
                elif item[0] == "state":
                    x, tool = self.sim.particles(), self.sim.tool_pose.matrix()
                    item[1].put(WorldState(x, self.scene.lattice_spacing, self.steps, tool))
                elif item[0] == "shutdown":
                    break

    def _simulate(self, poses: np.ndarray) -> None:
        start = self.sim.tool_pose.matrix()[None]
        controls = controls_from_poses(np.concatenate([start, poses]))
        self.sim.run(controls)
        self.steps += len(controls)

    def _accept(self, listener: Listener) -> None:
        while True:
            try:
                conn = listener.accept()
            except OSError:
                return
            threading.Thread(target=self._handle, args=(conn,), daemon=True).start()

    def _handle(self, conn: Connection) -> None:
        with conn:
            while True:
                try:
                    kind, *args = conn.recv()
                except (EOFError, OSError):
                    return
                if kind == "motion":
                    poses = np.asarray(args[0], dtype=float)
                    self.backlog.admit(len(poses))
                    self.fifo.put(("motion", poses))
                elif kind == "flush":  # every earlier motion of this connection is queued
                    conn.send(("flushed",))
                elif kind == "state":
                    slot: queue.Queue = queue.Queue(maxsize=1)
                    self.fifo.put(("state", slot))
                    conn.send(("state", slot.get()))
                elif kind == "shutdown":
                    self.fifo.put(("shutdown",))
                    return

    def _watch_parent(self, parent: int) -> None:
        """End with the process that started the world (also when it crashed)."""
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)


class WorldClient:
    """A connection to the world process."""

    def __init__(
        self, config: WorldConfig, timeout_s: float | None = None, process: subprocess.Popen | None = None
    ):
        """Connect, retrying until ``timeout_s`` (default: the start timeout) or until ``process``,
        the world process being waited for, has exited."""
        self.config = config
        deadline = time.monotonic() + (config.start_timeout_s if timeout_s is None else timeout_s)
        while True:
            try:
                self.conn = Client(config.host_port, authkey=AUTHKEY)
                break
            except (ConnectionRefusedError, FileNotFoundError, OSError) as e:
                if process is not None and process.poll() is not None:
                    raise ConnectionLostError(
                        f"the simulated world process exited with status {process.returncode} before it "
                        f"listened at {config.address} (its error is in this process's log)"
                    ) from None
                if time.monotonic() > deadline:
                    raise ConnectionLostError(
                        f"no simulated world answers at {config.address} ({e}); it is started by "
                        "`celebi-agent robot --sim`"
                    ) from None
                time.sleep(0.2)
        self._lock = threading.Lock()

    def send_motion(self, poses: np.ndarray) -> None:
        with self._lock:
            self.conn.send(("motion", np.asarray(poses, dtype=float)))

    def flush(self) -> None:
        with self._lock:
            self.conn.send(("flush",))
            self.conn.recv()

    def state(self) -> WorldState:
        """The soil and the shovel once every motion sent so far (by any client) is simulated."""
        with self._lock:
            try:
                self.conn.send(("state",))
                _, state = self.conn.recv()
            except (EOFError, OSError) as e:
                raise ConnectionLostError(
                    f"the simulated world at {self.config.address} went away: {e}"
                ) from e
        return state

    def shutdown(self) -> None:
        with self._lock:
            try:
                self.conn.send(("shutdown",))
            except OSError:
                pass

    def close(self) -> None:
        self.conn.close()


def spawn_world(config: WorldConfig, tool_pose: np.ndarray) -> subprocess.Popen:
    """Start the world process (it ends with its parent)."""
    args = [
        sys.executable,
        "-m",
        "sim_mocks.world_process",
        "--config-json",
        config.model_dump_json(),
        "--tool-pose",
        json.dumps(np.asarray(tool_pose, dtype=float).tolist()),
    ]
    return subprocess.Popen(args, stdin=subprocess.DEVNULL)
