"""Real-time scheduling for the robot agent's 500 Hz threads, where the OS allows it.

On a loaded machine a thread of the normal scheduler can wait tens of milliseconds for a CPU
(measured here: gaps of 80–140 ms in a bare 2 ms sleep loop at load 8, with other users'
processes in their own autogroups, so `nice` does not help across them); a SCHED_FIFO thread
preempts every normal one (the same loop: ≤ 7 ms). ur-rtde offers the same for its own threads
(``rt_priority``). It needs CAP_SYS_NICE or an rtprio limit; without it the agent warns once
and runs normally.

Real-time threads fork normal children (SCHED_RESET_ON_FORK): a process they spawn (the planning
worker, restarted after a crash) never inherits their priority.

Even SCHED_FIFO cannot help when the CPU itself is gone: on a virtual machine the host deschedules
a virtual CPU now and then (measured on this 2-core one: a bare SCHED_FIFO 500 Hz loop alone in its
process woke ~6 ms late about once a second, 3–10 missed deadlines per 10 s, at load 1 and load 4
alike; perf sched showed the timer wake late with the CPU "running" one task throughout). A
sleeping thread wakes on its own CPU, so `Deadlines` can be served by a primary and a standby
thread pinned to another CPU (`standby_cpus`): the standby wakes a little after each deadline and
serves the ones its primary slept through (the same loop as a pinned pair: 0.2 ms largest lateness
beside a single thread's 5.5 ms in the same 20 s).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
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
    """A periodic schedule on absolute deadlines ``t0 + k·period`` (`time.perf_counter`), served by one
    thread or by several (a primary and standbys, see `standby_cpus`).

    `wait` sleeps until the next deadline not yet served, plus the caller's ``offset_s``, and claims
    it: it returns the deadline's index k when the caller is to do that cycle's work, None when
    another thread has claimed it meanwhile (a standby woken after its primary). A cycle claimed
    more than a period late skips the deadlines already past (counted in ``missed``) instead of
    making them up in a burst: a state stream should carry the latest state on time, not old ones
    late. ``max_late_s`` is the largest
    lateness against a deadline, of a cycle's claim or of the end of its work (measured when its
    thread next calls `wait`) — the publisher's own account of the gaps a subscriber may see.

    ``clock`` and ``sleep`` are the schedule's own time source (a simulated clock in tests, so that no
    other thread's use of the process-wide `time` functions can move it).
    """

    def __init__(
        self,
        period_s: float,
        *,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.period_s = period_s
        self._clock, self._sleep = clock, sleep
        self.cycles = self.missed = 0
        self.max_late_s = 0.0
        self._lock = threading.Lock()
        self._mine = threading.local()  # the deadline this thread claimed last, until its work is done
        self._epoch = 0
        self.restart()

    def wait(self, offset_s: float = 0.0) -> int | None:
        """Sleep until the next deadline not yet served (+ ``offset_s``); its index if this call claims it."""
        with self._lock:
            claimed = getattr(self._mine, "deadline", None)
            if claimed is not None:
                self.max_late_s = max(self.max_late_s, self._clock() - claimed)
                self._mine.deadline = None
            epoch, k = self._epoch, self._served + 1
            deadline = self._t0 + k * self.period_s
        ahead = deadline + offset_s - self._clock()
        if ahead > 0:
            self._sleep(ahead)
        with self._lock:
            if epoch != self._epoch or k <= self._served:
                return None  # restarted meanwhile, or another thread served it
            late = self._clock() - deadline
            self.cycles += 1
            self._served = k
            self.max_late_s = max(self.max_late_s, late)
            if late >= self.period_s:  # the next deadlines are past too: skip them
                skipped = int(late // self.period_s)
                self._served += skipped
                self.missed += skipped
            self._mine.deadline = deadline
            return k

    def restart(self) -> None:
        """Deadlines from now on (after a pause that is no lateness, e.g. a reconnect)."""
        with self._lock:
            self._t0, self._served = self._clock(), 0
            self._epoch += 1
            self._mine = threading.local()


def standby_cpus(n: int = 2) -> list[int | None]:
    """CPUs for a real-time loop served by up to ``n`` threads, one pinned to each (the first is the
    primary): a virtual machine's host preempts one virtual CPU at a time for milliseconds (measured
    here: ~6 ms stalls about once a second in a bare SCHED_FIFO loop), and a sleeping thread wakes on
    the CPU it slept on, so a standby on another CPU serves the deadline meanwhile. ``[None]`` (one
    thread, not pinned) where the process may use a single CPU."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return list(cpus[:n]) if len(cpus) > 1 else [None]


def pin_current_thread(cpu: int | None) -> None:
    """Run the calling thread on ``cpu`` only (None: leave it)."""
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})  # 0: the calling thread
