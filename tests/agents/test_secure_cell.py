"""A secure cell: the agents as processes on loopback with mutual TLS and access control
(`agents.transport.security`), probed by peers that really lack the credentials.

The authorised coordinator executes and measures; an observer (a certificate of the cell, not
authorised to command) reads status but its execute never reaches the robot, which does not move;
a peer without a certificate of the cell's authority cannot open a link; a reply forged by another
identity of the cell is never read by the coordinator.

Run: ``.venv/bin/python -m pytest tests/agents/test_secure_cell.py -q -p no:xdist``.
"""

from __future__ import annotations

import json
import stat

import numpy as np
import pytest
import zenoh

from agents.sim_cell import free_port, start_sim_cell
from agents.transport import messages as m
from agents.transport.client import CelebiClient
from agents.transport.errors import NoReplyError
from agents.transport.security import generate_credentials
from agents.transport.zenoh_config import ZenohSettings, open_session
from celebi.errors import ConfigError
from celebi.perception import default_grid
from tests.agents.conftest import COARSE_WORLD
from tests.agents.test_agents import OVER_THE_SOIL, WAIT_S, Listener

RESULT = m.msg_class(m.T.EXECUTE_RESULT)


@pytest.fixture(scope="module")
def secure_cell(tmp_path_factory):
    folder = tmp_path_factory.mktemp("secure-cell")
    with start_sim_cell(folder / "agents", "celebi/secure-cell", camera_extra="preview_rate_hz = 0.0",
                        sim_extra=COARSE_WORLD, secure=folder / "zenoh", observers=("observer",)) as cell:
        cell.zenoh = folder / "zenoh"
        yield cell


def _client(cell, identity: str) -> CelebiClient:
    return CelebiClient(ZenohSettings(config_file=cell.zenoh / f"{identity}.json5"), cell.prefix)


def _variant(cell, tmp_path, identity: str, name: str, change) -> ZenohSettings:
    """``identity``'s configuration changed by ``change(conf)``, as a file of its own."""
    conf = json.loads((cell.zenoh / f"{identity}.json5").read_text())
    change(conf)
    path = tmp_path / f"{name}.json5"
    path.write_text(json.dumps(conf))
    return ZenohSettings(config_file=path)


def test_the_authorised_coordinator_executes_and_measures(secure_cell):
    with secure_cell.client() as coordinator:
        ack, result = coordinator.execute(coordinator.request(path=OVER_THE_SOIL))
        assert result.status == RESULT.STATUS_COMPLETED and result.samples_sent == ack.n_samples > 0
        assert coordinator.measure(default_grid()).heights.shape == default_grid().shape


def test_an_observer_reads_status_but_its_execute_never_reaches_the_robot(secure_cell):
    with secure_cell.client() as coordinator, _client(secure_cell, "observer") as observer, \
            Listener(secure_cell, "robot/request", m.T.EXECUTE_REQUEST) as requests:
        q0 = np.asarray(coordinator.robot_status().q)
        np.testing.assert_array_equal(np.asarray(observer.robot_status().q), q0)  # it may read
        req = observer.request(path=OVER_THE_SOIL)
        with pytest.raises(NoReplyError, match="not authorised"):
            observer.submit(req, timeout_s=3.0)
        coordinator.robot_status()  # after the observer's request, on the robot's link
        assert [r.request_id for r in requests.items] == []  # the robot never received it
        np.testing.assert_array_equal(np.asarray(coordinator.robot_status().q), q0)
        assert not coordinator.robot_status().executing


def test_a_peer_without_the_cells_certificate_cannot_connect(secure_cell, tmp_path):
    robot = secure_cell.endpoints["robot"]
    strict = {"endpoints": [robot], "exit_on_failure": True, "timeout_ms": 2000}

    def no_certificate(conf):
        tls = conf["transport"]["link"]["tls"]
        for k in ("connect_private_key", "connect_certificate", "listen_private_key", "listen_certificate"):
            tls.pop(k)
        conf["connect"] = strict

    other_ca = generate_credentials(tmp_path / "other-ca", clients=("coordinator",))

    def another_authority(conf):
        tls = conf["transport"]["link"]["tls"]
        tls.update(root_ca_certificate=str(other_ca["ca"]), connect_certificate=str(other_ca["coordinator"]),
                   connect_private_key=str(other_ca["coordinator"].with_suffix(".key")))
        conf["connect"] = strict

    plain = ZenohSettings(connect=(robot.replace("tls/localhost", "tcp/127.0.0.1"),),
                          extra={"connect/exit_on_failure": True, "connect/timeout_ms": 2000})
    for settings in (_variant(secure_cell, tmp_path, "coordinator", "no-cert", no_certificate),
                     _variant(secure_cell, tmp_path, "coordinator", "other-ca", another_authority), plain):
        with pytest.raises(ConfigError, match="cannot open the Zenoh session"):
            open_session(settings)


def test_a_reply_forged_by_another_identity_is_not_read(secure_cell, tmp_path):
    """An observer of the cell listens, the coordinator links to it too, and it answers robot/status
    with a well-formed RobotStatus of its own: the coordinator only ever reads the robot's."""
    port = free_port()
    forger_settings = _variant(secure_cell, tmp_path, "observer", "forger",
                               lambda c: c["listen"].update(endpoints=[f"tls/localhost:{port}"]))
    forged = m.serialize(m.make(m.T.ROBOT_STATUS, header=m.header("base"), agent="forged", ready=True))
    forger = open_session(forger_settings)
    try:
        queryable = forger.declare_queryable(
            f"{secure_cell.prefix}/robot/status", lambda q: q.reply(str(q.key_expr), forged))
        linked = _variant(secure_cell, tmp_path, "coordinator", "linked",
                          lambda c: c["connect"]["endpoints"].append(f"tls/localhost:{port}"))
        with CelebiClient(linked, secure_cell.prefix) as coordinator:
            assert len(list(coordinator.session.info.peers_zid())) == 3  # the agents and the forger
            replies = list(coordinator.session.get(f"{secure_cell.prefix}/robot/status", timeout=WAIT_S / 10))
            agents = [m.deserialize(r.ok.payload.to_bytes(), m.T.ROBOT_STATUS).agent for r in replies if r.ok]
            assert agents and "forged" not in agents
            assert coordinator.robot_status().agent != "forged"
        queryable.undeclare()
    finally:
        forger.close()


def test_private_keys_are_the_owners_only(secure_cell):
    keys = sorted((secure_cell.zenoh / "credentials").glob("*.key"))
    assert {k.stem for k in keys} == {"robot-agent", "camera-agent", "coordinator", "observer"}
    assert all(stat.S_IMODE(k.stat().st_mode) == 0o600 for k in keys)
    assert zenoh.Config.from_file(str(secure_cell.zenoh / "robot-agent.json5"))  # Zenoh reads what we write


def test_an_agent_refuses_to_listen_off_this_machine_without_tls():
    """A plain endpoint reachable from the network is refused before anything starts (exit 2, the
    endpoint and the ways out named); loopback and TLS pass; --insecure passes and is returned to be
    logged loudly."""
    from typer.testing import CliRunner

    from agents.cli import app
    from agents.transport.zenoh_config import check_listen_is_secure

    result = CliRunner().invoke(app, ["robot", "--sim", "-l", "tcp/0.0.0.0:7999"])
    assert result.exit_code == 2
    assert "tcp/0.0.0.0:7999 without TLS" in result.output and "--insecure" in result.output
    for ok in ("tcp/127.0.0.1:7447", "tcp/localhost:7447", "tcp/[::1]:7447", "tls/192.168.1.20:7447"):
        assert check_listen_is_secure(ZenohSettings(listen=(ok,)), "robot agent") == []
    wide = ZenohSettings(listen=("tcp/192.168.1.20:7447",))
    with pytest.raises(ConfigError, match="192.168.1.20:7447 without TLS"):
        check_listen_is_secure(wide, "robot agent")
    assert check_listen_is_secure(wide, "robot agent", insecure=True) == ["tcp/192.168.1.20:7447"]


def test_credentials_generate_writes_a_cell_that_zenoh_reads(tmp_path):
    from typer.testing import CliRunner

    from agents.cli import app

    out = tmp_path / "lab"
    result = CliRunner().invoke(app, ["credentials", "generate", str(out), "--prefix", "celebi/lab-7",
                                      "--robot-endpoint", "tls/robot-pc:7447", "--hosts", "robot-pc,10.0.0.5",
                                      "--clients", "coordinator,calibration", "--observers", "recorder"])
    assert result.exit_code == 0, result.output
    identities = {"robot-agent", "camera-agent", "coordinator", "calibration", "recorder"}
    assert {p.stem for p in out.glob("*.json5")} == identities
    for identity in identities:
        conf = json.loads((out / f"{identity}.json5").read_text())
        assert zenoh.Config.from_file(str(out / f"{identity}.json5"))
        assert conf["transport"]["link"]["tls"]["enable_mtls"] is True
        assert conf["access_control"]["default_permission"] == "deny"
        assert stat.S_IMODE((out / "credentials" / f"{identity}.key").stat().st_mode) == 0o600
    robot = json.loads((out / "robot-agent.json5").read_text())
    assert robot["listen"]["endpoints"] == ["tls/robot-pc:7447"]
    commanders = next(p for p in robot["access_control"]["policies"] if p["id"] == "clients-command")
    assert commanders["subjects"] == ["coordinator", "calibration"]  # the recorder may not command
    bad = CliRunner().invoke(app, ["credentials", "generate", str(tmp_path / "x"), "--robot-endpoint",
                                   "tcp/robot-pc:7447"])
    assert bad.exit_code == 2 and "tls/<host>:<port>" in bad.output
