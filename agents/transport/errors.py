"""Errors of the agent layer, each with the exit code `celebi-agent` uses for it.

Each is a `CelebiError` whose ``exit_code`` `celebi.errors.exit_codes` (the one mapping of both
command trees) exits with: 1 a failed run, 3 missing agent, 4 busy, 5 refused, 6 agent error, 7 not
completed, 8 an incomplete recording (a bad input, a `ConfigError`, is 2).
"""

from __future__ import annotations

from celebi.errors import CelebiError


class AgentError(CelebiError, RuntimeError):
    """A run through the agents failed (the subclasses say how)."""

    exit_code = 1


class AgentMissingError(AgentError):
    """No agent of the needed kind is alive (liveliness), or nothing answers its queryable."""

    exit_code = 3


class AgentReplyError(AgentError):
    """An agent answered a query with an error (e.g. a capture that timed out)."""

    exit_code = 6


class NoReplyError(AgentReplyError):
    """An agent that is alive did not answer a query: not in time, or its link dropped meanwhile
    (what was asked may still be done)."""


class RequestRefusedError(AgentError):
    """The robot agent refused an execute request; ``ack`` says why (``refusal``, ``reason``)."""

    def __init__(self, ack):
        self.ack = ack
        busy = ack.refusal == type(ack).REFUSAL_BUSY
        self.exit_code = 4 if busy else 5
        super().__init__(f"request {ack.request_id} refused ({'busy' if busy else 'refused'}): {ack.reason}")


class ExecutionError(AgentError):
    """An accepted request did not complete (aborted, failed, or no result in time)."""

    exit_code = 7

    def __init__(self, result, message: str):
        self.result = result
        super().__init__(message)


class WorkerDiedError(AgentError):
    """A worker process (the robot agent's planner, the loop's model) died during a call."""


class WorkerTimeoutError(WorkerDiedError):
    """A worker's call took longer than it may (the worker was killed)."""


class RecordingError(AgentError):
    """A bag could not be written whole (a write or the close failed): the run's record is incomplete."""

    exit_code = 8
