"""UR5e ur-rtde driver against a faithful fake of ur-rtde: servo timing, faults, missing SDK.

Run one: python -m pytest tests/hw/test_hw_ur5e_driver.py -k protective
"""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import pytest

from celebi.geometry import Pose
from hw.errors import (
    ConnectionLostError,
    DeviceAlreadyConnectedError,
    DeviceNotConnectedError,
    HardwareError,
    MissingDriverError,
    ProtectiveStopError,
)
from hw.protocols import ExecutionStatus
from hw.trajectory import JointTrajectory
from hw.ur5e import UR5e, UR5eConfig

DT = 0.002


def _ramp(q0, n: int = 100, amplitude: float = 0.01) -> JointTrajectory:
    s = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, n))
    return JointTrajectory(np.asarray(q0) + amplitude * s[:, None] * np.ones(6), DT)


@pytest.fixture
def robot(ur_controller):
    r = UR5e(UR5eConfig(host="192.168.56.101"))
    r.connect()
    yield r
    r.close()


def test_missing_sdk_names_the_package_and_extra(monkeypatch):
    for name in ("rtde_control", "rtde_receive", "dashboard_client"):
        monkeypatch.setitem(sys.modules, name, None)  # makes `import name` raise ImportError
    with pytest.raises(MissingDriverError, match=r"ur-rtde.*pip install 'celebi\[ur\]'"):
        UR5e(UR5eConfig(host="10.0.0.2")).connect()


def test_connect_sets_tcp_and_payload_and_close_releases_everything(ur_controller):
    tcp = Pose((0.0, 0.0, 0.18), (np.pi, 0.0, 0.0))
    r = UR5e(UR5eConfig(host="h", tcp=tcp, payload=(0.35, (0.0, 0.0, 0.11))))
    r.connect()
    assert r.is_connected and ur_controller.tcp == pytest.approx([0, 0, 0.18, np.pi, 0, 0])
    assert ur_controller.payload == (0.35, [0.0, 0.0, 0.11])
    with pytest.raises(DeviceAlreadyConnectedError):
        r.connect()
    r.close()
    r.close()  # twice is fine
    assert not r.is_connected
    assert {"control.disconnect", "receive.disconnect", "dashboard.disconnect", "stopScript"} <= set(
        ur_controller.names()
    )
    with pytest.raises(DeviceNotConnectedError):
        r.joint_positions()


def test_unreachable_robot_gives_a_connection_error_naming_the_host(ur_controller):
    ur_controller.reachable = False
    r = UR5e(UR5eConfig(host="192.168.56.250"))
    with pytest.raises(ConnectionError, match=r"192\.168\.56\.250.*Remote Control"):
        r.connect()
    assert not r.is_connected


def test_servo_loop_streams_every_sample_at_the_control_period(robot, ur_controller):
    traj = _ramp(ur_controller.q, n=150)
    seen = []
    result = robot.execute(traj, progress=lambda p: seen.append(p.sample_index))
    assert result.status is ExecutionStatus.COMPLETED and result.samples_sent == 149
    np.testing.assert_allclose(ur_controller.servo_q, traj.q[1:])
    assert all(args == (0.0, 0.0, DT, 0.1, 300.0) for args in ur_controller.servo_args)
    # One cycle per sample: ur-rtde's initPeriod / servoJ / waitPeriod pattern, then servoStop.
    names = [n for n in ur_controller.names() if n in ("initPeriod", "servoJ", "waitPeriod", "servoStop")]
    assert names == ["initPeriod", "servoJ", "waitPeriod"] * 149 + ["servoStop"]
    cycle_starts = np.array([t for name, t in ur_controller.calls if name == "initPeriod"])
    assert np.diff(cycle_starts).min() >= DT * (1 - 1e-6), "a cycle started before the previous one ended"
    assert np.median(np.diff(ur_controller.servo_times)) == pytest.approx(DT, rel=0.15)
    span = ur_controller.servo_times[-1] - ur_controller.servo_times[0]
    assert 0.99 * 148 * DT <= span <= 1.5 * 148 * DT
    assert seen == list(range(1, 150))
    np.testing.assert_allclose(robot.joint_positions(), traj.q[-1])


def test_joint_velocities_are_the_controllers_measured_ones(robot, ur_controller):
    traj = _ramp(ur_controller.q, n=60, amplitude=0.02)
    seen = {}
    robot.execute(traj, progress=lambda p: seen.setdefault(p.sample_index, robot.joint_velocities()))
    for k in (10, 30, 50):  # the fake controller measures the servo steps over their period
        np.testing.assert_allclose(seen[k], (traj.q[k] - traj.q[k - 1]) / DT, rtol=1e-9)
    np.testing.assert_array_equal(robot.joint_velocities(), np.zeros(6))  # at rest after servoStop
    robot.close()
    with pytest.raises(DeviceNotConnectedError):
        robot.joint_velocities()


def test_overrunning_cycles_are_counted(robot, ur_controller):
    slow = {10, 11, 40}
    result = robot.execute(
        _ramp(ur_controller.q, n=60), progress=lambda p: time.sleep(0.004) if p.sample_index in slow else None
    )
    assert result.status is ExecutionStatus.COMPLETED
    assert len(slow) <= result.late_cycles <= len(slow) + 10  # a loaded CI machine may add a few


def test_abort_decelerates_with_servo_stop(robot, ur_controller):
    abort = threading.Event()
    traj = _ramp(ur_controller.q, n=200)
    result = robot.execute(
        traj, progress=lambda p: abort.set() if p.sample_index == 20 else None, abort=abort
    )
    assert result.status is ExecutionStatus.ABORTED and result.samples_sent == 20
    assert len(ur_controller.servo_q) == 20 and ur_controller.names()[-1] == "servoStop"


def test_stop_from_another_thread_ends_the_stream(robot, ur_controller):
    traj = _ramp(ur_controller.q, n=2000)  # 4 s if not stopped
    timer = threading.Timer(0.05, robot.stop)
    timer.start()
    result = robot.execute(traj)
    timer.join()
    assert result.status is ExecutionStatus.ABORTED and result.samples_sent < 500


def test_close_from_another_thread_stops_the_stream_before_disconnecting(robot, ur_controller):
    traj = _ramp(ur_controller.q, n=2000)
    done = {}
    worker = threading.Thread(target=lambda: done.setdefault("result", robot.execute(traj)))
    worker.start()
    deadline = time.monotonic() + 2.0
    while len(ur_controller.servo_q) < 20 and time.monotonic() < deadline:
        time.sleep(0.001)
    robot.close()
    worker.join(timeout=2.0)
    assert done["result"].status is ExecutionStatus.ABORTED
    names = ur_controller.names()
    assert names.index("servoStop") < names.index("control.disconnect")
    assert "servoJ" not in names[names.index("control.disconnect") :]


def test_protective_stop_mid_stream_stops_sending_and_raises(robot, ur_controller):
    ur_controller.protective_stop_after_servo = 30
    with pytest.raises(ProtectiveStopError, match="protective stop at sample 30"):
        robot.execute(_ramp(ur_controller.q, n=200))
    assert len(ur_controller.servo_q) == 30, "no sample may be sent after the protective stop"
    assert robot.status().protective_stop and not robot.status().ready


def test_execute_refuses_to_start_in_protective_stop(robot, ur_controller):
    ur_controller.trigger_protective_stop()
    with pytest.raises(ProtectiveStopError, match="before the motion"):
        robot.execute(_ramp(ur_controller.q))
    assert ur_controller.servo_q == []


def test_unlock_protective_stop_waits_for_ur_five_seconds_then_reuploads(robot, ur_controller, monkeypatch):
    ur_controller.protective_stop_after_servo = 5
    with pytest.raises(ProtectiveStopError):
        robot.execute(_ramp(ur_controller.q))
    clock = {"t": ur_controller.protective_stop_time}
    slept = []
    test_thread = threading.current_thread()
    real_sleep, real_monotonic = time.sleep, time.monotonic

    # simulated time for this thread only: another thread (a fake controller's watchdog) keeps real time
    def fake_sleep(s):
        if threading.current_thread() is not test_thread:
            return real_sleep(s)
        slept.append(s)
        clock["t"] += s

    def fake_monotonic():
        return clock["t"] if threading.current_thread() is test_thread else real_monotonic()

    import fakes.ur_rtde as fake_module

    import hw.ur5e.ur5e as driver

    monkeypatch.setattr(driver.time, "monotonic", fake_monotonic)
    monkeypatch.setattr(driver.time, "sleep", fake_sleep)
    assert fake_module.time is driver.time  # the fake controller shares the patched clock
    robot.unlock_protective_stop()
    assert slept and sum(slept) == pytest.approx(5.0, abs=0.01)
    assert not ur_controller.protective_stop and ur_controller.program_running
    assert ur_controller.names()[-3:] == ["closeSafetyPopup", "unlockProtectiveStop", "reuploadScript"]


def test_lost_connection_mid_stream_raises(robot, ur_controller):
    ur_controller.disconnect_after_servo = 10
    with pytest.raises(ConnectionLostError, match="sample 10"):
        robot.execute(_ramp(ur_controller.q, n=100))
    assert len(ur_controller.servo_q) == 10
    assert not robot.is_connected and not robot.status().connected
    robot.close()  # closing after a lost link must not raise


def test_refused_servo_command_raises_hardware_error(robot, ur_controller):
    ur_controller.program_running = False  # e.g. the script was stopped from the pendant
    with pytest.raises(HardwareError, match="servoJ refused"):
        robot.execute(_ramp(ur_controller.q))


def test_trajectory_must_start_at_the_robot_and_match_the_servo_rate(robot, ur_controller):
    with pytest.raises(ValueError, match="starts .* rad from the current configuration"):
        robot.execute(_ramp(np.asarray(ur_controller.q) + 0.1))
    with pytest.raises(ValueError, match="must equal the servo period"):
        robot.execute(JointTrajectory(_ramp(ur_controller.q).q, 0.008))
    assert ur_controller.servo_q == []


def test_movej_path_mode_sends_a_subsampled_path(ur_controller):
    r = UR5e(UR5eConfig(host="h", motion="movej", movej_waypoint_spacing_s=0.02))
    r.connect()
    traj = _ramp(ur_controller.q, n=101)
    result = r.execute(traj)
    assert result.status is ExecutionStatus.COMPLETED
    assert ur_controller.move_path is None, "the asynchronous move must have finished"
    path = np.array(ur_controller.last_move_path)
    assert path.shape == (10, 9)  # every 10th sample of 101: [q1..q6, speed, acceleration, blend]
    np.testing.assert_allclose(path[:, :6], traj.q[10::10])
    assert path[-1, 8] == 0.0 and np.all(path[:, 6] > 0) and np.all(path[:, 7] > 0)
    np.testing.assert_allclose(r.joint_positions(), traj.q[-1])
    assert "moveJ" in ur_controller.names()
    r.close()


def test_the_watchdog_is_armed_on_connect_and_kept_alive_while_idle_and_while_streaming(robot, ur_controller):
    """ur-rtde's watchdog at the configured 10 Hz: an idle driver keeps the control script running
    (its thread kicks), and the stream kicks every cycle."""
    assert "setWatchdog" in ur_controller.names() and ur_controller.watchdog_period_s == pytest.approx(0.1)
    time.sleep(0.5)  # five watchdog periods idle
    assert ur_controller.program_running and ur_controller.watchdog_tripped_at is None
    before = ur_controller.kicks
    result = robot.execute(_ramp(ur_controller.q, n=100))
    assert result.status is ExecutionStatus.COMPLETED
    assert ur_controller.kicks - before >= 99  # one per streamed sample at least


def test_a_hung_agent_makes_the_controller_stop_the_robot(robot, ur_controller):
    """The agent's loop hangs mid-stream (its progress callback blocks for 0.5 s, five watchdog
    periods): nobody kicks the watchdog — the idle kicker stays out of a running stream — so the
    controller stops the control script; the stream then finds the script gone and fails."""
    hung = {30}
    traj = _ramp(ur_controller.q, n=300)
    with pytest.raises((HardwareError, ProtectiveStopError)):
        robot.execute(traj, progress=lambda p: time.sleep(0.5) if p.sample_index in hung else None)
    assert ur_controller.watchdog_tripped_at is not None and not ur_controller.program_running
    assert len(ur_controller.servo_q) == 30  # no sample reached the controller after the hang
    assert "watchdog stopped the control script" in ur_controller.names()
