"""What the robot and camera agents share: declared entities, serving threads, a liveliness token,
a clean close, and one way to answer queries.

Zenoh's own threads only enqueue (channel handlers); every query is answered by a thread of the
agent, so Python runs only in threads the agent starts, at the priority it gives them
(`agents.devices.realtime`). `answer_queries` turns an error into a ``reply_err`` with a readable reason,
so neither bad input nor a bug leaves a query unanswered or kills the serving thread.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import zenoh

from agents.devices.ownership import Ownership, client_key_problem
from agents.devices.realtime import make_current_thread_realtime
from agents.transport import messages as m
from agents.transport.keys import KEYS, CellKeys
from celebi.errors import CelebiError
from hw.config import HardwareConfig

logger = logging.getLogger(__name__)
CDR = zenoh.Encoding.APPLICATION_CDR
EXPECTED = (CelebiError, ValueError, TimeoutError, ConnectionError)  # answered with their reason


def answer_queries(queryable, answer: Callable[[zenoh.Query], bytes]) -> None:
    """Reply to each query of ``queryable`` with ``answer(query)`` (CDR bytes) until the session closes."""
    while True:
        try:
            query = queryable.handler.recv()
        except zenoh.ZError:
            return  # the queryable or the session closed
        with query:
            key = str(query.key_expr)
            try:
                payload = answer(query)
            except EXPECTED as e:
                logger.warning("%s: %s: %s", key, type(e).__name__, e)
                query.reply_err(f"{type(e).__name__}: {e}")
                continue
            except Exception as e:  # a bug must answer the query, not kill the serving thread
                logger.exception("internal error on %s", key)
                query.reply_err(f"internal error: {type(e).__name__}: {e}")
                continue
            query.reply(key, payload, encoding=CDR)


def payload_of(query: zenoh.Query) -> bytes:
    return query.payload.to_bytes() if query.payload is not None else b""


class Agent:
    """Entities on a session and the threads serving them (``start`` … ``close``, or ``with``).

    A subclass declares in `declare` (through `_declare` and `_spawn`); `start` first generates the
    codecs of every message type of the cell (`agents.transport.messages.generate_codecs`: not on
    first use in a serving thread, where their compile would hold the GIL against the real-time ones), then
    announces the agent by its liveliness token ``agents/<kind>``. `close` first runs `_before_close`
    (the robot stops there), joins the periodic loops (they end on ``_closing``), then withdraws the token,
    undeclares everything and joins the serving threads (they end when their entity goes). The
    session is the caller's.
    """

    kind: str

    def __init__(self, config, device, hardware: HardwareConfig, session: zenoh.Session):
        """``config``: the agent's (`agents.devices.config`); ``device``: its connected `hw` device."""
        self.config, self.device, self.hardware, self.session = config, device, hardware, session
        self.keys = CellKeys(config.prefix)
        self._closing = threading.Event()
        self._threads: list[threading.Thread] = []  # end when their queryable or subscriber goes
        self._loops: list[threading.Thread] = []  # end on _closing
        self._declared: list = []
        self._token = None
        self.ownership = Ownership(self.kind)  # which client holds this agent (<kind>/reserve)

    def declare(self) -> None:
        raise NotImplementedError

    def start(self) -> None:
        m.generate_codecs(t for k in KEYS.values() for t in (k.msgtype, k.reply_type))
        self.declare()
        self._spawn(answer_queries, self._queryable(f"{self.kind}/cell", 8), self._answer_cell)
        self._token = self.session.liveliness().declare_token(self.keys(f"agents/{self.kind}"))
        logger.info("%s agent up under %s", self.kind, self.keys.prefix)

    def _answer_cell(self, _query: zenoh.Query) -> bytes:
        """``<kind>/cell``: the digest of the cell this agent runs and what of it was calibrated, so a
        client can check that the agents of a cell (on two PCs, say) run one calibration file."""
        import json

        cell = self.hardware.cell
        calibrated = {k: r.date for k, r in cell.calibration.items()}
        text = json.dumps({"digest": cell.digest(), "calibrated": calibrated,
                           "camera_pose_source": cell.camera_pose_source()})
        return m.serialize(m.make(m.T.STRING, data=text))

    def _declare(self, entity):
        self._declared.append(entity)
        return entity

    # ------------------------------------------------------------------ clients and ownership

    def _token_alive(self, key: str) -> bool:
        return any(r.ok is not None for r in self.session.liveliness().get(key, timeout=1.0))

    def _answer_reserve(self, query: zenoh.Query) -> bytes:
        """``<kind>/reserve``: reserve (or release) this agent for the request's client; an agent
        another client holds is an error naming it (`agents.devices.ownership`)."""
        req = m.deserialize(payload_of(query), m.T.RESERVE_REQUEST)
        problem = client_key_problem(self.keys.prefix, req.client_key, "ReserveRequest.client_key")
        if problem:
            raise ValueError(problem)
        if not req.release and not self._token_alive(req.client_key):
            raise ValueError(f"client token {req.client_key} is not alive; declare it first")
        self.ownership.reserve(req.client_key, req.lease_s, req.release)
        return m.serialize(self.reservation_msg())

    def reservation_msg(self):
        owner = self.ownership.owner()
        return m.make(m.T.RESERVATION, header=m.header(), agent=self.kind,
                      owner=owner.client_key if owner else "",
                      owner_lease_left_s=owner.left_s() if owner else 0.0)

    def _declare_client_watch(self) -> None:
        """Watch the cell's client tokens: one that goes ends its reservation (`_client_gone`)."""
        clients = self._declare(self.session.liveliness().declare_subscriber(
            self.keys.clients, zenoh.handlers.FifoChannel(64)))
        self._spawn(self._watch_clients, clients, priority=getattr(self, "service_priority", 0))

    def _watch_clients(self, clients) -> None:
        while True:
            try:
                sample = clients.handler.recv()
            except zenoh.ZError:
                return
            if sample.kind == zenoh.SampleKind.DELETE:
                self._client_gone(str(sample.key_expr))

    def _client_gone(self, key: str) -> None:
        self.ownership.client_gone(key)

    def _queryable(self, suffix: str, depth: int = 16):
        """A queryable whose queries wait in a ring of ``depth``: a burst beyond it drops the oldest
        query (its querier sees it end without a reply) instead of blocking the Zenoh thread that
        delivers it, which would stall every other key of the session."""
        queryable = self.session.declare_queryable(self.keys(suffix), zenoh.handlers.RingChannel(depth))
        return self._declare(queryable)

    def _spawn(self, target: Callable, *args, priority: int = 0, loop: bool = False) -> threading.Thread:
        """A daemon thread running ``target(*args)``, SCHED_FIFO at ``priority`` where allowed (0: normal);
        ``loop``: it ends by itself once ``_closing`` is set (joined before anything is undeclared)."""

        def run() -> None:
            make_current_thread_realtime(priority)
            target(*args)

        threads = self._loops if loop else self._threads
        threads[:] = [t for t in threads if t.is_alive()]
        t = threading.Thread(target=run, name=f"{self.kind}-{target.__name__}", daemon=True)
        t.start()
        threads.append(t)
        return t

    def _before_close(self) -> None:
        """What must happen while everything is still declared (the robot agent stops the robot)."""

    def close(self) -> None:
        if self._closing.is_set():
            return
        self._closing.set()
        self._before_close()
        for t in self._loops:
            t.join(timeout=5)
        if self._token is not None:
            self._token.undeclare()
        for entity in self._declared:
            entity.undeclare()
        for t in self._threads:
            t.join(timeout=5)
        logger.info("%s agent under %s closed", self.kind, self.keys.prefix)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
