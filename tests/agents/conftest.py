"""Simulated robot and camera agents as separate processes over real Zenoh on loopback.

One robot agent and one camera agent (`agents.sim_cell`: each `celebi-agent ... --sim` in its own
process, on free ports, multicast and gossip scouting off, under a test-only prefix per module)
serve every test of a module; clients connect to both endpoints. Start-up waits on the agents'
liveliness tokens, never on a sleep. Run one file:
``.venv/bin/python -m pytest tests/agents/test_agents.py -q -p no:xdist``.
"""

from __future__ import annotations

import pytest

from agents.sim_cell import start_sim_cell

#: a simulated cell whose true frames are the cell's own (the packaged sim miscalibrates it, as a real
#: cell is before calibration; these tests measure the agents, not the calibration)
EXACT_TRUTH = """
[truth]
camera_error = { position = [0.0, 0.0, 0.0], rotvec = [0.0, 0.0, 0.0] }
container_error = { position = [0.0, 0.0, 0.0], rotvec = [0.0, 0.0, 0.0] }
board_error = { position = [0.0, 0.0, 0.0], rotvec = [0.0, 0.0, 0.0] }
"""


#: a world of 1 particle per cell (1,440 particles) instead of the packaged 4 (5,776): these tests measure
#: the agents, the transport and the orchestration, not the soil, and a 4-per-cell world simulates an
#: excavation ~2.5x slower (30 against 76 control steps/s on 2 cores), which every execution waits for.
#: On one CPU thread (``deterministic``): the same motion digs the same soil, so what a test reads off
#: a dig (its depth, a soil fit from its bag) does not depend on the machine's load
#: (the simulated hardware's TOML opens with its ``[world]`` table: this goes first in it)
COARSE_WORLD = "deterministic = true\n[world.scene_overrides.soil]\nparticles_per_cell = 1\n"


def module_cell(tmp_path_factory, request, sim_extra: str = "", exact: bool = True,
                world: str = COARSE_WORLD):
    """The module's cell (its prefix and folder named after the module), with ``world`` (the coarse one
    by default) and ``sim_extra`` laid over the simulated hardware's defaults (e.g. injected faults),
    its true frames the cell's own unless not ``exact``; no camera preview."""
    name = request.module.__name__.rsplit(".", 1)[-1].replace("_", "-")
    folder = tmp_path_factory.mktemp(name)
    extra = world + sim_extra + (EXACT_TRUTH if exact else "")
    return start_sim_cell(folder, f"celebi/{name}", camera_extra="preview_rate_hz = 0.0", sim_extra=extra)


@pytest.fixture(scope="module")
def agent_cell(tmp_path_factory, request):
    with module_cell(tmp_path_factory, request) as cell:
        yield cell
