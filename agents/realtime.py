"""Real-time scheduling for the robot agent's 500 Hz threads, where the OS allows it.

On a loaded machine a thread of the normal scheduler can wait tens of milliseconds for a CPU
(measured here: gaps of 80–140 ms in a bare 2 ms sleep loop at load 8, with other users'
processes in their own autogroups, so `nice` does not help across them); a SCHED_FIFO thread
preempts every normal one (the same loop: ≤ 7 ms). ur-rtde offers the same for its own threads
(``rt_priority``). It needs CAP_SYS_NICE or an rtprio limit; without it the agent warns once
and runs normally.

Real-time threads fork normal children (SCHED_RESET_ON_FORK): a process they spawn (the planning
worker, restarted after a crash) never inherits their priority.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path

logger = logging.getLogger(__name__)
_warned = threading.Event()


def make_current_thread_realtime(priority: int) -> bool:
    """SCHED_FIFO at ``priority`` (1–99) for the calling thread; False where it is off or refused."""
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
        os.sched_setscheduler(0, policy, os.sched_param(priority))  # 0: the calling thread
    except OSError as e:
        if not _warned.is_set():
            _warned.set()
            logger.warning(
                "no real-time priority for the 500 Hz threads (%s); they run on the normal scheduler and "
                "may see gaps on a loaded machine (grant CAP_SYS_NICE or an rtprio limit, or set "
                "realtime_priority = 0 to silence this)",
                e,
            )
        return False
    return True


def make_process_threads_realtime(priority: int) -> int:
    """SCHED_FIFO at ``priority`` for every thread of this process still on the normal scheduler
    (Zenoh's own threads, which Python did not start); returns how many it raised. Without
    SCHED_RESET_ON_FORK, so the threads they start inherit it. Threads it may not raise are left."""
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return 0
    raised = 0
    for task in Path("/proc/self/task").iterdir():
        tid = int(task.name)
        try:
            if os.sched_getscheduler(tid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) == os.SCHED_OTHER:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
                raised += 1
        except OSError:  # the thread ended meanwhile, or no privilege
            continue
    return raised


class Deadlines:
    """A periodic schedule on absolute deadlines ``t0 + k·period`` (`time.perf_counter`).

    `wait` sleeps until the next deadline still ahead. A cycle that starts more than a period late
    skips the deadlines already past (counted in ``missed``) instead of making them up in a burst:
    a state stream should carry the latest state on time, not old ones late. ``max_late_s`` is the
    largest lateness against a deadline, of a cycle's start or of the end of its work (measured
    when the next `wait` begins) — the publisher's own account of the gaps a subscriber may see.
    """

    def __init__(self, period_s: float):
        self.period_s = period_s
        self.cycles = self.missed = 0
        self.max_late_s = 0.0
        self.restart()

    def wait(self) -> None:
        """Until the next deadline still ahead; the lateness of the last cycle and this one is accounted."""
        if self._k:
            self.max_late_s = max(self.max_late_s, time.perf_counter() - self._deadline)
        self._k += 1
        self._deadline = self._t0 + self._k * self.period_s
        ahead = self._deadline - time.perf_counter()
        if ahead > 0:
            time.sleep(ahead)
        late = time.perf_counter() - self._deadline
        self.cycles += 1
        self.max_late_s = max(self.max_late_s, late)
        if late >= self.period_s:  # the next deadlines are past too: skip them
            skipped = int(late // self.period_s)
            self._k += skipped
            self.missed += skipped

    def restart(self) -> None:
        """Deadlines from now on (after a pause that is no lateness, e.g. a reconnect)."""
        self._t0, self._k, self._deadline = time.perf_counter(), 0, 0.0
