"""The joint-state publisher's schedule (`agents.devices.realtime.Deadlines`) on a simulated clock, served by
one thread or by a primary and a standby."""

from __future__ import annotations

import threading

import pytest

from agents.devices import realtime


class FakeClock:
    """A schedule's clock and sleep, advanced by the test alone (the process-wide `time` functions are
    left to the other threads a test worker may still run)."""

    def __init__(self):
        self.now = 100.0
        self.sleeps: list[float] = []
        self.during_sleep = None  # what happens meanwhile, once (another thread's cycle)

    def perf_counter(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        until = self.now + s
        meanwhile, self.during_sleep = self.during_sleep, None
        if meanwhile is not None:
            meanwhile()
        self.now = max(self.now, until)


def in_thread(fn):
    """``fn()`` in a thread of its own (a thread of the publisher), to completion; its result."""
    out = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join()
    return out[0]


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


def deadlines(clock: FakeClock, period_s: float = 0.002) -> realtime.Deadlines:
    return realtime.Deadlines(period_s, clock=clock.perf_counter, sleep=clock.sleep)


def test_an_on_time_publisher_sleeps_to_each_absolute_deadline(clock):
    d = deadlines(clock)
    starts = []
    for _ in range(5):
        d.wait()
        starts.append(clock.now)
        clock.now += 0.0003  # the cycle's work
    assert starts == pytest.approx([100.002, 100.004, 100.006, 100.008, 100.010])
    assert d.cycles == 5 and d.missed == 0 and d.max_late_s == pytest.approx(0.0003)


def test_a_late_cycle_skips_the_deadlines_it_missed_instead_of_bursting(clock):
    d = deadlines(clock)
    d.wait()  # at 100.002
    clock.now += 0.0071  # a stall of 3.55 periods inside the cycle
    d.wait()  # deadline 100.004 is 5.1 ms past: 100.006 and 100.008 are past too, skipped
    assert clock.now == pytest.approx(100.0091) and d.missed == 2
    d.wait()  # the next one still ahead: 100.010, not three back-to-back catch-up cycles
    assert clock.now == pytest.approx(100.010)
    assert d.cycles == 3 and d.max_late_s == pytest.approx(0.0071)


def test_restart_starts_a_fresh_schedule_without_counting_the_pause(clock):
    d = deadlines(clock)
    d.wait()
    clock.now += 5.0  # e.g. a reconnect, after which the publisher restarts its clock
    d.restart()
    d.wait()
    assert d.missed == 0 and d.max_late_s == 0.0 and clock.now == pytest.approx(105.004)


def test_a_standby_serves_the_deadline_its_primary_slept_through_late_by_its_offset_only(clock):
    d = deadlines(clock)
    assert in_thread(d.wait) == 1  # the primary, on time at 100.002
    # the primary's CPU stalls: the standby wakes 0.5 ms after the next deadline and serves it
    assert in_thread(lambda: d.wait(0.0005)) == 2
    assert clock.now == pytest.approx(100.0045)
    assert d.cycles == 2 and d.missed == 0 and d.max_late_s == pytest.approx(0.0005)


def test_a_standby_leaves_a_deadline_its_primary_served_and_no_deadline_is_served_twice(clock):
    d = deadlines(clock)
    served = []
    # while the standby sleeps towards deadline 1 + 0.5 ms, the primary serves deadline 1 on time
    clock.during_sleep = lambda: served.append(in_thread(d.wait))
    assert in_thread(lambda: d.wait(0.0005)) is None
    assert served == [1] and d.cycles == 1
    assert in_thread(lambda: d.wait(0.0005)) == 2  # the next one, which no primary served
    assert d.cycles == 2 and d.missed == 0
