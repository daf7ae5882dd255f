"""Run an agent until SIGINT/SIGTERM, then shut down cleanly: stop a moving robot, undeclare, close."""

from __future__ import annotations

import logging
import os
import signal
import threading

from agents.devices.camera import CameraAgent
from agents.devices.robot import RobotAgent
from agents.devices.worker import watch_parent
from agents.transport.zenoh_config import ZenohSettings, check_listen_is_secure, open_session

logger = logging.getLogger(__name__)
AGENTS = {"robot": RobotAgent, "camera": CameraAgent}


def _wait_for_signal(exit_with_parent: bool) -> None:
    """Until SIGINT or SIGTERM (or, with ``exit_with_parent``, until the process that started this one
    has ended: a simulated cell never outlives the test or demo that started it, even one killed)."""
    done = threading.Event()
    previous = {s: signal.signal(s, lambda *_: done.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    if exit_with_parent:
        threading.Thread(target=watch_parent, args=(os.getppid(), done.set, done), daemon=True).start()
    try:
        print("agent ready; Ctrl-C to stop", flush=True)
        done.wait()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def run_agent(kind: str, config, zenoh_settings: ZenohSettings, exit_with_parent: bool = False,
              insecure: bool = False) -> None:
    """Serve the ``kind`` ("robot" or "camera") agent of ``config`` (`load_agent_config`: the TOML with
    the command line's changes) until a signal. It refuses to listen off this machine without TLS
    unless ``insecure`` (`check_listen_is_secure`), and then says so loudly."""
    for endpoint in check_listen_is_secure(zenoh_settings, f"{kind} agent", insecure):
        logger.warning("INSECURE: the %s agent listens on %s without TLS or access control: anyone who "
                       "reaches it can command it (--insecure)", kind, endpoint)
    hardware = config.hardware()
    device = config.device(hardware)
    device.connect()
    try:
        session = open_session(zenoh_settings)
        try:
            with AGENTS[kind](config, device, hardware, session):
                _wait_for_signal(exit_with_parent)
                logger.info("shutting down the %s agent", kind)
        finally:
            session.close()
    finally:
        device.close()
