"""Batches of environments (`Simulator(n_envs=B)`): B = 1 is the simulator it was, bit for bit, and
every environment of a batch gets the run and the gradients it gets alone, to rounding — environments
that differ in soil sampling, material, friction, tool pose, when the tool touches the soil and
how long they run; a finished or failed environment idles while the others go on."""

from __future__ import annotations

import numpy as np
import pytest

from celebi.errors import ConfigError
from celebi.geometry import Pose
from celebi.sim import batch_size
from celebi.sim.sampling import sample_box
from tests.host import cpu_name

from .conftest import make_sim
from .single_env_reference import case_scene, dig_controls, loss_seed, run_case, variants

B = 3


@pytest.mark.parametrize("sleep", [False, True], ids=["awake", "sleeping"])
def test_one_environment_is_the_simulator_it_was(sleep):
    """Final state and every gradient against the digests recorded before batches existed: bit for bit
    those of one of the kinds of CPU recorded (tests/sim/single_env_reference.py)."""
    sim = make_sim(case_scene(sleep))
    try:
        got = run_case(sim, dig_controls())
    finally:
        sim.close()
    recorded = variants()
    assert any(got == v[f"sleep={sleep}"] for v in recorded), (
        f"not bit for bit any of the {len(recorded)} recorded variants "
        f"(CPUs: {[v['cpu'] for v in recorded]}); "
        f"this CPU: {cpu_name()!r} — if it is a new kind and the physics is unchanged, add it "
        "(python -m tests.sim.single_env_reference --add)")


def environment(e: int, scene) -> dict:
    """Environment e of the batch: its own soil sampling, material, tool friction, start pose and
    controls (environment 1 starts lower, so its tool touches the soil earlier; environment 2 stops
    after 20 steps, as its tool reaches the soil, and idles)."""
    soil = scene.soil
    particles = sample_box(soil.box_min, soil.box_max, scene.lattice_spacing, soil.jitter, soil.seed + e)[0]
    start = np.array(scene.tool.position) + [0.004 * e, 0.0, -0.004 * (e == 1)]
    controls = dig_controls()[: (45, 38, 20)[e]]
    return dict(particles=particles, pose=Pose(tuple(start), scene.tool.rotvec), controls=controls,
                phi=(30.0, 38.0, 34.0)[e], tool_mu=(0.4, 0.6, 0.5)[e])


def configure(sim, env: dict, e: int | None = None) -> None:
    sim.set_material({"friction_angle_deg": env["phi"]}, env=e)
    sim.set_friction(tool=env["tool_mu"], env=e)


@pytest.fixture(scope="module")
def batch():
    sim = make_sim(case_scene(True), n_envs=B)
    yield sim
    sim.close()


@pytest.fixture(scope="module")
def alone():
    sim = make_sim(case_scene(True))
    yield sim
    sim.close()


@pytest.fixture(scope="module")
def envs(batch):
    return [environment(e, batch.scene) for e in range(B)]


def run_alone(sim, env: dict):
    configure(sim, env)
    sim.reset(env["particles"], env["pose"])
    state = sim.run(env["controls"], requires_grad=True)
    stats = sim.stats
    return state, sim.backward(loss_seed(sim.n_particles)), stats


def run_together(sim, envs: list[dict]):
    for e, env in enumerate(envs):
        configure(sim, env, e)
    sim.reset([env["particles"] for env in envs], [env["pose"] for env in envs])
    states = sim.run_batch([env["controls"] for env in envs], requires_grad=True)
    grads = sim.backward_batch([loss_seed(sim.n_particles)] * len(envs))
    return states, grads, sim.env_stats


def assert_same(got, want) -> None:
    """To rounding: a batch's kernels are compiled for B environments (indexed per-environment fields,
    grid offsets), so their float arithmetic may round differently from a lone simulator's (measured:
    3.5e-13 relative in positions after 45 steps); every decision (skipped steps, sleeping) is equal."""
    (state, grads, stats), (state0, grads0, stats0) = got, want
    np.testing.assert_allclose(state.x, state0.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(state.v, state0.v, rtol=1e-7, atol=1e-10)
    for name in ("controls", "initial_pose", "initial_x", "initial_v"):
        g, g0 = getattr(grads, name), getattr(grads0, name)
        np.testing.assert_allclose(g, g0, rtol=1e-7, atol=1e-9 * np.abs(g0).max(), err_msg=name)
    for name in ("material", "friction"):
        g, g0 = getattr(grads, name), getattr(grads0, name)
        assert g.keys() == g0.keys()
        scale = max(abs(v) for v in g0.values())
        for key in g0:
            assert abs(g[key] - g0[key]) <= 1e-7 * abs(g0[key]) + 1e-9 * scale, f"{name}[{key}]"
    assert (stats.skipped_at, stats.simulated_steps, stats.awake_particle_steps) == (
        stats0.skipped_at, stats0.simulated_steps, stats0.awake_particle_steps)


@pytest.fixture(scope="module")
def together(batch, envs):
    """The batch's run of the three environments (slab-coloured scatters), and its stats."""
    states, grads, stats = run_together(batch, envs)
    return states, grads, stats, list(batch.env_errors), batch.stats.steps


def test_every_environment_of_a_batch_is_its_run_alone(together, alone, envs):
    states, grads, stats, errors, steps = together
    assert errors == [None] * B
    skipped = [s.skipped_at for s in stats]
    assert skipped[1] != skipped[0], "the environments touch the soil at different steps"
    assert [s.steps for s in stats] == [45, 38, 20] and steps == 45, "ended ones idle"
    for e, env in enumerate(envs):
        assert_same((states[e], grads[e], stats[e]), run_alone(alone, env))


def test_a_failed_environment_is_reported_and_the_others_finish(batch, alone, envs):
    """Environment 1's tool is spun in the soil at 30 rad per step: it diverges; 0 and 2 finish as alone."""
    violent = dict(envs[1])
    violent["controls"] = envs[1]["controls"].copy()
    violent["controls"][30:33] = [0.0, 0.0, 0.0, 0.0, 30.0, 0.0]
    states, grads, _ = run_together(batch, [envs[0], violent, envs[2]])
    assert batch.env_errors[0] is None and batch.env_errors[2] is None
    assert "diverged" in batch.env_errors[1] and "environment 1" in batch.env_errors[1]
    assert grads[1] is None
    state0, grads0, stats0 = run_alone(alone, envs[0])
    assert_same((states[0], grads[0], batch.env_stats[0]), (state0, grads0, stats0))


def test_a_batch_computes_its_own_central_differences(batch, envs):
    """Θ ± h in two environments, the gradient at Θ in the third: dL/du[44, x] by central differences
    agrees with reverse mode within 1 % (as tests/sim/test_gradients.py; the same soil everywhere)."""
    h, (step, component) = 1e-6, (44, 0)
    u = envs[0]["controls"]
    plus, minus = u.copy(), u.copy()
    plus[step, component] += h
    minus[step, component] -= h
    configure(batch, envs[0])
    batch.reset(envs[0]["particles"], envs[0]["pose"])
    states = batch.run_batch([plus, minus, u], requires_grad=True)
    seed = loss_seed(batch.n_particles)
    grads = batch.backward_batch([seed] * B)
    fd = (np.sum(seed * states[0].x) - np.sum(seed * states[1].x)) / (2 * h)
    ad = grads[2].controls[step, component]
    assert abs(fd - ad) <= 0.01 * abs(fd), f"finite difference {fd:.8g} vs reverse mode {ad:.8g}"


def test_batch_inputs_are_checked_per_environment(batch):
    with pytest.raises(ConfigError, match="n_envs must be an integer >= 1"):
        make_sim(case_scene(True), n_envs=0)
    with pytest.raises(ConfigError, match=r"controls must be one value for every environment or a "
                                          r"sequence of 1 to 3 \(one per environment.*n_envs = 3\), "
                                          r"got list of length 4"):
        batch.run_batch([np.zeros((2, 6))] * 4)
    with pytest.raises(ConfigError, match=r"shape \(T, 6\) \(environment 1\)"):
        batch.run_batch([np.zeros((2, 6)), np.zeros((2, 5)), np.zeros((2, 6))])
    with pytest.raises(ConfigError, match=r"env must be an environment index in \[0, 2\]"):
        batch.set_material({"friction_angle_deg": 30.0}, env=3)
    with pytest.raises(ConfigError, match="use run_batch"):
        batch.run(np.zeros((2, 6)))


def test_a_short_list_holds_the_environments_beyond_it(batch, envs, together, monkeypatch):
    """A partial batch needs no padding: `reset`, `run_batch` and `backward_batch` given two
    environments of three hold the third — not settled again (its material changed since it was), its
    particles its rest state's through the run, its tool where it was, no gradient — while the two get
    the runs they got in the full batch; a list longer than the batch is an error naming its argument."""
    for e, env in enumerate(envs):
        configure(batch, env, e)
    batch.reset([env["particles"] for env in envs], [env["pose"] for env in envs])
    rest, pose = batch.particles(2), batch.states()[2].tool_pose
    batch.run_batch([np.zeros((0, 6)), np.zeros((0, 6)), envs[2]["controls"]])  # environment 2 moves
    moved_pose = batch.states()[2].tool_pose
    assert moved_pose != pose
    batch.set_material({"friction_angle_deg": 31.0}, env=2)  # its rest is stale now: a full reset resettles
    settled = []
    settle = batch._settle
    monkeypatch.setattr(batch, "_settle", lambda xs, pending, progress: (settled.append(pending),
                                                                       settle(xs, pending, progress)))
    batch.reset([env["particles"] for env in envs[:2]], [env["pose"] for env in envs[:2]])
    assert settled == [], "environments 0 and 1 rest as cached; the held one is not settled again"
    np.testing.assert_array_equal(batch.particles(2), rest)  # its rest state, restored
    assert batch.states()[2].tool_pose == moved_pose
    states = batch.run_batch([env["controls"] for env in envs[:2]], requires_grad=True)
    assert len(states) == 2 and batch.env_errors == [None] * B
    np.testing.assert_array_equal(batch.particles(2), rest)
    assert (batch.env_stats[2].steps, batch.env_stats[2].simulated_steps) == (0, 0)
    grads = batch.backward_batch([loss_seed(batch.n_particles)] * 2)
    assert len(grads) == 2
    for e in range(2):
        want = together[0][e], together[1][e], together[2][e]
        assert_same((states[e], grads[e], batch.env_stats[e]), want)
    with pytest.raises(ConfigError, match=r"particles must be one value for every environment or a sequence "
                                          r"of 1 to 3 .*length 4"):
        batch.reset([envs[0]["particles"]] * 4)
    with pytest.raises(ConfigError, match="particles for 2 environments but tool_pose for 1"):
        batch.reset([envs[0]["particles"]] * 2, [envs[0]["pose"]])
    with pytest.raises(ConfigError, match=r"grad_x must be a sequence of 1 to 3 .*length 4"):
        batch.backward_batch([loss_seed(batch.n_particles)] * 4)


def test_the_batch_size_is_one_helper_for_simulators_and_stand_ins(batch, alone):
    """`batch_size`: a simulator's ``n_envs``; 1 for a stand-in without one (tests/tasks/stand_in.py)."""
    assert (batch_size(batch), batch_size(alone), batch_size(object())) == (B, 1, 1)


def test_the_gpus_atomic_scatter_gives_the_slabs_result(monkeypatch, envs, together):
    """The scatter a GPU runs (every particle at once, atomic adds: `CELEBI_SCATTER=atomic`), here on
    the CPU's one thread, against the CPU's slab-coloured scatter: the same dig to rounding (the sums
    add in another order), gradients included."""
    monkeypatch.setenv("CELEBI_SCATTER", "atomic")
    atomic = make_sim(case_scene(True), n_envs=B)
    try:
        assert atomic.k.atomic_scatter
        got = run_together(atomic, envs[:B])
    finally:
        atomic.close()
    want = together
    for e in range(B):
        assert_same((got[0][e], got[1][e], got[2][e]), (want[0][e], want[1][e], want[2][e]))
