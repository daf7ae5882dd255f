"""Which client holds an agent for a sequence of requests: the robot and the camera agents' `reserve`.

A client reserves an agent (``robot/reserve``, ``camera/reserve``: a `ReserveRequest` naming its
liveliness token and a lease) for a sequence — a skill, the move to the camera-clear pose and the
capture; a calibration's pose plan — so that no other client's request lands in between. While
it holds the agent, other clients' requests are refused naming the owner; the owner's requests
renew the lease. The reservation ends when the owner releases it, when the lease runs out without
a request of the owner, or when the owner's token goes (the agent's client watcher calls
`Ownership.client_gone`). A stop is never subject to it (a stop is safety).
"""

from __future__ import annotations

import logging
import re
import threading
import time
from dataclasses import dataclass

import numpy as np

logger = logging.getLogger(__name__)

#: how long a reservation may last without renewal (s)
LEASE_RANGE_S = (0.5, 600.0)
#: a client's id: one chunk of a key expression, no wildcard (``*``, ``$*``), no separator
CLIENT_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")


def client_key_problem(prefix: str, client_key: str, what: str = "client_key") -> str | None:
    """Why ``client_key`` is not exactly one client token of the cell ``prefix`` (None: it is) —
    a wildcard would match any live client and watch none."""
    head = prefix + "/clients/"
    if client_key.startswith(head) and CLIENT_ID.fullmatch(client_key[len(head):]):
        return None
    return (f"{what} must be one client's liveliness token {head}<id> (id: 1-64 of A-Z a-z 0-9 _ -, "
            f"no wildcard), got {client_key!r}")


@dataclass
class Reservation:
    client_key: str
    lease_s: float
    expires_at: float  # time.monotonic()

    def left_s(self) -> float:
        return max(0.0, self.expires_at - time.monotonic())

    def renew(self) -> None:
        self.expires_at = time.monotonic() + self.lease_s


class Ownership:
    """The reservation of one agent (thread-safe)."""

    def __init__(self, what: str):
        self.what = what  # "robot", "camera": named in the refusals
        self._lock = threading.Lock()
        self._owner: Reservation | None = None

    def _current(self) -> Reservation | None:
        if self._owner is not None and self._owner.left_s() <= 0.0:
            logger.info("the reservation of the %s by %s ran out", self.what, self._owner.client_key)
            self._owner = None
        return self._owner

    def owner(self) -> Reservation | None:
        with self._lock:
            return self._current()

    def held_by_other(self, client_key: str) -> str | None:
        """Why ``client_key`` may not use the agent now (None: it may; its own reservation is renewed)."""
        with self._lock:
            owner = self._current()
            if owner is None:
                return None
            if owner.client_key == client_key:
                owner.renew()
                return None
            return (f"the {self.what} is reserved by {owner.client_key} for {owner.left_s():.1f} s more "
                    "(a sequence of its requests); wait for it to release the " + self.what)

    def renew(self, client_key: str) -> None:
        with self._lock:
            owner = self._current()
            if owner is not None and owner.client_key == client_key:
                owner.renew()

    def reserve(self, client_key: str, lease_s: float, release: bool) -> Reservation | None:
        """Reserve (or with ``release`` let go); a `ValueError` naming the owner if another holds it."""
        lo, hi = LEASE_RANGE_S
        if not release and not (np.isfinite(lease_s) and lo <= lease_s <= hi):
            raise ValueError(f"ReserveRequest.lease_s must lie in [{lo:g}, {hi:g}] s, got {lease_s}")
        with self._lock:
            owner = self._current()
            if owner is not None and owner.client_key != client_key:
                raise ValueError(f"the {self.what} is reserved by {owner.client_key} for "
                                 f"{owner.left_s():.1f} s more; wait for it to release the {self.what}")
            if release:
                if owner is not None:
                    logger.info("%s released the %s", client_key, self.what)
                self._owner = None
                return None
            if owner is None:
                logger.info("%s reserved the %s (lease %.1f s, renewed by its requests)", client_key,
                            self.what, lease_s)
            self._owner = Reservation(client_key, float(lease_s), 0.0)
            self._owner.renew()
            return self._owner

    def client_gone(self, client_key: str) -> None:
        with self._lock:
            if self._owner is not None and self._owner.client_key == client_key:
                logger.warning("the reservation of the %s ended: %s's token went away", self.what, client_key)
                self._owner = None
