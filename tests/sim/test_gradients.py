"""Reverse-mode gradients against central finite differences (float64, tiny scene, tool in the soil).

Run one: pytest tests/sim/test_gradients.py -k friction
"""

from __future__ import annotations

import numpy as np
import pytest

from celebi.geometry import Pose

from .conftest import make_sim, tiny_scene

REL_TOL = 0.01


def push_and_tilt(precision: str = "f64", material: dict | None = None, tape_memory_mb: float = 0.0):
    """A 4-step push-and-tilt with the blade 1 cm deep: (simulator, controls, readout c of the loss
    L = Σ c·x_T); each 20-substep step goes through two replay windows of 10: replayed without a tape
    (the memory-lean path), reversed from the tape's rows with one. The soil is not settled, so a
    material finite difference starts from the same state as the gradient."""
    sim = make_sim(
        tiny_scene(
            soil={"settle_steps": 0},
            tool={"position": [0.025, 0.02, 0.02]},
            solver={"replay_window": 10, "tape_memory_mb": tape_memory_mb},
            material=material or {},
        ),
        precision=precision,
    )
    c = np.random.default_rng(0).normal(size=(sim.n_particles, 3))  # a generic linear readout
    u = np.zeros((4, 6))
    u[:, 0] = 0.0008  # 8 cm/s along x
    u[:, 4] = 0.01  # tilting about the blade's width axis
    return sim, u, c


def record(material: dict | None = None, tape_memory_mb: float = 0.0):
    """`push_and_tilt` in float64, its gradient, and the loss function."""
    sim, u, c = push_and_tilt(material=material, tape_memory_mb=tape_memory_mb)

    def loss(controls=u, pose=None) -> float:
        sim.reset(tool_pose=pose)
        return float((c * sim.run(controls).x).sum())

    sim.reset()
    sim.run(u, requires_grad=True)
    grads = sim.backward(grad_x=c)
    return sim, u, loss, grads


@pytest.fixture(scope="module")
def recorded():
    sim, *rest = record()  # sand, the default material; replayed
    yield sim, *rest
    sim.close()


@pytest.fixture(scope="module")
def recorded_clay():
    """The same push in clay that yields under its own weight (σ_Y = 200 Pa < ρgh ≈ 440 Pa) and at the
    blade, so the yield stress acts everywhere. Its steps are reversed from the tape (the default)."""
    sim, *rest = record({"model": "clay", "yield_stress": 200.0}, tape_memory_mb=1024.0)
    yield sim, *rest
    sim.close()


def assert_close(fd: float, ad: float, what: str) -> None:
    assert abs(fd - ad) <= REL_TOL * abs(fd), f"{what}: finite difference {fd:.6g} vs reverse mode {ad:.6g}"


@pytest.mark.parametrize("step,component", [(1, 0), (2, 2), (0, 4)], ids=["dx", "dz", "ry"])
def test_control_gradient_matches_finite_difference(recorded, step, component):
    _, u, loss, grads = recorded
    h = 1e-6
    up, um = u.copy(), u.copy()
    up[step, component] += h
    um[step, component] -= h
    fd = (loss(up) - loss(um)) / (2 * h)
    assert_close(fd, grads.controls[step, component], f"dL/du[{step},{component}]")


@pytest.mark.parametrize("component", [0, 2, 4], ids=["x", "z", "ry"])
def test_initial_pose_gradient_matches_finite_difference(recorded, component):
    sim, u, loss, grads = recorded
    p0, r0 = np.array(sim.scene.tool.position), np.array(sim.scene.tool.rotvec)
    e = np.zeros(6)
    e[component] = 1e-6
    fd = (loss(u, Pose(p0 + e[:3], r0 + e[3:])) - loss(u, Pose(p0 - e[:3], r0 - e[3:]))) / 2e-6
    assert_close(fd, grads.initial_pose[component], f"dL/dpose[{component}]")


@pytest.mark.parametrize(
    "name,h",
    [
        ("friction_angle_deg", 1e-4),
        ("youngs_modulus", 1.0),
        ("poisson_ratio", 1e-5),
        ("density", 1e-2),
    ],
)
def test_material_gradient_matches_finite_difference(recorded, name, h):
    assert_material_gradient(recorded, name, h)


@pytest.mark.parametrize(
    "name,h",
    [("yield_stress", 1e-3), ("youngs_modulus", 1.0), ("poisson_ratio", 1e-5), ("density", 1e-2)],
)
def test_clay_material_gradient_matches_finite_difference(recorded_clay, name, h):
    assert_material_gradient(recorded_clay, name, h)


def test_cohesion_gradient_matches_finite_difference(recorded):
    """At a cohesion of 50 Pa (at 0, the default, tension is cut at the cone's apex: a kink)."""
    sim, u, loss, _ = recorded
    c = np.random.default_rng(0).normal(size=(sim.n_particles, 3))  # the readout of `loss`
    try:
        sim.set_material({"cohesion": 50.0})
        sim.reset()
        sim.run(u, requires_grad=True)
        grads = sim.backward(grad_x=c)
        assert_material_gradient((sim, u, loss, grads), "cohesion", 1e-3)
    finally:
        sim.set_material({"cohesion": 0.0})


def test_clay_control_gradient_matches_finite_difference(recorded_clay):
    _, u, loss, grads = recorded_clay
    h, up, um = 1e-6, u.copy(), u.copy()
    up[1, 0] += h
    um[1, 0] -= h
    assert_close((loss(up) - loss(um)) / (2 * h), grads.controls[1, 0], "clay: dL/du[1,0]")


def assert_material_gradient(recorded, name: str, h: float) -> None:
    sim, u, loss, grads = recorded
    value = getattr(sim.scene.material, name)
    try:
        sim.set_material({name: value + h})
        lp = loss()
        sim.set_material({name: value - h})
        lm = loss()
    finally:
        sim.set_material({name: value})
    assert_close((lp - lm) / (2 * h), grads.material[name], f"{sim.scene.material.model}: dL/d{name}")


def test_backward_leaves_the_final_state_in_place(recorded):
    sim, u, loss, _ = recorded
    sim.reset()
    final = sim.run(u, requires_grad=True).x
    sim.backward(grad_x=np.ones_like(final))
    np.testing.assert_array_equal(sim.particles(), final)


def test_backward_without_recorded_run_is_an_error(recorded):
    from celebi.errors import SimulationError

    sim = recorded[0]
    sim.reset()
    with pytest.raises(SimulationError, match="requires_grad=True"):
        sim.backward(grad_x=np.zeros((sim.n_particles, 3)))


def test_seed_with_wrong_shape_names_the_argument(recorded):
    from celebi.errors import ConfigError

    sim, u = recorded[0], recorded[1]
    sim.reset()
    sim.run(u[:1], requires_grad=True)
    with pytest.raises(ConfigError, match="grad_x"):
        sim.backward(grad_x=np.zeros((3, 3)))


def counted(fn, calls: list):
    """``fn``, with the arguments of each call appended to ``calls``."""

    def wrapper(*args, **kwargs):
        calls.append(args)
        return fn(*args, **kwargs)

    return wrapper


@pytest.mark.slow  # ~1-2 min: three more recorded runs (the kernels are `push_and_tilt`'s)
def test_sparser_checkpoints_and_a_tape_give_the_same_gradients_and_replay_only_what_they_must():
    """checkpoint_every = 3 re-runs steps, to save memory; a tape of 5.5 steps' memory keeps the last
    five of the seven steps whole (a ring: steps 0 and 1 lose their entries to 5 and 6; a checkpoint
    segment half kept, half replayed), to save time, and one of 7.5 steps keeps them all. The gradient
    must not change, the kept steps must not be replayed, and only a replay allocates the window.
    Each step goes through two replay windows of 10 substeps (as in `push_and_tilt`, whose finite
    differences check the windows; the same fields, so no new kernels)."""
    u = np.zeros((7, 6))
    u[:, 0] = 0.0008
    grads, replayed, window_mb = {}, {}, {}
    step_mb = None
    for every, tape in ((1, 0), (3, 0), (3, 5), (1, 7)):
        tape_mb = 0.0 if tape == 0 else (tape + 0.5) * step_mb
        solver = {"checkpoint_every": every, "replay_window": 10, "tape_memory_mb": tape_mb}
        sim = make_sim(tiny_scene(tool={"position": [0.025, 0.02, 0.02]}, solver=solver))
        step_mb = sim.tape_step_bytes / 2**20
        try:
            sim.run(u, requires_grad=True)
            calls = []
            sim.k.substep = counted(sim.k.substep, calls)
            fields = sim.memory_bytes()["fields"]
            grads[every, tape] = (sim.backward(grad_x=np.ones((sim.n_particles, 3))), sim.stats.checkpoints)
            replayed[every, tape] = len(calls)
            window_mb[every, tape] = (sim.memory_bytes()["fields"] - fields) / 2**20
            assert sim.memory_bytes()["tape"] == tape * sim.tape_step_bytes, "entries for 5 steps only"
        finally:
            vars(sim.k).pop("substep", None)  # the kernels outlive the simulator (`kernel_pool`)
            sim.close()
    reference = grads[1, 0][0]
    for key in ((3, 0), (3, 5), (1, 7)):
        g = grads[key][0]
        np.testing.assert_allclose(g.controls, reference.controls, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(g.initial_x, reference.initial_x, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(
            g.material["friction_angle_deg"], reference.material["friction_angle_deg"], rtol=1e-10
        )
    assert (grads[1, 0][1], grads[3, 0][1]) == (7, 3), "7 simulated steps: 7 checkpoints, or 3 with K = 3"
    # steps 2-6 kept: only the segment [0, 1, 2] is re-run to step 1 (20 substeps), and steps 0 and 1
    # are replayed (10 substeps to the last window's start, then 20 into the slots, each)
    assert replayed[3, 5] == 20 + 2 * (10 + 20)
    assert replayed[3, 0] == 2 * 2 * 20 + 7 * (10 + 20), "without a tape every step is replayed"
    assert replayed[1, 7] == 0 and window_mb[1, 7] == 0.0, "a run kept whole needs no replay window"
    assert window_mb[3, 5] > 0.0, "the first replay allocates the window"


def test_friction_gradients_match_finite_differences(recorded):
    """The tool's, the walls' and the floor's Coulomb coefficients, each apart (the floor set
    off the walls' value), against central differences of the same push. They are run-time
    fields: changing them reuses the compiled kernels."""
    sim, u, loss, _ = recorded
    c = np.random.default_rng(0).normal(size=(sim.n_particles, 3))  # the readout of `loss`
    start = {"tool": 0.6, "wall": 0.5, "floor": 0.4}
    kernels = sim.k
    try:
        sim.set_friction(**start)
        assert sim.k is kernels
        sim.reset()
        sim.run(u, requires_grad=True)
        grads = sim.backward(grad_x=c).friction
        h = 1e-5
        for name, value in start.items():
            sim.set_friction(**{name: value + h})
            lp = loss()
            sim.set_friction(**{name: value - h})
            lm = loss()
            sim.set_friction(**{name: value})
            assert abs(grads[name]) > 1e-7, f"dL/dμ_{name} = {grads[name]}: the push should feel it"
            assert_close((lp - lm) / (2 * h), grads[name], f"dL/dμ_{name}")
    finally:
        sim.set_friction(tool=0.5, wall=0.5, floor=0.5)
