"""Soil identification on a small scene (float64, one thread): a known friction angle is recovered
from the model's default, a held-out push is predicted better after the fit, and the files and
settings fail with messages that name the problem.

Run one: pytest tests/identify/test_identify.py -k recovers
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from celebi.errors import ConfigError
from celebi.identify import IdentificationResult, IdentifyConfig, load_execution, save_execution
from celebi.identify.synthetic import Push

RUNTIME = dict(arch="cpu", precision="f64", deterministic=True)
#: a 10 × 4 cm container with 2.5 cm of soil at 4 particles per 1 cm cell (384 particles)
SCENE = {
    "container": {"size": [0.10, 0.04, 0.06]},
    "soil": {"box_min": [0, 0, 0], "box_max": [0.10, 0.04, 0.025], "particles_per_cell": 4, "seed": 3},
    "grid": {"dx": 0.01},
    "tool": {"blade_width": 0.02, "blade_length": 0.04, "thickness": 0.004, "wall_height": 0.01,
             "position": [0.02, 0.02, 0.045]},
}
WORLD_PHI, MODEL_PHI = 36.0, 30.0
FIT_PUSH = Push(x_start_m=0.02, y_m=0.02, depth_m=0.012, length_m=0.04)
HELD_OUT_PUSH = Push(x_start_m=0.015, y_m=0.02, depth_m=0.008, length_m=0.05, tilt_deg=20.0)


@pytest.fixture(scope="module")
def fitted():
    """A world of φ = 36° (its own sampling of the soil) records two pushes; the model (φ = 30°, the
    scene's default, its soil reconstructed from the measured start at the world's particle count,
    so one compiled layout serves both) fits φ to the first."""
    from celebi.identify.fit import Identification
    from celebi.identify.synthetic import simulate_execution
    from celebi.perception.grid import default_grid
    from celebi.sim import Simulator, scene_from_dict

    scene = scene_from_dict(SCENE)
    sim = Simulator(scene, **RUNTIME)
    grid = default_grid(scene.container.size[:2])
    sim.set_material({"friction_angle_deg": WORLD_PHI})
    executions = [simulate_execution(sim, FIT_PUSH, grid, "fit"),
                  simulate_execution(sim, HELD_OUT_PUSH, grid, "held-out")]
    sim.set_material({"friction_angle_deg": MODEL_PHI})
    config = IdentifyConfig(parameters=("friction_angle_deg",), iterations=7, learning_rate=0.15,
                            profile_points=3, noise_samplings=1)
    fit = Identification(executions[:1], scene, config, sim=sim)
    result = fit.run()
    yield sim, scene, fit, result, executions
    sim.close()


def test_recovers_the_friction_angle_and_predicts_a_held_out_push_better(fitted, tmp_path):
    from celebi.identify.model import ExecutionModel
    from celebi.identify.plots import save_history_png, save_maps_png, save_profiles_png

    sim, scene, fit, result, executions = fitted
    phi = result.values["friction_angle_deg"]
    assert abs(phi - WORLD_PHI) <= 3.0, f"fitted φ = {phi:.2f}°, the world's {WORLD_PHI}° (from {MODEL_PHI}°)"
    assert result.loss_fit_m < result.loss_start_m
    held = ExecutionModel(executions[1], scene, sim.n_particles)
    losses = {}
    for label, value in (("before", MODEL_PHI), ("after", phi)):
        sim.set_material({"friction_angle_deg": value})
        losses[label] = held.evaluate(sim).loss
    assert losses["after"] < losses["before"], f"held-out L1 {losses} (m): the fit should predict it better"
    # the result is a JSON document, its iterations a table, and the figures draw from it
    back = IdentificationResult.load_json(result.save_json(tmp_path / "result.json"))
    assert back.values == result.values and len(back.iterations) == 7
    rows = (result.save_csv(tmp_path / "iterations.csv")).read_text().splitlines()
    assert rows[0].startswith("iteration,loss_m,prior_m,friction_angle_deg") and len(rows) == 8
    report = result.reports["friction_angle_deg"]
    assert len(report.profile) == 3 and report.curvature_m is not None and result.loss_noise_m > 0
    for save, args in ((save_maps_png, (executions[:1], fit.maps_start, fit.maps_fit, result)),
                       (save_profiles_png, (result,)), (save_history_png, (result,))):
        assert save(tmp_path / f"{save.__name__}.png", *args).stat().st_size > 1000


def test_the_command_fits_execution_files_and_writes_its_report(fitted, tmp_path):
    """``celebi identify fit`` on files of the executions, in this process, its K = 2 on a batch of 2
    (the batch layout is the one the batch test below uses: compiled once for the module)."""
    from typer.testing import CliRunner

    from celebi.cli import app

    sim, _, _, _, executions = fitted
    paths = [save_execution(tmp_path / f"{e.name}.npz", e) for e in executions[:1]]
    (tmp_path / "scene.toml").write_text(_toml(SCENE))
    sim.close()  # its kernels go to the pool
    out = tmp_path / "out"
    args = ["identify", "fit", *map(str, paths), "--scene", str(tmp_path / "scene.toml"),
            "--parameters", "friction_angle_deg", "--iterations", "2", "--profile-points", "0",
            "--samplings", "2", "--particles", str(sim.n_particles), "--arch", "cpu", "--precision", "f64",
            "--deterministic", "--out", str(out)]
    run = CliRunner().invoke(app, args)
    assert run.exit_code == 0, run.output
    assert "friction_angle_deg: 30 →" in run.output
    written = ("result.json", "iterations.csv", "iterations.jsonl", "maps.png", "history.png")
    for name in written:
        assert (out / name).is_file(), name
    assert not (out / "profiles.png").exists()  # --profile-points 0: no profiles to draw
    assert len((out / "iterations.jsonl").read_text().splitlines()) == 2
    assert json.loads((out / "result.json").read_text())["parameters"] == ["friction_angle_deg"]
    # a saved fit's figures are redrawn from its result alone (the study's committed fits, say)
    fitted[3].save_json(tmp_path / "fixture-fit.json")  # the fixture's fit has loss profiles
    redrawn = CliRunner().invoke(app, ["identify", "plots", str(out / "result.json"),
                                       str(tmp_path / "fixture-fit.json"), "--out", str(tmp_path / "figs")])
    assert redrawn.exit_code == 0, redrawn.output
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert names == ["fixture-fit-history.png", "fixture-fit-profiles.png", "result-history.png"]
    bad = CliRunner().invoke(app, ["identify", "plots", str(out / "iterations.csv")])
    assert bad.exit_code == 2 and "is not a saved fit" in bad.output


def _toml(data: dict) -> str:
    lines = []
    for section, values in data.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def test_execution_files_round_trip_and_bad_ones_name_the_problem(tmp_path):
    from celebi.identify import Execution
    from celebi.perception.grid import HeightMapGrid

    grid = HeightMapGrid((0.0, 0.0), 0.005, (4, 3))
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, 0, 3] = [0.01, 0.011, 0.012]
    ex = Execution("a", grid, np.full((4, 3), 0.02), np.full((4, 3), 0.021), poses, 0.01, {"theta": [0.1]})
    back = load_execution(save_execution(tmp_path / "a.npz", ex))
    assert back.grid == grid and back.meta == {"theta": [0.1]}
    np.testing.assert_array_equal(back.tool_poses, poses)
    np.savez(tmp_path / "bad.npz", heights_before=np.zeros((4, 3)))
    with pytest.raises(ConfigError, match="lacks .*heights_after"):
        load_execution(tmp_path / "bad.npz")
    with pytest.raises(ConfigError, match="heights_after has shape"):
        Execution("b", grid, np.zeros((4, 3)), np.zeros((3, 3)), poses, 0.01)
    with pytest.raises(ConfigError, match="tool_poses must be rigid"):
        Execution("c", grid, np.zeros((4, 3)), np.zeros((4, 3)), poses * 2.0, 0.01)


def test_settings_reject_unknown_parameters_and_bad_bounds():
    with pytest.raises(ValueError, match="unknown parameter 'cohesion'"):
        IdentifyConfig(parameters=("cohesion",))
    with pytest.raises(ValueError, match=r"bounds.tool_friction: a Coulomb coefficient is >= 0"):
        IdentifyConfig(bounds={"tool_friction": (-0.1, 0.5)})
    with pytest.raises(ValueError, match=r"bounds.friction_angle_deg must be finite with lo < hi"):
        IdentifyConfig(bounds={"friction_angle_deg": (40.0, 30.0)})
    with pytest.raises(ValueError, match="noise_samplings"):
        IdentifyConfig(samplings=4, noise_samplings=2)


def test_the_soil_goes_into_the_calibration_file_only_when_the_fit_passes_its_checks(fitted, tmp_path):
    """`celebi-agent calibrate soil`'s checks (`agents.calibrate_soil.soil_into_cell`) on the module's
    executions: one step cannot beat the loss's noise — refused, naming the check, nothing written;
    the full fit is written as the cell's [soil] with its record, and the loop's model takes it."""
    from agents.calibrate import CalibrationRun
    from agents.calibrate_soil import soil_into_cell
    from agents.transport.zenoh_config import ZenohSettings
    from calibration.errors import CalibrationError
    from celebi.cell import load_cell

    _, scene, _, _, executions = fitted  # the model: the scene's own φ, MODEL_PHI
    file = tmp_path / "cell.toml"

    def run(name: str) -> CalibrationRun:
        return CalibrationRun(ZenohSettings(), "celebi/test", "default", file, tmp_path / name,
                              echo=lambda _: None)

    config = IdentifyConfig(parameters=("friction_angle_deg",), iterations=1, learning_rate=0.15,
                            profile_points=3, noise_samplings=1)
    with pytest.raises(CalibrationError, match="'fit improves' failed"):
        soil_into_cell(run("one-step"), executions[:1], scene, config, runtime=RUNTIME)
    assert not file.exists()
    assert json.loads((tmp_path / "one-step" / "summary.json").read_text())["failed_check"] == "fit improves"
    cell = soil_into_cell(run("fit"), executions[:1], scene, config.replace(iterations=7), runtime=RUNTIME)
    written = json.loads((tmp_path / "fit" / "result.json").read_text())["values"]["friction_angle_deg"]
    assert cell.soil.friction_angle_deg == pytest.approx(written) and abs(written - WORLD_PHI) <= 3.0
    assert load_cell(file).calibration["soil"].views == 1
    assert cell.soil.scene_overrides() == {"material": {"friction_angle_deg": cell.soil.friction_angle_deg}}


@pytest.mark.parametrize("samplings", [2, 3], ids=["one-pass", "two-passes"])
def test_an_executions_fit_on_a_batch_simulator_is_the_one_at_a_time(fitted, samplings):
    """Reconstructions of the start soil with dL/dφ on a batch of 2 — two in one taped pass, three
    forward and again with the tape; of three, the gradient from the first two (that batch run last,
    on its tape) or the first one — as on one environment, to rounding. A gradient from fewer draws is
    another estimate of the same dL/dφ (the mean map's dL/dh through those draws alone)."""
    from celebi.identify.model import ExecutionModel
    from celebi.sim import Simulator

    _, scene, _, _, executions = fitted  # (the fixture's simulator may have been closed by now)
    names, phi = ("friction_angle_deg",), {"friction_angle_deg": 33.0}
    with Simulator(scene, **RUNTIME) as alone, Simulator(scene, n_envs=2, **RUNTIME) as batch:
        model = ExecutionModel(executions[0], scene, alone.n_particles, samplings=samplings)
        alone.set_material(phi)
        batch.set_material(phi)
        every = None
        for draws in (None,) if samplings == 2 else (None, 2, 1):
            want = model.evaluate(alone, with_grad=True, names=names, gradient_draws=draws)
            got = model.evaluate(batch, with_grad=True, names=names, gradient_draws=draws)
            assert got.loss == pytest.approx(want.loss, rel=1e-7)
            np.testing.assert_allclose(got.maps, want.maps, rtol=0, atol=1e-9)
            assert got.gradient[names[0]] == pytest.approx(want.gradient[names[0]], rel=1e-6)
            if draws is None:
                every = want
            else:
                assert want.loss == every.loss and want.gradient[names[0]] != every.gradient[names[0]]
                assert np.sign(want.gradient[names[0]]) == np.sign(every.gradient[names[0]])
        with pytest.raises(ConfigError, match=rf"gradient_draws must lie in \[1, {samplings}\]"):
            model.evaluate(alone, with_grad=True, names=names, gradient_draws=samplings + 1)


def test_the_study_fits_a_known_world_back_on_a_model_batch_of_its_own(fitted):
    """`run_study`'s chain on the small scene at K = 2: the world (one environment, the study's soil)
    records the pushes, the model — a batch of 2 of its own, started at the scene's defaults — fits φ
    to the first and predicts the held-out push better than before, and the true soil better still
    or about as well (the floor of what the model's sampling leaves)."""
    from celebi.identify.study import WORLD, run_study

    config = IdentifyConfig(parameters=("friction_angle_deg",), iterations=4, learning_rate=0.15,
                            samplings=2, profile_points=0)
    numbers = run_study(config, several=1, runtime=RUNTIME, scene=SCENE, pushes=(FIT_PUSH, HELD_OUT_PUSH))
    assert numbers["model_envs"] == 2 and numbers["n_particles"] == fitted[0].n_particles
    assert numbers["world"] == {"friction_angle_deg": WORLD["friction_angle_deg"]}
    assert numbers["model_start"] == {"friction_angle_deg": MODEL_PHI}
    one, several = numbers["fits"]["one"], numbers["fits"]["several"]
    assert one["values"] == several["values"]  # the same execution, the same seeds: the same fit
    assert one["loss_fit_m"] < one["loss_start_m"] and one["floor_m"] < one["loss_fit_m"]
    assert one["values"]["friction_angle_deg"] > MODEL_PHI + 2.0
    h = numbers["held_out"]
    assert h["after_fit_one_m"] < h["before_fit_m"] and h["floor_true_soil_m"] < h["before_fit_m"]
    with pytest.raises(ConfigError, match=r"several must lie in \[1, 1\]"):
        run_study(config, several=2, scene=SCENE, pushes=(FIT_PUSH, HELD_OUT_PUSH))
