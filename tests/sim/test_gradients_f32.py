"""Float32 gradients agree with float64 ones: the finite-difference tests run in float64, and a
kernel change can break the float32 adjoint alone (Taichi compiles each precision separately).

Its own file: changing the precision re-initialises Taichi, which would invalidate the float64
simulators that tests/sim/test_gradients.py shares across its tests.
"""

from __future__ import annotations

import numpy as np

from .test_gradients import push_and_tilt


def gradients(precision: str):
    sim, u, c = push_and_tilt(precision)
    try:
        sim.reset()
        sim.run(u, requires_grad=True)
        return sim.backward(grad_x=c)
    finally:
        sim.close()


def test_float32_gradients_agree_with_float64():
    g64, g32 = gradients("f64"), gradients("f32")
    a, b = g64.controls.ravel(), g32.controls.ravel()
    cosine = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    assert cosine > 0.999, f"control gradients: cosine {cosine:.6f} between float32 and float64"
    for name, value in g64.material.items():
        assert abs(g32.material[name] - value) <= 0.02 * abs(value), (
            f"dL/d{name}: float32 {g32.material[name]:.6g} vs float64 {value:.6g}"
        )
