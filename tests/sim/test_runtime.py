"""`celebi.sim.runtime`: float32 keeps Taichi's advanced optimisations, without which Taichi 1.7
derives wrong float32 reverse-mode kernels; float64 honours ``TI_ADVANCED_OPTIMIZATION``.

Its own file: changing the precision re-initialises Taichi (see test_gradients_f32.py)."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import taichi as ti

from celebi.sim.runtime import ensure_runtime


def reverse_mode_of_squares(dtype) -> np.ndarray:
    """d(Σ c·(v∘v))/dv by Taichi's reverse mode, for v and c drawn at random, over its exact value
    2 c∘v. A distance computed beside the square (as the contact code does) is enough for Taichi 1.7's
    unoptimised float32 reverse mode to give zero."""
    v = ti.Vector.field(3, dtype, shape=16, needs_grad=True)
    y = ti.Vector.field(3, dtype, shape=16, needs_grad=True)

    @ti.func
    def square_beside_a_distance(q):
        d = q.norm() - 0.5  # noqa: F841 (unused: its presence is the trigger)
        return q * q

    @ti.kernel
    def square():
        for i in range(16):
            y[i] = square_beside_a_distance(v[i])

    rng = np.random.default_rng(0)
    values, readout = rng.normal(size=(16, 3)), rng.normal(size=(16, 3))
    v.from_numpy(values)
    y.grad.from_numpy(readout)
    square()
    square.grad()
    return v.grad.to_numpy() / (2.0 * readout * values)


@pytest.mark.parametrize("precision", ["f32", "f64"])
def test_reverse_mode_is_right_in_both_precisions_when_the_suite_compiles_fast(
    precision, monkeypatch, caplog
):
    monkeypatch.setenv("TI_ADVANCED_OPTIMIZATION", "0")  # as tests/conftest.py sets it
    caplog.set_level(logging.WARNING, logger="celebi.sim.runtime")
    ensure_runtime("cpu", precision, deterministic=False)  # so that the next call initialises Taichi
    runtime = ensure_runtime("cpu", precision, deterministic=True)
    optimised = ti.lang.impl.current_cfg().advanced_optimization
    assert optimised == (precision == "f32"), "float32 keeps the optimisations, float64 honours the variable"
    assert ("ignored for float32" in caplog.text) == (precision == "f32")
    np.testing.assert_allclose(reverse_mode_of_squares(runtime.dtype), 1.0, rtol=1e-5)
