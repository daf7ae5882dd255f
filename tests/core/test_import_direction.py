"""The import direction of DESIGN.md §3 (docs/architecture.md), read from the source (every import,
also inside functions).

celebi.geometry is a leaf; celebi.cell stands on geometry and the config base only; celebi.sim
knows no skills (nor anything built on them); the library modules of hw import only celebi's
geometry, errors, config and cell (its benchmark may plan the real skills); sim_mocks stands on
celebi and hw, and so does calibration; inside agents, transport stands on nothing of agents,
devices on transport, and the orchestration on both — and no loop or model module imports
sim_mocks or a CLI module; nothing lower imports a higher folder.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HIGHER = ("hw", "calibration", "sim_mocks", "agents")  # folders above celebi, in DESIGN order


def imports(path: Path) -> set[str]:
    """Every module ``path`` imports (absolute names), at any depth of the file."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def offending(paths: list[Path], allowed) -> dict[str, list[str]]:
    out = {}
    for p in paths:
        bad = sorted(m for m in imports(p) if not allowed(m))
        if bad:
            out[str(p.relative_to(ROOT))] = bad
    return out


def _is(module: str, *prefixes: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def test_geometry_is_a_leaf():
    leaf = [ROOT / "celebi/geometry.py"]
    assert offending(leaf, lambda m: not _is(m, "celebi") or m == "celebi.errors") == {}


def test_cell_stands_on_geometry_and_the_config_base_only():
    allowed = ("celebi.geometry", "celebi.errors", "celebi.config_io")
    assert offending([ROOT / "celebi/cell.py"], lambda m: not _is(m, "celebi") or _is(m, *allowed)) == {}




def test_the_simulator_knows_no_skills():
    above = ("celebi.skills", "celebi.tasks", "celebi.features", "celebi.perception", "celebi.causal",
             "celebi.optim", "celebi.experiments", *HIGHER)
    bad = offending(sources("celebi/sim"), lambda m: not _is(m, *above))
    assert not bad, bad


def test_hw_library_modules_use_only_celebis_leaf_modules():
    allowed = ("celebi.geometry", "celebi.errors", "celebi.config_io", "celebi.cell")
    library = [p for p in sources("hw") if p.name != "bench.py"]
    assert offending(library, lambda m: not _is(m, "celebi") or _is(m, *allowed)) == {}
    assert offending(sources("hw"), lambda m: not _is(m, "calibration", "sim_mocks", "agents")) == {}


@pytest.mark.parametrize("package", ["celebi"])
def test_nothing_lower_imports_a_higher_folder(package):
    assert offending(sources(package), lambda m: not _is(m, *HIGHER)) == {}


def test_calibration_stands_on_celebi_and_hw_only():
    """The solvers and the calibration file know no agents and no mocks: the commands that drive a
    cell through a calibration are the agents' orchestration (agents/calibrate.py)."""
    assert sources("calibration"), "calibration/ is a package of the layout"
    assert offending(sources("calibration"), lambda m: not _is(m, "agents", "sim_mocks")) == {}


def test_sim_mocks_stand_on_celebi_and_hw_only():
    assert offending(sources("sim_mocks"), lambda m: not _is(m, "agents", "calibration")) == {}


def test_agents_transport_knows_no_devices_nor_orchestration():
    above = lambda m: (_is(m, "agents") and not _is(m, "agents.transport")) or _is(m, "sim_mocks")  # noqa: E731
    assert offending(sources("agents/transport"), lambda m: not above(m)) == {}


def test_agents_devices_know_transport_only_and_load_the_mocks_only_for_driver_sim():
    orchestration = lambda m: _is(m, "agents") and not _is(m, "agents.transport", "agents.devices")  # noqa: E731
    assert offending(sources("agents/devices"), lambda m: not orchestration(m)) == {}
    # the real agents do not depend on the mocks: only the config's `driver = "sim"` branch loads them
    mocks = {p.name for p in sources("agents/devices") if any(_is(m, "sim_mocks") for m in imports(p))}
    assert mocks == {"config.py"}


@pytest.mark.parametrize("name", ["execute.py", "loop.py", "loop_model.py", "loop_plots.py"])
def test_the_loop_and_its_model_import_neither_the_mocks_nor_a_cli(name):
    """Starting simulated agents (the demo, `agents.sim_cell`) is not the loop; a CLI's helpers are
    not the loop's either."""
    bad = offending([ROOT / "agents" / name],
                    lambda m: not _is(m, "sim_mocks") and not m.endswith(".cli") and m != "agents.cli")
    assert bad == {}
