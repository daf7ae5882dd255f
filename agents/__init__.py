"""The Zenoh layer, one sub-package per job, imported downwards only (tests/core/test_import_direction.py):

- `agents.transport`: key expressions, message types, the client library, the recorder, Zenoh settings;
- `agents.devices`: the robot and camera agents, their planning worker, real-time threads and serving;
- `agents` itself: the orchestration — one-shot execute-and-measure, the closed loop, the demo, the
  simulated cell, the benchmarks and the `celebi-agent` CLI — a thin composition of the core's own
  optimiser and rollout with the client.
"""
