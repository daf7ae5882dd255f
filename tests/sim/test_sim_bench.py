"""`celebi sim bench`'s measurement helpers and its report, on synthetic results (no Taichi)."""

from __future__ import annotations

import numpy as np
import pytest

from celebi.sim.config import load_scene
from celebi.sim.sampling import sample_box
from celebi.sim_bench import _differences, render


def test_differences_are_zero_for_the_same_particles_and_see_a_raised_patch():
    """Read on the soil's surface (`SoilSurface`): a 3 cm square of soil raised by 5 mm is a bump of
    5 mm there and nothing elsewhere."""
    scene = load_scene()
    soil = scene.soil
    x, _ = sample_box(soil.box_min, soil.box_max, scene.lattice_spacing, soil.jitter, 0)
    same = _differences(x, x.copy(), scene)
    assert same == {"surface_diff": 0.0, "surface_diff_max": 0.0, "max_displacement_diff": 0.0}
    moved = x.copy()
    patch = np.all(np.abs(x[:, :2] - [0.12, 0.06]) < 0.015, axis=1)
    moved[patch, 2] += 0.005
    d = _differences(moved, x, scene)
    assert d["max_displacement_diff"] == pytest.approx(0.005)
    assert d["surface_diff_max"] == pytest.approx(0.005, abs=0.3e-3)
    assert 0.0 < d["surface_diff"] < 0.005 * 0.1  # a few of the 48 × 24 cells


def _free_air_row(t: float, gradient: float) -> dict:
    return {"forward_s": t, "gradient_s": gradient, "skipped": 10, "particle_steps": 500,
            "checkpoints": 1e6, "surface_diff": 1e-4, "surface_diff_max": 2e-3,
            "max_displacement_diff": 3e-3}


def test_the_report_has_every_figure_and_both_floors():
    memory = [{"steps": s, "substeps": 20, "window": 20, "particles": 100, "fields": 1e6,
               "checkpoints": 1e5 * s, "rss_peak": 3e8, "rss_before": 2e8} for s in (50, 100, 200)]
    results = {
        "mpm3d": {"particles": 8192, "rate": 2e6, "arch": "cpu"},
        "celebi": {"particles": 8192, "rate": 1e6, "arch": "cpu"},
        "grad": {"recorded_s": 1.0, "backward_s": 2.0, "forward_s": 1.0, "substeps": 20, "window": 20,
                 "ratios": [3.0], "ratio": 3.0, "cpu_ratios": [2.9], "cpu_ratio": 2.9,
                 "steps": 10, "kept_steps": 10, "tape_memory_mb": 1024.0, "fields": 50 * 2**20,
                 "tape": 360 * 2**20},
        "grad_lean": {"recorded_s": 1.0, "backward_s": 2.2, "forward_s": 1.0, "substeps": 20, "window": 20,
                      "ratios": [3.2], "ratio": 3.2, "cpu_ratios": [3.1], "cpu_ratio": 3.1,
                      "steps": 10, "kept_steps": 0, "tape_memory_mb": 0.0, "fields": 50 * 2**20, "tape": 0},
        "memory_steps": memory,
        "memory_substeps": memory,
        "free_air": {
            "steps": 10, "particles": 100, "rest_speed": 0.01,
            "full": _free_air_row(2.0, 6.0),
            "skip": _free_air_row(1.0, 3.0),
            "sleep": _free_air_row(0.5, 2.0),
            "run_to_run": {"surface_diff": 5e-5, "surface_diff_max": 1e-3, "max_displacement_diff": 2e-3},
            "perturbed": {"surface_diff": 4e-4, "surface_diff_max": 9e-3, "max_displacement_diff": 7e-3},
            "phases": {"skill": {"steps": 10, "skip": {"skipped": 0, "moving_at_end": 3},
                                 "sleep": {"skipped": 0, "particle_steps": 400}}},
        },
    }
    text = render(results)
    assert "**0.50** | ≥ 0.8" in text
    assert "(tape ≤ 1024 MB: 10 steps kept, 360.0 MB; fields 50.0 MB)" in text
    assert "| **3.00** | ≤ 3 |" in text
    lean = "every step replayed, replay window 20; no tape); median of 3.20; in CPU time 3.10 | **3.20** |"
    assert lean in text
    assert "| every step simulated, run to run | | | | | | 0.05 (1.0) mm | 2.00 mm |" in text
    perturbed = "| every step simulated, soil sampled up to 1 µm away | | | | | | 0.40 (9.0) mm | 7.00 mm |"
    assert perturbed in text
    assert "| 0.5 s (4.00×) | 2.0 s (3.00×) |" in text, "the sleeping row has its gradient's time"
    assert "Paper-scale" not in text


def test_the_batch_block_reads_speed_ups_against_amdahls_bound():
    """A substep whose fixed cost is half of B = 1's can at most double its throughput: with s = 0.5,
    B = 4 is bounded by 1 / (0.5 + 0.125) = 1.6; a measured 1.2× is 75 % of it."""
    from celebi.sim_batch_bench import render as render_batch

    row = lambda B, rate: {  # noqa: E731
        "n_envs": B, "particles": 1440, "substeps": 100 * B, "forward_s": 100 * B / rate,
        "gradient_s": 100 * B / rate, "forward_rate": rate, "gradient_rate": rate,
        "memory_per_env_bytes": 2**20,
    }
    results = {"cpu": {"fixed": {"forward_s": 0.5, "substeps": 100}, "rows": [row(1, 100.0), row(4, 120.0)]}}
    text = render_batch(results, "cpu")
    assert "s = 0.50" in text
    assert "| 4 | 120 | 1.20 | 1.60 | 75% |" in text


def test_batch_sizes_are_checked():
    from celebi.errors import ConfigError
    from celebi.sim_bench import parse_sizes

    assert parse_sizes("1,2,8") == (1, 2, 8)
    for bad in ("", "0,2", "a,b"):
        with pytest.raises(ConfigError, match="--sizes must be comma-separated integers >= 1"):
            parse_sizes(bad)
