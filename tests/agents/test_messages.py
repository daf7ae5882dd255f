"""Messages, keys and the protocol page, without agents (fast)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from agents.transport import messages as m
from agents.transport.keys import KEYS, CellKeys
from celebi.errors import ConfigError

PROTOCOL = Path(__file__).parents[2] / "docs" / "protocol.md"


def test_every_celebi_message_round_trips_through_cdr_and_checks_its_version():
    ts = m.typestore()
    names = sorted(p.stem for p in m.MSG_DIR.glob("*.msg"))
    assert {"ExecuteRequest", "ExecuteAck", "ExecuteResult", "Capture", "Features", "Metrics"} <= set(names)
    for name in names:
        assert f"celebi_msgs/msg/{name}" in ts.types
    f = m.make(
        m.T.FEATURES,
        kind="excavate",
        names=["depth_m", "start_m"],
        values=np.array([0.02, np.nan]),
        flag_names=["found"],
        flags=np.array([True]),
    )
    back = m.deserialize(m.serialize(f), m.T.FEATURES)
    assert m.features_dict(back) == {"depth_m": 0.02, "start_m": None, "found": True}
    status = m.make(
        m.T.ROBOT_STATUS,
        header=m.header("base"),
        agent="a",
        connected=True,
        ready=True,
        executing=False,
        protective_stop=False,
        emergency_stop=False,
        request_id="",
        q=np.zeros(6),
        detail="",
    )
    status.version = 7
    with pytest.raises(m.MessageError, match="version 7 is not supported"):
        m.deserialize(m.serialize(status), m.T.ROBOT_STATUS)
    with pytest.raises(m.MessageError, match="not a valid"):
        m.deserialize(b"\x00\x01\x00", m.T.EXECUTE_REQUEST)


def test_generating_the_codecs_of_a_type_generates_those_of_every_type_inside_it():
    ts = m.typestore()
    n = m.generate_codecs(["trajectory_msgs/msg/JointTrajectory", ""])
    # JointTrajectory, Header, Time, JointTrajectoryPoint, Duration: none left to compile on first use
    assert n == 5
    for name in ("trajectory_msgs/msg/JointTrajectoryPoint", "builtin_interfaces/msg/Duration"):
        assert name in ts.cache


def test_height_map_image_and_point_cloud_round_trip():
    h = np.arange(48 * 24, dtype=float).reshape(48, 24) * 1e-4
    img = m.height_image(h)
    assert (img.width, img.height, img.encoding) == (48, 24, "32FC1")
    np.testing.assert_allclose(
        m.image_heights(m.deserialize(m.serialize(img), "sensor_msgs/msg/Image")), h, rtol=1e-6
    )
    pts = np.random.default_rng(0).random((100, 3)).astype(np.float32)
    cloud = m.deserialize(m.serialize(m.point_cloud(pts, "camera")), "sensor_msgs/msg/PointCloud2")
    np.testing.assert_array_equal(m.cloud_points(cloud), pts)
    T = np.eye(4)
    T[:3, 3] = (0.1, 0.2, 0.3)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    np.testing.assert_allclose(m.pose_matrix(m.pose_msg(T)), T, atol=1e-12)


def test_keys_live_under_a_valid_prefix():
    keys = CellKeys("celebi/cell-2")
    assert keys("robot/joint_states") == "celebi/cell-2/robot/joint_states"
    for bad in ("celebi/*", "/celebi", "celebi/", "a b"):
        with pytest.raises(ConfigError, match="cell prefix"):
            CellKeys(bad)


def test_the_protocol_page_lists_every_key_and_message():
    text = PROTOCOL.read_text()
    for suffix, spec in KEYS.items():
        shown = suffix.replace("*", "<id>")
        assert f"`{shown}`" in text, f"docs/protocol.md lacks the key {shown}"
        for t in (spec.msgtype, spec.reply_type):
            assert not t or f"`{t}`" in text, f"docs/protocol.md lacks {t} of {suffix}"
    for p in m.MSG_DIR.glob("*.msg"):
        assert p.stem in text, f"docs/protocol.md lacks the message {p.stem}"


def test_every_message_type_is_named_in_one_table_that_the_typestore_knows():
    """`messages.T` names each type once: the types of keys.toml and every .msg file are in it, and
    each of its names is a type the typestore can build."""
    names = {v for k, v in vars(m.T).items() if k.isupper()}
    assert len(names) == len([k for k in vars(m.T) if k.isupper()])  # one name per type
    assert {t for spec in KEYS.values() for t in (spec.msgtype, spec.reply_type) if t} <= names
    assert {f"celebi_msgs/msg/{p.stem}" for p in m.MSG_DIR.glob("*.msg")} <= names
    for t in names:
        assert m.msg_class(t) is not None


def test_patched_cdr_templates_give_the_bytes_rosbags_writes():
    """The 500 Hz streams patch a template instead of serialising: byte for byte the same result."""
    from hw.ur5e_description import JOINT_NAMES

    joint_states = m.joint_state_template(list(JOINT_NAMES))
    flange = m.transform_template("base", "flange")
    rng = np.random.default_rng(0)
    for _ in range(50):
        t = float(rng.uniform(0, 2e9))
        q, qd = rng.normal(size=6), rng.normal(size=6)
        expected = m.make(
            "sensor_msgs/msg/JointState",
            header=m.header("base", t),
            name=list(JOINT_NAMES),
            position=q,
            velocity=qd,
            effort=np.zeros(0),
        )
        assert joint_states.encode(t, position=q, velocity=qd) == m.serialize(expected)
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        T[:3, 3] = rng.normal(size=3)
        p = m.pose_msg(T).orientation
        got = flange.encode(t, translation=T[:3, 3], rotation=[p.x, p.y, p.z, p.w])
        assert got == m.serialize(m.tf_message([m.transform_stamped("base", "flange", T, t)]))
    with pytest.raises(m.MessageError, match="position must have 6 values"):
        joint_states.encode(0.0, position=np.zeros(5))


def test_the_loop_offers_celebi_optimises_methods_and_defaults_to_the_causal_one():
    from agents.loop import load_loop_config
    from celebi.optim import COMPARISON, METHODS, method

    assert load_loop_config().method == "causal"
    for name in COMPARISON:
        assert load_loop_config().replace(method=name).method == method(name, COMPARISON).name
    with pytest.raises(ConfigError, match="method.*causal, rmsprop-0.1, rmsprop-0.01, cma-es"):
        load_loop_config().replace(method="adam")
    with pytest.raises(ConfigError, match="causal, rmsprop-0.1, rmsprop-0.01, cma-es"):
        method("causal+smoothed", COMPARISON)
    assert method("causal+smoothed").smoothed and "causal+smoothed" in METHODS


def test_the_demo_runs_its_own_loop_or_a_loop_toml_as_it_is(tmp_path):
    """`celebi-agent demo --loop-config FILE` runs the file's loop (its method, rounds of levelling, model),
    only the cell replaced by the calibration's; without it the demo's lighter loop."""
    from agents.demo import DEMO_METHOD, demo_loop_config
    from agents.loop import DEFAULT_LOOP_CONFIG

    own = demo_loop_config(cell="lab.toml")
    assert (own.method, own.excavate.iterations, own.level_rounds) == (DEMO_METHOD, 2, 1)
    assert own.cell == "lab.toml"
    file = tmp_path / "loop.toml"
    file.write_text(DEFAULT_LOOP_CONFIG.read_text().replace("level_rounds = 1 ", "level_rounds = 0 "))
    given = demo_loop_config(cell="lab.toml", loop_config=file)
    assert (given.method, given.excavate.iterations, given.level_rounds) == ("causal", 3, 0)
    assert given.cell == "lab.toml"
    assert given.model.scene_overrides == own.model.scene_overrides  # the file's model, the packaged one here
    assert demo_loop_config(method="cma-es", loop_config=file).method == "cma-es"


def test_a_loop_toml_lists_only_what_differs_from_the_packaged_one(tmp_path):
    """A ``[model]`` table of its own keeps the packaged model's sampling (2 per cell), not the scene's."""
    from agents.loop import load_loop_config

    file = tmp_path / "loop.toml"
    file.write_text('method = "rmsprop-0.1"\n[model]\nsamplings = 2\n[identify]\nenabled = false\n')
    packaged, given = load_loop_config(), load_loop_config(file)
    assert (given.method, given.model.samplings, given.identify.enabled) == ("rmsprop-0.1", 2, False)
    model_soil = {"soil": {"particles_per_cell": 2}}
    assert given.model.scene_overrides == packaged.model.scene_overrides == model_soil
    assert given.identify.parameters == packaged.identify.parameters and given.causal == packaged.causal
    file.write_text("[model]\nsamplings = 0\n")
    with pytest.raises(ConfigError, match=r"model\.samplings.*(>= 1|greater than or equal to 1)"):
        load_loop_config(file)
    file.write_text("[identify]\nsamplings = 2\n")  # the packaged gradient_samplings (4) is more than 2
    with pytest.raises(ConfigError, match=r"gradient_samplings = 4 must lie in \[1, identify\.samplings = 2"):
        load_loop_config(file)
    file.write_text("[model]\nsamplings = 20\n")  # more than the packaged max_samplings (16)
    with pytest.raises(ConfigError, match=r"max_samplings = 16 must lie in \[model\.samplings = 20, 64\]"):
        load_loop_config(file)
    file.write_text("[model]\nmax_floor_mm = 0\n")
    with pytest.raises(ConfigError, match=r"model\.max_floor_mm.*greater than 0"):
        load_loop_config(file)
    file.write_text("[model]\nsamplings = 4\nmax_samplings = 4\n")  # K fixed: no reading grows
    assert load_loop_config(file).model.max_samplings == 4
