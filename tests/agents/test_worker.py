"""The worker process of `agents.devices.worker` (the robot agent's planner and the loop's model run in one).

Run: ``.venv/bin/python -m pytest tests/agents/test_worker.py -q -p no:xdist``.
"""

from __future__ import annotations

import importlib
import signal
import subprocess
import sys

import psutil
import pytest

from agents.devices.worker import WorkerProcess
from agents.transport.errors import WorkerDiedError

# A parent that starts a worker, has it sleep for a minute in a call, and waits to be killed.
PARENT = """
import importlib, sys, threading
from agents.devices.worker import WorkerProcess
w = WorkerProcess("test-worker", importlib.import_module, "time").start()
threading.Thread(target=w.call, args=("sleep", 60.0), daemon=True).start()
print(w.pid, flush=True)
sys.stdin.read()
"""


def test_calls_run_in_the_worker_and_its_errors_reach_the_caller_with_their_type():
    with WorkerProcess("test-worker", dict, {"a": 1}) as worker:
        assert worker.call("get", "a") == 1
        worker.call("update", {"b": 2})
        assert worker.call("copy") == {"a": 1, "b": 2}  # the state lives in the worker
        with pytest.raises(KeyError, match="missing"):
            worker.call("__getitem__", "missing")
        assert worker.call("pop", "b") == 2  # still serving after an error


def test_a_worker_that_dies_in_a_call_is_a_worker_died_error_naming_its_exit_status():
    worker = WorkerProcess("test-worker", importlib.import_module, "os").start()
    try:
        with pytest.raises(WorkerDiedError, match=r"test-worker process died \(exit status 3\)"):
            worker.call("_exit", 3)
    finally:
        worker.close()


def test_the_worker_ends_with_its_parent_even_in_the_middle_of_a_long_call():
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        worker = psutil.Process(int(parent.stdout.readline()))
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        psutil.wait_procs([worker], timeout=10)  # its call has 60 s to go: the parent watch ends it
        assert not worker.is_running() or worker.status() == psutil.STATUS_ZOMBIE
    finally:
        parent.kill()


def test_a_call_over_its_timeout_kills_the_worker_and_a_restart_serves_again():
    import time

    from agents.transport.errors import WorkerTimeoutError

    worker = WorkerProcess("test-worker", importlib.import_module, "time").start()
    try:
        pid = worker.pid
        t0 = time.monotonic()
        with pytest.raises(WorkerTimeoutError, match=r"took over 0.5 s for sleep: killed"):
            worker.call("sleep", 30.0, timeout_s=0.5)
        assert time.monotonic() - t0 < 10.0  # cut off, not waited for
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
        with pytest.raises(WorkerDiedError, match="not running"):
            worker.call("time")
        worker.restart()
        assert worker.call("sleep", 0.0, timeout_s=10.0) is None
    finally:
        worker.close()
