"""The robot and camera agents as separate processes over real Zenoh on loopback (see conftest.py).

Run: ``.venv/bin/python -m pytest tests/agents/test_agents.py -q -p no:xdist``. The tests share one
pair of agents; the last one shuts the robot agent down while it moves.
"""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from agents.bench import UNSAFE_PATH, realtime_threads
from agents.devices.config import CameraClearConfig
from agents.sim_cell import free_port
from agents.transport import messages as m
from agents.transport.errors import AgentReplyError, ExecutionError, RequestRefusedError
from agents.transport.zenoh_config import LEASE_MS, ZenohSettings
from celebi.cell import load_cell
from celebi.geometry import Pose, Waypoint, WaypointPath
from celebi.perception import HeightMapGrid, default_grid
from celebi.tasks.task import Task
from hw.config import HardwareConfig
from hw.kinematics import CellKinematics, load_model

ACK = m.msg_class("celebi_msgs/msg/ExecuteAck")
RESULT = m.msg_class("celebi_msgs/msg/ExecuteResult")
LONG_LEVEL_THETA = [0.0, -1.0, 0.0, 1.0]  # the level skill's longest stroke: ~10 s with its approach


WAIT_S = 30.0  # generous, bounded waits for events on a loaded machine
# A short move over the container, the tool's tip 4 cm above the soil: the shovel's top (0.17 m) stays
# inside the height maps' z band (≤ 0.2 m)
OVER_THE_SOIL = WaypointPath(
    "waypoints",
    (Waypoint(Pose((0.10, 0.06, 0.09)), "above"), Waypoint(Pose((0.12, 0.06, 0.09)), "over the soil")),
    0.05,
    0.5,
    0.01,
)


def _cli(*args, timeout_s: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "agents.cli", *args], capture_output=True, text=True, timeout=timeout_s
    )


def _q(client) -> np.ndarray:
    return np.asarray(client.robot_status().q)


class Listener:
    """Decoded messages of one topic of the cell, on a session of its own; `until` waits for an event.

    The subscription is known to the robot agent before the constructor returns: a status query
    on the same session follows the declaration over the same link, and its reply comes back only
    after the agent has processed both (no sleep-and-hope before sending a request).
    """

    def __init__(self, cell, suffix: str, msgtype: str):
        self.items: list = []
        self._changed = threading.Condition()
        self._session = zenoh.open(cell.settings.build())
        self._sub = self._session.declare_subscriber(f"{cell.prefix}/{suffix}", self._on)
        self._msgtype = msgtype
        assert list(self._session.get(f"{cell.prefix}/robot/status", timeout=WAIT_S)), "no robot agent"

    def _on(self, sample) -> None:
        msg = m.deserialize(sample.payload.to_bytes(), self._msgtype)
        with self._changed:
            self.items.append(msg)
            self._changed.notify_all()

    def until(self, done, what: str, timeout_s: float = WAIT_S) -> list:
        """The messages so far, once ``done(messages)`` holds; fails after ``timeout_s`` naming ``what``."""
        with self._changed:
            if not self._changed.wait_for(lambda: done(self.items), timeout=timeout_s):
                raise AssertionError(f"no {what} within {timeout_s:.0f} s; got {len(self.items)} messages")
            return list(self.items)

    def close(self) -> None:
        self._sub.undeclare()
        self._session.close()

    def __enter__(self) -> Listener:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _results(cell) -> Listener:
    return Listener(cell, "robot/result", "celebi_msgs/msg/ExecuteResult")


def _progress(cell) -> Listener:
    return Listener(cell, "robot/progress", "celebi_msgs/msg/ExecuteProgress")


def _result_of(request_id: str):
    return lambda items: any(r.request_id == request_id for r in items)


def _progress_of(request_id: str):
    return lambda items: any(p.request_id == request_id for p in items)


def test_plain_zenoh_session_discovers_agents_and_reads_joint_states(agent_cell):
    """A session that knows nothing of Celebi: liveliness query, then plain ROS 2 CDR joint states."""
    ts = get_typestore(Stores.ROS2_HUMBLE)  # the standard types only, no celebi_msgs
    conf = zenoh.Config.from_json5(
        json.dumps(
            {
                "mode": "peer",
                "connect": {"endpoints": list(agent_cell.endpoints.values())},
                "listen": {"endpoints": []},
                "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            }
        )
    )
    with zenoh.open(conf) as session:
        deadline = time.monotonic() + WAIT_S
        alive: set[str] = set()
        while time.monotonic() < deadline and len(alive) < 2:
            alive = {str(r.ok.key_expr) for r in session.liveliness().get("celebi/**", timeout=1.0) if r.ok}
        assert {f"{agent_cell.prefix}/agents/robot", f"{agent_cell.prefix}/agents/camera"} <= alive
        msgs: list[bytes] = []
        enough = threading.Event()

        def on_joint_state(sample) -> None:
            msgs.append(sample.payload.to_bytes())
            if len(msgs) >= 200:
                enough.set()

        sub = session.declare_subscriber(f"{agent_cell.prefix}/robot/joint_states", on_joint_state)
        assert enough.wait(WAIT_S), f"only {len(msgs)} joint states in {WAIT_S:.0f} s"
        sub.undeclare()
    js = ts.deserialize_cdr(msgs[-1], "sensor_msgs/msg/JointState")
    assert list(js.name)[0] == "shoulder_pan_joint" and js.position.shape == (6,)
    assert js.velocity.shape == (6,) and np.all(np.isfinite(js.position))


def test_every_thread_of_the_robot_agent_runs_real_time_zenohs_too(agent_cell):
    """Zenoh's own threads of the agent (started by Zenoh, some only once a peer connects) are raised to
    SCHED_FIFO as well: the publisher's put waits on them. Skipped where the OS grants no real-time."""
    pid = agent_cell.procs["robot"].pid
    if realtime_threads(pid) == 0:
        pytest.skip("no real-time scheduling here (CAP_SYS_NICE or an rtprio limit)")
    with agent_cell.client():  # a peer connected: Zenoh's link threads exist
        deadline = time.monotonic() + WAIT_S
        while (total := len(list(Path(f"/proc/{pid}/task").iterdir()))) != realtime_threads(pid):
            assert time.monotonic() < deadline, f"{realtime_threads(pid)} of {total} threads real-time"
            time.sleep(0.2)


def test_execute_and_measure_records_a_bag_that_reads_back(agent_cell, tmp_path):
    """`celebi-agent execute` end to end: exit 0, a report, and a bag both readers decode."""
    out, bag = tmp_path / "report", tmp_path / "bag"
    args = ("--task", "excavate-1", "--theta=0,-0.5,0,0,0", "--record", str(bag), "--out", str(out))
    proc = _cli("execute", *args, *agent_cell.cli_args())
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["execution"]["samples_sent"] == summary["execution"]["n_samples"] > 0
    assert (out / "heights.png").stat().st_size > 0
    task = Task.load("excavate-1")
    heights = np.load(out / "heights.npy")
    assert heights.shape == task.grid.shape
    # the demonstration Θ* of excavate-1 on a world with other friction and sampling: a real but small gap
    assert 0.0 < summary["loss_m"] < 0.006
    features = json.loads((out / "features.json").read_text())
    assert features["measured"]["found"] and features["measured"]["depth_m"] > 0.008
    # the soil beside the pit is the untouched surface (5 cm plus the settling)
    assert abs(float(np.median(heights[-6:])) - 0.05) < 0.006

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with AnyReader([bag], default_typestore=ts) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        counts: dict[str, int] = {}
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            assert msg.__msgtype__ == conn.msgtype
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    p = agent_cell.prefix
    for topic in (
        f"/{p}/robot/joint_states",
        f"/{p}/robot/request",
        f"/{p}/robot/trajectory",
        f"/{p}/robot/progress",
        f"/{p}/robot/result",
        f"/{p}/camera/points",
        f"/{p}/camera/height_map",
        f"/{p}/measure/metrics",
        "/tf",
        "/tf_static",
    ):
        assert counts.get(topic, 0) > 0, f"{topic} missing from the bag: {counts}"
    assert topics["/tf"] == "tf2_msgs/msg/TFMessage"
    assert counts[f"/{p}/robot/result"] == 2  # the skill, then the move out of the camera's view
    assert heights.max() < 0.09, "the measurement sees the shovel"  # its top is ≥ 0.13 m over the soil

    # mcap's own reader with the ROS 2 decoder of mcap-ros2-support: it parses the message definitions
    # stored in the bag's schemas, independently of rosbags
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    mcap_file = next(bag.glob("*.mcap"))
    seen, results = 0, {}
    with open(mcap_file, "rb") as f:
        for schema, channel, _, decoded in make_reader(
            f, decoder_factories=[DecoderFactory()]
        ).iter_decoded_messages():
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            assert type(decoded).__name__ == schema.name.rsplit("/", 1)[-1]
            if schema.name == "celebi_msgs/msg/ExecuteResult":
                results[decoded.request_id] = decoded
            seen += 1
    assert seen == sum(counts.values())
    skill_result = results.pop(summary["execution"]["request_id"])
    assert skill_result.samples_sent == summary["execution"]["samples_sent"]
    (clear_result,) = results.values()
    assert clear_result.status == RESULT.STATUS_COMPLETED and clear_result.samples_sent > 0


@pytest.mark.slow  # ~1.5 min: the execution, then a soil fit from its bag (the model's kernels compile)
def test_a_bare_skill_is_measured_against_the_surface_before_it_without_a_loss(agent_cell, tmp_path):
    """`celebi-agent execute --skill excavate` with the default cell: no task, so no target and no loss;
    its bag read back as an execution, and `celebi-agent calibrate soil` fitting the world's soil from
    it into a calibration file."""
    out, bag = tmp_path / "report", tmp_path / "bag"
    args = ("execute", "--skill", "excavate", "--theta=0,-0.5,0,0,0", "--out", str(out), "--record", str(bag))
    proc = _cli(*args, *agent_cell.cli_args())
    assert proc.returncode == 0, proc.stderr
    assert "no target" in proc.stdout and "no loss" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["task"] is None and summary["loss_m"] is None and "no loss" in summary["loss_note"]
    assert summary["execution"]["samples_sent"] == summary["execution"]["n_samples"] > 0
    features = json.loads((out / "features.json").read_text())
    before, after = np.load(out / "before.npy"), np.load(out / "heights.npy")
    assert features["target"] is None and features["reference_m"] == pytest.approx(float(np.mean(before)))
    assert features["measured"]["found"] and features["measured"]["depth_m"] > 0.008
    assert np.max(before - after) > 0.008 and (out / "heights.png").stat().st_size > 0
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("measure/metrics")]
        (msg,) = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
    assert np.isnan(msg.loss_m) and msg.task == "" and len(msg.target_features.names) == 0
    extra = dict(zip(msg.names, msg.values, strict=True))
    assert extra["reference_m"] == pytest.approx(features["reference_m"])
    # the same bag as an execution for soil identification: the maps the client got, the path it dug
    from agents.recorded_executions import executions_from_bag
    from celebi.skills import default_skill_config, make_skill

    (execution,) = executions_from_bag(bag, default_grid(), dt_s=0.01)
    np.testing.assert_allclose(execution.heights_before, before, atol=1e-6)
    np.testing.assert_allclose(execution.heights_after, after, atol=1e-6)
    path = make_skill(default_skill_config("excavate")).waypoints(np.array([0, -0.5, 0, 0, 0.0])).poses
    start, end = execution.tool_poses[0], execution.tool_poses[-1]
    assert np.linalg.norm(start[:3, 3] - path[0].position) < 0.003   # from the skill's first waypoint …
    assert np.linalg.norm(end[:3, 3] - path[-1].position) < 0.003    # … to its last, as executed
    duration = execution.steps * execution.dt_s
    assert 0.5 * summary["execution"]["duration_s"] < duration <= summary["execution"]["duration_s"] + 0.05

    # the soil from that bag: a 1-particle-per-cell model scene, the friction angle (world 34°, model 30°)
    import tomli_w
    from typer.testing import CliRunner

    from agents.cli import app
    from celebi.config_io import deep_merge, read_toml
    from celebi.sim.config import SCENES_DIR

    scene = tmp_path / "coarse.toml"
    scene.write_text(tomli_w.dumps(deep_merge(read_toml(SCENES_DIR / "default.toml", "scene"),
                                              {"soil": {"particles_per_cell": 1}})))
    file = tmp_path / "calibrated.toml"
    args = ["calibrate", "soil", "--bags", str(bag), "--scene", str(scene), "--file", str(file),
            "--parameters", "friction_angle_deg", "--profile-points", "3", "--samplings", "1",
            "--deterministic"]
    fitted = CliRunner().invoke(app, [*args, "--iterations", "3", "--out", str(tmp_path / "soil")])
    result = json.loads((tmp_path / "soil" / "result.json").read_text())
    phi = result["values"]["friction_angle_deg"]
    assert abs(phi - 34.0) < 4.0 - 1.0 and result["loss_fit_m"] < result["loss_start_m"]  # toward the world's
    assert (tmp_path / "soil" / "profiles.png").stat().st_size > 0
    # whether one execution passes the checks depends on its loss noise: written with its record, or
    # refused naming a check with nothing written (the checks themselves: tests/identify/test_identify.py)
    if fitted.exit_code == 0:
        cell = load_cell(file)
        assert cell.soil.friction_angle_deg == pytest.approx(phi) and cell.calibration["soil"].views == 1
    else:
        assert fitted.exit_code == 1 and "check '" in fitted.output, fitted.output
        assert not file.exists()
    for bad, words in (
        (("--skill", "excavate", "--task", "excavate-1"), "either --task"),
        (("--skill", "dig"), "'excavate' or 'level'"),
        (("--task", "excavate-1", "--cell", "default"), "--cell goes with --skill"),
    ):
        proc = _cli("execute", *bad, "--theta=0,0,0,0,0", *agent_cell.cli_args(), timeout_s=120)
        assert proc.returncode == 2 and words in proc.stderr, proc.stderr


def test_a_capture_sees_the_shovel_over_the_soil_and_measure_clears_the_view_first(agent_cell):
    """A bare capture with the tool over the container sees the shovel, as a real camera would;
    `measure` (what execute and the loop do) first moves it to the camera-clear pose."""
    grid = default_grid()
    with agent_cell.client() as client:
        client.execute(client.request(path=OVER_THE_SOIL))
        seen = client.capture(grid).heights
        shovel = load_cell().shovel
        assert seen.max() > 0.09 + 0.8 * shovel.blade_length  # the top of the shovel, not soil
        clear = client.measure(grid).heights
        assert clear.max() < 0.09  # the soil (5 cm) and nothing above it
        assert np.sum(np.abs(clear - seen) > 0.01) >= 20  # what the shovel hid
        hardware = HardwareConfig()
        kin = CellKinematics(load_model(shovel.flange_T_tool), hardware.cell.container.base_T_container)
        tool = kin.container_T_tool(_q(client))
        parked = CameraClearConfig().pose
        np.testing.assert_allclose(tool[:3, 3], parked.position, atol=1e-6)


def test_bad_theta_is_refused_and_the_robot_does_not_move(agent_cell):
    with agent_cell.client() as client:
        q0 = _q(client)
        for theta, words in (
            ([1.5, 0, 0, 0, 0], "theta_move must lie in [-1, 1], got 1.5"),
            ([0, float("nan"), 0, 0, 0], "must be finite"),
            ([0, 0, 0], "takes 5 parameters"),
        ):
            req = client.request("excavate", theta)
            with _results(agent_cell) as listener:
                with pytest.raises(RequestRefusedError) as e:
                    client.submit(req)
                results = listener.until(_result_of(req.request_id), "refused result")
            assert e.value.ack.refusal == ACK.REFUSAL_INVALID and words in e.value.ack.reason
            assert [(r.request_id, r.status) for r in results] == [(req.request_id, RESULT.STATUS_REFUSED)]
        bad_version = client.request("excavate", np.zeros(5))
        bad_version.version = 99
        with pytest.raises(RequestRefusedError, match="version 99 is not supported"):
            client.submit(bad_version)
        np.testing.assert_array_equal(_q(client), q0)


def test_a_skill_unlike_the_robots_is_executed_along_its_own_path_never_the_robots_rebuild(agent_cell):
    """A task's skill configured unlike the robot's packaged one (faster, as the CPU profile's, within
    the robot's Cartesian limits): by name and Θ with its digest the robot refuses it (its own skill
    would dig another path) and does not move; sent as the skill's own path (`skill_request`, what
    execute and the loop send) the robot plans exactly that path — the timing the model predicted."""
    from celebi.skills import default_skill_config, make_skill
    from hw import plan_skill

    packaged = default_skill_config("excavate")
    fast_motion = packaged.motion.replace(translational_speed_mps=0.2, rotational_speed_radps=1.5)
    fast, default = (make_skill(c, load_cell()) for c in (packaged.replace(motion=fast_motion), packaged))
    theta = np.zeros(fast.n_params)
    assert fast.digest() != default.digest()
    with agent_cell.client() as client:
        q0 = _q(client)
        with pytest.raises(RequestRefusedError) as e:
            client.submit(client.request(fast.name, theta, fast.param_names, digest=fast.digest()))
        assert e.value.ack.refusal == ACK.REFUSAL_INVALID and "config_digest" in e.value.ack.reason
        np.testing.assert_array_equal(_q(client), q0)
        ack, result = client.execute(client.skill_request(fast, theta))
    assert result.status == RESULT.STATUS_COMPLETED
    hardware = HardwareConfig()
    own, rebuilt = (plan_skill(s.waypoints(theta), hardware).report.simulated_duration_s
                    for s in (fast, default))
    assert ack.simulated_duration_s == pytest.approx(own, abs=1e-6)
    assert own < 0.7 * rebuilt


def test_a_wildcard_or_foreign_client_key_is_refused_and_the_robot_does_not_move(agent_cell):
    """The dead-man switch watches one client's token: a key that is a wildcard (it would match any
    live client, so the motion would run with nothing watching it) or another cell's is refused."""
    with agent_cell.client() as client:
        q0 = _q(client)
        for key in (f"{agent_cell.prefix}/clients/*", f"{agent_cell.prefix}/clients/**",
                    f"{agent_cell.prefix}/clients/$*", f"{agent_cell.prefix}/clients/a/b", "other/clients/x"):
            req = client.request(path=OVER_THE_SOIL)
            req.client_key = key
            with pytest.raises(RequestRefusedError) as e:
                client.submit(req)
            assert e.value.ack.refusal == ACK.REFUSAL_INVALID and "no wildcard" in e.value.ack.reason, key
        np.testing.assert_array_equal(_q(client), q0)


def test_unsafe_path_is_refused_with_the_violation_and_the_robot_does_not_move(agent_cell):
    """Explicit waypoints that drive the blade through the container's back wall."""
    with agent_cell.client() as client:
        q0 = _q(client)
        with pytest.raises(RequestRefusedError) as e:
            client.submit(client.request(path=UNSAFE_PATH))
        assert e.value.ack.refusal == ACK.REFUSAL_UNSAFE
        assert e.value.ack.violations and any("wall" in v for v in e.value.ack.violations)
        assert e.value.exit_code == 5
        np.testing.assert_array_equal(_q(client), q0)


def test_a_dry_run_plans_checks_and_publishes_the_trajectory_and_nothing_moves(agent_cell):
    """A plan-only request (`celebi-agent execute --dry-run`): the robot plans the path, runs the
    execution's own safety check and publishes the trajectory, and its result is STATUS_PLANNED
    with no sample sent; an unsafe one is refused with its violations. The arm never moves."""
    from agents.devices.requests import PLAN_ONLY_REASON
    from celebi.skills import default_skill_config, make_skill

    skill = make_skill(default_skill_config("excavate"))
    plans = Listener(agent_cell, "robot/trajectory", m.T.JOINT_TRAJECTORY)
    with agent_cell.client() as client, plans, _progress(agent_cell) as progress:
        q0 = _q(client)
        ack, result = client.execute(client.skill_request(skill, np.zeros(5), plan_only=True))
        assert ack.accepted and ack.reason == PLAN_ONLY_REASON and ack.n_samples > 1000
        assert result.status == RESULT.STATUS_PLANNED and result.samples_sent == 0
        assert result.n_samples == ack.n_samples and result.planned_duration_s == ack.planned_duration_s
        (plan,) = plans.until(lambda items: len(items) == 1, "the planned trajectory")
        assert len(plan.points) == ack.n_samples
        with pytest.raises(RequestRefusedError) as e:
            client.submit(client.request(path=UNSAFE_PATH, plan_only=True))
        assert e.value.ack.refusal == ACK.REFUSAL_UNSAFE and e.value.ack.violations
        np.testing.assert_array_equal(_q(client), q0)
        assert not [p for p in progress.items if p.request_id == ack.request_id]  # no sample was sent
        ack, result = client.execute(client.request(path=OVER_THE_SOIL))  # the robot is free again
        assert result.status == RESULT.STATUS_COMPLETED


def test_a_second_request_while_busy_is_refused_and_stop_ends_the_first(agent_cell):
    with agent_cell.client() as client, _progress(agent_cell) as progress:
        first = client.request("level", LONG_LEVEL_THETA)
        ack = client.submit(first)
        assert ack.accepted and ack.planned_duration_s > 3.0
        with pytest.raises(RequestRefusedError) as e:
            client.submit(client.request("excavate", np.zeros(5)))
        assert e.value.ack.refusal == ACK.REFUSAL_BUSY and first.request_id in e.value.ack.reason
        assert e.value.exit_code == 4
        progress.until(_progress_of(first.request_id), "progress of the first request")  # it moves
        status = client.stop(first.request_id)
        with pytest.raises(ExecutionError) as done:
            client.wait_result(first.request_id, timeout_s=WAIT_S)
        result = done.value.result
        assert result.status == RESULT.STATUS_ABORTED and 0 < result.samples_sent < result.n_samples
        assert status.request_id in ("", first.request_id)
        # the result comes once the arm has decelerated: from then on it rests where it stopped
        with Listener(agent_cell, "robot/joint_states", "sensor_msgs/msg/JointState") as joints:
            states = joints.until(lambda items: len(items) >= 100, "100 joint states")
        np.testing.assert_allclose([s.position for s in states], [result.final_q] * len(states), atol=1e-12)
        np.testing.assert_array_equal([s.velocity for s in states], np.zeros((len(states), 6)))


def test_requests_that_would_cost_too_much_are_refused_before_any_work(agent_cell):
    """A path far longer than the guard allows is refused from its length and speeds before it is
    planned (a 360 s motion used to take 10 s and 1.5 GB of the planner first); too many waypoints,
    an oversized payload and a capture grid too large are refused too, each naming its bound, and
    the robot does not move."""
    import time as _time

    slow = WaypointPath("slow", OVER_THE_SOIL.waypoints, 0.0002, 0.002, OVER_THE_SOIL.dt_s)
    with agent_cell.client() as client:
        q0 = _q(client)
        t0 = _time.monotonic()
        with pytest.raises(RequestRefusedError) as e:
            client.submit(client.request(path=slow))
        assert _time.monotonic() - t0 < 5.0
        assert e.value.ack.refusal == ACK.REFUSAL_UNSAFE and "refused before planning" in e.value.ack.reason
        many = WaypointPath("many", OVER_THE_SOIL.waypoints * 600, 0.05, 0.5, OVER_THE_SOIL.dt_s)
        with pytest.raises(RequestRefusedError, match=r"(1200|over the 1000)"):
            client.submit(client.request(path=many))
        huge = client.request(path=OVER_THE_SOIL)
        huge.waypoint_stages = ["x" * 1000] * 300 + list(huge.waypoint_stages)
        with pytest.raises(RequestRefusedError, match=r"bytes, over the 262144"):
            client.submit(huge)
        with pytest.raises(AgentReplyError, match=r"nx, ny in \[1, 4096\]"):
            client.capture(HeightMapGrid((0.0, 0.0), 0.005, (5000, 10)))
        np.testing.assert_array_equal(_q(client), q0)


def test_a_reserved_robot_moves_only_for_its_owner_and_anyone_may_stop_it(agent_cell):
    """While one client holds the robot (its skill → clear → capture), another client's execute is
    refused naming the owner and nothing moves; a stop from that other client still stops the
    owner's motion (a stop is safety) and says who asked; released, the robot takes the other's
    requests again; an owner whose token goes releases it."""
    with agent_cell.client() as owner, agent_cell.client() as other, _progress(agent_cell) as progress:
        q0 = _q(other)
        with owner.reserved(lease_s=30.0):
            assert other.robot_status().owner == owner.token_key
            with pytest.raises(AgentReplyError, match=f"reserved by {owner.token_key}"):
                other.reserve()
            with pytest.raises(RequestRefusedError) as e:
                other.submit(other.request(path=OVER_THE_SOIL))
            assert e.value.ack.refusal == ACK.REFUSAL_BUSY and owner.token_key in e.value.ack.reason
            np.testing.assert_array_equal(_q(other), q0)
            mine = owner.request("level", LONG_LEVEL_THETA)
            assert owner.submit(mine).accepted
            progress.until(_progress_of(mine.request_id), "the owner's motion")
            other.stop(reason="the other client saw a person near the cell")
            with pytest.raises(ExecutionError) as stopped:
                owner.wait_result(mine.request_id, timeout_s=WAIT_S)
            assert stopped.value.result.status == RESULT.STATUS_ABORTED
            assert f"(by {other.token_key})" in stopped.value.result.reason
        assert other.robot_status().owner == ""
        ack, result = other.execute(other.request(path=OVER_THE_SOIL))  # released: the other may move it
        assert result.status == RESULT.STATUS_COMPLETED
    with agent_cell.client() as short_lived:
        assert short_lived.reserve(lease_s=60.0).owner == short_lived.token_key
    with agent_cell.client() as next_client:
        deadline = time.monotonic() + WAIT_S
        while next_client.robot_status().owner and time.monotonic() < deadline:
            time.sleep(0.1)
        assert next_client.robot_status().owner == ""  # its token went: the reservation with it
        with pytest.raises(AgentReplyError, match=r"lease_s must lie in \[0.5, 600\] s"):
            next_client.reserve(lease_s=0.0)


def test_a_renewed_reservation_outlasts_its_lease_while_its_owner_sends_nothing(agent_cell):
    """The loop holds the cell across a whole run, its model's optimisation included (minutes with no
    request): `reserved(renew=True)` keeps both agents its own past the lease; without it the
    reservation runs out within the lease."""
    lease = 1.0
    with agent_cell.client() as owner, agent_cell.client() as other:
        with owner.reserved(lease_s=lease):
            time.sleep(1.5 * lease)
            assert other.robot_status().owner == ""  # ran out: nothing renewed it
        with owner.reserved(lease_s=lease, renew=True):
            time.sleep(2.5 * lease)
            assert other.robot_status().owner == owner.token_key
            for agent in ("robot", "camera"):
                with pytest.raises(AgentReplyError, match=f"reserved by {owner.token_key}"):
                    other.reserve(agent=agent)
        assert other.robot_status().owner == ""  # released at the block's end


CLIENT_SCRIPT = """
import sys
from agents.transport.client import CelebiClient
from agents.transport.zenoh_config import ZenohSettings
with CelebiClient(ZenohSettings(connect=tuple(sys.argv[2:4])), sys.argv[1]) as c:  # closed on an error:
    ack = c.submit(c.request("level", [0.0, -1.0, 0.0, 1.0]))  # an open session hangs the exit
    print(ack.request_id, flush=True)
    sys.stdin.read()  # until the test ends it
"""


@contextlib.contextmanager
def _client_process(cell, tmp_path):
    """CLIENT_SCRIPT in its own process, its request accepted and moving: yields (process, request id)."""
    script = tmp_path / "client.py"
    script.write_text(CLIENT_SCRIPT)
    with _progress(cell) as progress:
        proc = subprocess.Popen(
            [sys.executable, str(script), cell.prefix, *cell.endpoints.values()],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            request_id = proc.stdout.readline().strip()
            assert request_id, "the client script failed before its request was accepted"
            progress.until(_progress_of(request_id), "progress of the client's request")
            yield proc, request_id
        finally:
            proc.kill()
            proc.wait()


def test_the_robot_stops_when_its_client_freezes(agent_cell, tmp_path):
    """A frozen client (SIGSTOP: its process and socket stay, it just says nothing) is dropped by its
    link lease (`agents.transport.zenoh_config.LEASE_MS`, 5 s); its liveliness token goes and the robot stops.
    A killed client is noticed at once, when the OS closes its socket."""
    with _results(agent_cell) as results, _client_process(agent_cell, tmp_path) as (proc, request_id):
        proc.send_signal(signal.SIGSTOP)
        got = results.until(_result_of(request_id), "the result")
    mine = [r for r in got if r.request_id == request_id]
    assert len(mine) == 1, f"expected one result for {request_id}, got {mine}"
    assert mine[0].status == RESULT.STATUS_ABORTED and "vanished" in mine[0].reason
    assert mine[0].samples_sent < mine[0].n_samples


def test_a_client_that_stalls_for_less_than_the_lease_keeps_its_motion(agent_cell, tmp_path):
    """A client process that does not run for 3 s (what a loaded machine does to normal processes; the
    former 2 s lease dropped it, and the robot stopped a motion whose client was only slow) stays
    linked: neither end drops the link, and the motion (~10 s) completes."""
    stall_s = 3.0
    assert stall_s < LEASE_MS / 1000.0 - 1.0
    with _results(agent_cell) as results, _client_process(agent_cell, tmp_path) as (proc, request_id):
        proc.send_signal(signal.SIGSTOP)
        time.sleep(stall_s)
        proc.send_signal(signal.SIGCONT)
        got = results.until(_result_of(request_id), "the result")
    (mine,) = [r for r in got if r.request_id == request_id]
    assert mine.status == RESULT.STATUS_COMPLETED, mine.reason
    assert mine.samples_sent == mine.n_samples


def test_missing_agent_gives_exit_code_3(agent_cell, tmp_path):
    nobody = ("--prefix", "celebi/nobody-here", "-e", agent_cell.endpoints["robot"], "--wait-s", "1")
    proc = _cli("execute", "--task", "excavate-1", "--theta=0,0,0,0,0", *nobody, "--out", str(tmp_path / "r"))
    assert proc.returncode == 3, proc.stderr
    assert "no camera, robot agent under celebi/nobody-here" in proc.stderr


class ClientTokens:
    """The liveliness events of the cell's client tokens, seen by a session that a client connects to
    directly (its endpoint: ``endpoint``), so the client's link to it is a link like its agents'."""

    def __init__(self, cell):
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.events: list[tuple[float, str, str]] = []  # (time.monotonic(), PUT or DELETE, key)
        self._changed = threading.Condition()
        settings = ZenohSettings(listen=(self.endpoint,), connect=())
        self._session = zenoh.open(settings.build())
        self._sub = self._session.liveliness().declare_subscriber(f"{cell.prefix}/clients/**", self._on)

    def _on(self, sample) -> None:
        with self._changed:
            kind = "PUT" if sample.kind == zenoh.SampleKind.PUT else "DELETE"
            self.events.append((time.monotonic(), kind, str(sample.key_expr)))
            self._changed.notify_all()

    def until_gone(self, timeout_s: float = WAIT_S) -> list[tuple[float, str, str]]:
        """The events so far, once a token went (or after ``timeout_s``)."""
        with self._changed:
            self._changed.wait_for(lambda: any(k == "DELETE" for _, k, _ in self.events), timeout=timeout_s)
            return list(self.events)

    def close(self) -> None:
        self._sub.undeclare()
        self._session.close()


@pytest.mark.slow  # ~2 min: one gradient step of the model, both predictions, an execution and captures
def test_the_loop_runs_one_round_and_restarts_the_model_from_the_measurement(agent_cell, tmp_path):
    """One round end to end; the model computes in its own process, so the loop's client never drops off
    Zenoh while it compiles and runs Taichi kernels (its liveliness token comes once and goes once)."""
    from agents.loop import PhaseConfig, load_loop_config, run_loop

    config = load_loop_config().replace(
        method="rmsprop-0.1", excavate=PhaseConfig(iterations=1), level_rounds=0,
    )
    # the coarser model (1 particle per cell, half the packaged model's time, and one sampling of the
    # measured soil, predicted — however high its floor — and refitted: this test is about the loop's
    # process and records, not its accuracy; the batch of samplings and a reading grown to its floor:
    # tests/agents/test_loop_model.py, test_loop_learns.py), refitted after its one round too
    identify = config.identify.replace(iterations=2, after_last_round=True, samplings=1,
                                       gradient_samplings=None)
    config = config.replace(identify=identify,
                            model=config.model.replace(scene_overrides={"soil": {"particles_per_cell": 1}},
                                                       deterministic=True, samplings=1,
                                                       max_samplings=1))
    tokens = ClientTokens(agent_cell)
    try:
        settings = ZenohSettings(connect=(*agent_cell.settings.connect, tokens.endpoint))
        said: list[tuple[float, str]] = []
        report = run_loop(
            settings, agent_cell.prefix, "excavate-1", 1, config, out=tmp_path / "loop",
            echo=lambda line: said.append((time.monotonic(), line)),
        )
        events = tokens.until_gone()
    finally:
        tokens.close()
    timeline = sorted([*said, *((t, f"token {kind} {key}") for t, kind, key in events)])
    said_when = "\n".join(f"{t:.1f} {x}" for t, x in timeline)
    assert [kind for _, kind, _ in events] == ["PUT", "DELETE"], said_when
    assert events[0][2] == events[1][2]
    summary = json.loads((report / "loop.json").read_text())
    (rnd,) = summary["rounds"]
    assert rnd["execution"]["samples_sent"] == rnd["execution"]["n_samples"]
    for key in (
        "measured_loss",
        "predicted_loss_ideal",
        "predicted_loss_planned",
        "prediction_error_ideal_m",
        "prediction_error_planned_m",
        "prediction_floor_ideal_m",
        "prediction_floor_planned_m",
    ):
        assert 0.0 < rnd[key] < 0.01, f"{key} = {rnd[key]}"
    assert rnd["prediction_samplings_ideal"] == rnd["prediction_samplings_planned"] == 1  # K fixed at 1
    assert summary["model_particles"] > 1000 and len(rnd["optimised_losses"]) == 1
    measured = np.load(report / "round-1-excavate" / "measured.npy")
    initial = np.load(report / "measured_initial.npy")
    assert np.max(initial - measured) > 0.008  # the robot dug: a pit the camera saw
    assert (report / "round-1-excavate" / "heights.png").exists() and (report / "loss.png").exists()
    assert any((report / "round-1-excavate" / "bag").glob("*.mcap"))
    # the model's soil refitted to the round's execution, read from its bag
    fit = json.loads((report / "round-1-excavate" / "identification.json").read_text())
    assert set(rnd["identified"]) == set(config.identify.parameters) == set(fit["values"])
    assert rnd["identification"]["loss_fit_m"] <= rnd["identification"]["loss_start_m"]
    assert fit["executions"][0]["name"] == "round-1" and len(fit["iterations"]) == 2


def test_sigint_while_moving_stops_the_robot_then_the_agent_exits_cleanly(agent_cell):
    """Last: shuts the shared robot agent down."""
    with agent_cell.client() as client, _results(agent_cell) as results, _progress(agent_cell) as progress:
        req = client.request("level", LONG_LEVEL_THETA)
        client.submit(req)
        progress.until(_progress_of(req.request_id), "progress")
        code = agent_cell.stop("robot")  # SIGINT, then waits for the process to exit
        got = results.until(_result_of(req.request_id), "the result")
        assert code == 0
        assert not {"robot"} <= client.agents(timeout_s=1.0)
    (result,) = [r for r in got if r.request_id == req.request_id]
    assert result.status == RESULT.STATUS_ABORTED and "shutting down" in result.reason
    log = Path(agent_cell.folder / "robot.log").read_text()
    assert "closed" in log
