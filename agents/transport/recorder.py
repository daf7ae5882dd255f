"""Record a cell's traffic as a rosbag2 in MCAP storage (rosbags' Writer), the wire bytes unchanged.

Every topic key of the cell becomes a ROS 2 topic of its message type (`agents.transport.keys.KEYS`),
``robot/tf`` is written as ``/tf`` and the agents' fixed frames (queried from their
``tf_static`` queryables) as ``/tf_static``, so Foxglove or ``ros2 bag`` shows the robot's
flange and tool, the container and the camera's point cloud in one 3D view. Zenoh callbacks
only enqueue; one thread writes, so a slow disk never stalls the session.

A write that fails (a full disk, a removed folder) is never silent: the writer thread keeps
draining the queue, counts what it could not write, and `Recorder.stop` raises `RecordingError`
(exit code 8) naming the first error and the count, after closing what it can — so a command
that recorded never exits 0 with an incomplete bag. A process that is killed (SIGKILL, out of
memory) leaves the chunks it had completed: `agents.transport.bag_repair` makes them readable.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path

import zenoh
from rosbags.rosbag2 import StoragePlugin, Writer

from agents.transport import messages as m
from agents.transport.errors import RecordingError
from agents.transport.keys import KEYS, CellKeys, ros_topic

logger = logging.getLogger(__name__)
TF_TOPIC, TF_STATIC_TOPIC = "/tf", "/tf_static"
#: messages the writer may be behind before new ones are dropped (and the recording fails): ~20 s of
#: a cell's traffic at 500 Hz joint states — the memory a slow disk may take is bounded
MAX_QUEUED = 10_000


def bag_topic(prefix: str, suffix: str) -> str:
    return TF_TOPIC if suffix == "robot/tf" else ros_topic(prefix, suffix)


def publish_own(session: zenoh.Session, keys: CellKeys, suffix: str, msg, recorder: Recorder | None) -> None:
    """Publish a message this process made (the metrics of a measurement) to the other processes,
    and write it into this process's bag directly: a subscriber of the publishing session itself is
    not guaranteed its own put before the bag closes (it was lost under load)."""
    session.put(keys(suffix), m.serialize(msg), allowed_destination=zenoh.Locality.REMOTE)
    if recorder is not None:
        recorder.write(suffix, msg)


class Recorder:
    """``start()`` … ``stop()``: a bag at ``path`` (which must not exist) of everything under the prefix."""

    def __init__(self, session: zenoh.Session, keys: CellKeys, path: str | Path):
        self.session, self.keys, self.path = session, keys, Path(path)
        self._queue: queue.Queue = queue.Queue(maxsize=MAX_QUEUED)
        self.dropped = 0  # messages that arrived while the queue was full (the disk could not keep up)
        self._subs: list = []
        self._thread: threading.Thread | None = None
        self.counts: dict[str, int] = {}
        self.bytes_written = 0
        self.error: BaseException | None = None  # the first write that failed
        self.lost = 0  # messages not written since

    def start(self) -> Recorder:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        ts = m.typestore()
        self._conns = {}
        for suffix, spec in KEYS.items():
            if spec.kind == "topic":
                self._conns[suffix] = self._writer.add_connection(
                    bag_topic(self.keys.prefix, suffix), spec.msgtype, typestore=ts
                )
        self._conns["tf_static"] = self._writer.add_connection(
            TF_STATIC_TOPIC, m.T.TF_MESSAGE, typestore=ts
        )
        self._thread = threading.Thread(target=self._write_loop, daemon=True)
        self._thread.start()
        for suffix in self._conns:
            if suffix != "tf_static":
                self._subs.append(
                    self.session.declare_subscriber(
                        self.keys(suffix),
                        lambda s, suffix=suffix: self._enqueue(
                            (suffix, time.time_ns(), s.payload.to_bytes())),
                    )
                )
        self.record_static_frames()
        return self

    def record_static_frames(self) -> None:
        """Ask each agent for its fixed frames and write them on /tf_static (agents not up are skipped)."""
        for agent in ("robot", "camera"):
            for r in self.session.get(self.keys(f"{agent}/tf_static"), timeout=2.0):
                if r.ok is not None:
                    self._enqueue(("tf_static", time.time_ns(), r.ok.payload.to_bytes()))

    def write(self, suffix: str, msg) -> None:
        """Record a message that did not travel over Zenoh (e.g. computed by the recording process)."""
        self._enqueue((suffix, time.time_ns(), m.serialize(msg)))

    def _enqueue(self, item) -> None:
        """Never blocks a Zenoh thread: a message that finds the queue full is counted, and `stop`
        fails the recording naming the count."""
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def _write_loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            suffix, t_ns, data = item
            if self.error is not None:
                self.lost += 1
                continue
            try:
                self._writer.write(self._conns[suffix], t_ns, data)
            except Exception as e:  # e.g. OSError: no space left; reported by stop()
                logger.error("writing the bag %s failed: %s", self.path, e)
                self.error, self.lost = e, 1
                continue
            self.counts[suffix] = self.counts.get(suffix, 0) + 1
            self.bytes_written += len(data)

    def stop(self) -> Path:
        """Undeclare the subscribers, write what is queued, close the bag; `RecordingError` if any of
        it could not be written."""
        for s in self._subs:
            s.undeclare()
        self._subs = []
        try:
            self.record_static_frames()  # again: the camera knows its pose once it has captured
        finally:
            self._queue.put(None)
            if self._thread is not None:
                self._thread.join()
        try:
            self._writer.close()
        except Exception as e:
            self.error = self.error or e
            logger.error("closing the bag %s failed: %s", self.path, e)
        if self.error is not None:
            raise RecordingError(f"the bag {self.path} is incomplete: {type(self.error).__name__}: "
                                 f"{self.error}; {self.lost} message(s) were not written")
        if self.dropped:
            raise RecordingError(f"the bag {self.path} is incomplete: {self.dropped} message(s) arrived "
                                 f"while the writer was {MAX_QUEUED} behind (a disk too slow for the cell)")
        logger.info("recorded %s to %s", self.counts, self.path)
        return self.path

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
