"""Zenoh session settings: the embedded default, files and flags, and the lease (fast, no session)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from agents.cli import app
from agents.transport.zenoh_config import LEASE_MS, ZenohSettings
from celebi.errors import ConfigError


def _lease(settings: ZenohSettings) -> int:
    return int(settings.build().get_json("transport/link/tx/lease"))


def test_the_default_lease_is_one_for_every_role_and_a_flag_sets_it():
    assert _lease(ZenohSettings()) == LEASE_MS == 5000
    assert _lease(ZenohSettings(connect=("tcp/127.0.0.1:7447",)).with_defaults()) == LEASE_MS
    assert _lease(ZenohSettings(lease_ms=2000).with_defaults(listen=("tcp/127.0.0.1:7447",))) == 2000


def test_a_lab_file_keeps_its_own_lease_unless_the_flag_is_given(tmp_path):
    lab = tmp_path / "lab.json5"
    lab.write_text('{ mode: "peer", transport: { link: { tx: { lease: 7000 } } } }')
    assert _lease(ZenohSettings(config_file=lab)) == 7000
    assert _lease(ZenohSettings(config_file=lab, lease_ms=3000)) == 3000


@pytest.mark.parametrize("bad", [100, 120_000, 2.5, True])
def test_a_lease_out_of_range_is_refused_naming_the_flag_and_the_range(bad):
    with pytest.raises(ConfigError, match=r"--lease-ms.*\[500, 60000\] ms"):
        ZenohSettings(lease_ms=bad)


def test_the_cli_refuses_a_bad_lease_before_it_opens_a_session():
    args = ["execute", "--task", "excavate-1", "--theta=0,0,0,0,0", "--lease-ms", "100"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert "--lease-ms" in result.output and "[500, 60000]" in result.output
