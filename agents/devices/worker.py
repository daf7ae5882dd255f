"""Heavy Python off a process's GIL: one spawned worker process holding one object, called over a pipe.

Two processes need it. The robot agent plans in one (its 500 Hz threads need the GIL within a
fraction of their period), and the loop's client runs its model in one (a Taichi compile or
kernel holds the GIL for seconds, and a process that holds it longer than Zenoh's link lease
loses its links). The worker is spawned, not forked (a fork would copy the parent's Zenoh
threads); it builds its object from a picklable factory and arguments, answers ``(method, args)``
calls one at a time, and ends when the pipe closes — when the parent closes it, or when the
parent dies and the OS closes its end — and, between two calls or during a long one, as soon as
its parent process has gone (a watch thread). The calling thread pickles the call and unpickles
the answer itself (no helper threads in the caller, unlike `ProcessPoolExecutor`: a helper thread
preempted while it holds the GIL stalls a real-time one); while it waits it holds no GIL. An
exception raised in the worker is raised in the caller (as a `RuntimeError` naming it if it does
not pickle); a worker that died is a `WorkerDiedError`.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import pickle
import signal
import threading
from collections.abc import Callable
from multiprocessing.connection import Connection

from agents.transport.errors import WorkerDiedError, WorkerTimeoutError

logger = logging.getLogger(__name__)


def watch_parent(parent: int, then: Callable[[], None], stop: threading.Event | None = None) -> None:
    """Call ``then`` once the process ``parent`` is no longer this process's parent (it ended);
    return without calling it when ``stop`` is set first."""
    stop = stop or threading.Event()
    while os.getppid() == parent:
        if stop.wait(0.5):
            return
    then()


def _portable(e: BaseException) -> BaseException:
    """``e`` if it survives pickling (its type and fields reach the caller), else a RuntimeError naming it."""
    try:
        pickle.loads(pickle.dumps(e))
        return e
    except Exception:
        return RuntimeError(f"{type(e).__name__}: {e}")


def _serve(conn: Connection, parent: int, nice: int | None, factory: Callable, args: tuple) -> None:
    """The worker process: ``factory(*args)``, then its methods' answers until the pipe closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # its owner shuts it down (a Ctrl-C reaches both)
    if nice is not None:
        os.nice(max(0, nice - os.nice(0)))
    threading.Thread(target=watch_parent, args=(parent, lambda: os._exit(0)), daemon=True).start()
    try:
        target = factory(*args)
    except Exception as e:
        conn.send(("error", _portable(e)))
        return
    conn.send(("ready", None))
    while True:
        try:
            method, margs = conn.recv()
        except (EOFError, OSError):
            return
        try:
            answer = ("ok", getattr(target, method)(*margs))
        except Exception as e:
            answer = ("error", _portable(e))
        try:
            conn.send(answer)
        except (BrokenPipeError, OSError):
            return


class WorkerProcess:
    """One spawned worker holding ``factory(*args)`` (``start`` … ``close``, or ``with``); ``nice``: the
    worker's niceness (absolute; None: its parent's), so a worker that computes for minutes leaves the
    CPU to its parent, whose Zenoh threads must keep its links alive."""

    nice: int | None = None

    def __init__(self, name: str, factory: Callable, *args):
        self.name = name
        self._target = (factory, args)
        self._lock = threading.Lock()  # one call at a time on the pipe
        self._conn: Connection | None = None
        self._proc = None
        self._ready = False

    def start(self, wait: bool = True) -> WorkerProcess:
        """Start the worker; with ``wait``, return once its object is built (else the first call waits)."""
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve, args=(child, os.getpid(), self.nice, *self._target), name=self.name, daemon=True
        )
        self._proc.start()
        child.close()
        self._ready = False
        if wait:
            with self._lock:
                self._wait_ready()
        return self

    def _wait_ready(self) -> None:
        if not self._ready:
            kind, value = self._receive()
            if kind == "error":
                raise value
            self._ready = True

    def _receive(self):
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            self._proc.join(timeout=5)  # it closed its end as it died: its status follows
            status = self._proc.exitcode
            raise WorkerDiedError(f"the {self.name} process died (exit status {status})") from None

    def call(self, method: str, *args, timeout_s: float | None = None):
        """``method(*args)`` of the worker's object, computed in the worker; with ``timeout_s`` a call
        that takes longer kills the worker (`WorkerTimeoutError`; `restart` brings a new one)."""
        with self._lock:
            if self._conn is None:
                raise WorkerDiedError(f"the {self.name} process is not running")
            self._wait_ready()
            try:
                self._conn.send((method, args))
            except OSError:
                pass  # it died: the receive says so
            if timeout_s is not None and not self._conn.poll(timeout_s):
                self._proc.kill()
                self._close()
                raise WorkerTimeoutError(f"the {self.name} process took over {timeout_s:g} s for {method}: "
                                         "killed")
            kind, value = self._receive()
        if kind == "error":
            raise value
        return value

    def restart(self) -> None:
        with self._lock:
            self._close()
        self.start()

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def close(self, timeout_s: float = 10.0) -> None:
        with self._lock:
            self._close(timeout_s)

    def _close(self, timeout_s: float = 10.0) -> None:
        if self._conn is not None:
            self._conn.close()  # the worker's next recv ends it
            self._conn = None
        if self._proc is not None:
            self._proc.join(timeout=timeout_s)
            if self._proc.is_alive():  # busy in a long call: it would finish it first
                self._proc.kill()
                self._proc.join()
            self._proc = None

    def __enter__(self) -> WorkerProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
