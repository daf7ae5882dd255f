"""The comparison's analysis on constructed runs: paired seeds, a convergence threshold common to all
methods that a stalled run never reaches, the statistics, the ranking by the evaluated loss."""

from __future__ import annotations

import math

import numpy as np
import pytest

from celebi.experiments.convergence import ConvergenceConfig, common_threshold, reached
from celebi.experiments.report import analyse, paired_runs, significance_markdown
from celebi.experiments.stats import describe, paired_test


def _run(task: str, method: str, seed: int, losses: list[float], evaluated: float | None = None,
         floor: float | None = 1e-4, per_epoch_fre: float = 4.0) -> dict:
    best = np.minimum.accumulate(losses)
    records = [{"epoch": i + 1, "loss_m": loss, "best_loss_m": float(b), "rollouts": i + 1,
                "cost_fre": per_epoch_fre * (i + 1), "cpu_time_s": 1.0 * (i + 1), "floor_m": floor}
               for i, (loss, b) in enumerate(zip(losses, best, strict=True))]
    ev = None if evaluated is None else {"draws": 4, "final": {"loss_m": evaluated, "floor_m": 2e-4},
                                         "best": {"loss_m": evaluated}}
    return {"task": task, "method": method, "seed": seed, "records": records, "evaluation": ev}


def test_methods_are_compared_on_the_seeds_all_of_them_finished():
    runs = [_run("excavate-1", "causal", s, [3e-3, 1e-3]) for s in (0, 1, 2)]
    runs += [_run("excavate-1", "cma-es", s, [3e-3, 2e-3]) for s in (0, 1)]
    runs += [_run("level-1", "causal", 0, [2e-3, 1e-3])]          # a task with one method so far
    kept = paired_runs(runs)
    assert sorted((r["task"], r["method"], r["seed"]) for r in kept) == [
        ("excavate-1", "causal", 0), ("excavate-1", "causal", 1),
        ("excavate-1", "cma-es", 0), ("excavate-1", "cma-es", 1), ("level-1", "causal", 0)]


def test_a_stalled_run_does_not_converge_and_the_threshold_is_common_to_all_methods():
    start = 4e-3
    descending = _run("excavate-1", "causal", 0, [start, 3.5e-3, 2.5e-3, 2.4e-3])
    stalled = _run("excavate-1", "rmsprop-0.01", 0, [start, start, start, start])   # old rule: epoch 1
    summary = analyse([descending, stalled], {})
    t = summary["thresholds"]["excavate-1/0"]
    assert t["threshold_m"] == pytest.approx(0.7 * start)              # one number for both methods
    rows = {r["method"]: r for r in summary["rows"]}
    assert rows["causal"]["reached"] == 1 and rows["causal"]["median_cost_to_reach_fre"] == 12.0
    assert rows["rmsprop-0.01"]["reached"] == 0 and rows["rmsprop-0.01"]["median_cost_to_reach_fre"] is None


def test_no_threshold_below_the_noise_floor():
    config = ConvergenceConfig(fraction=0.7)
    assert common_threshold(4e-3, 1e-3, config) == pytest.approx(2.8e-3)
    assert common_threshold(4e-3, 3e-3, config) is None                # the floor is above 0.7 L0
    run = _run("excavate-1", "causal", 0, [4e-3, 1e-3])
    assert reached(run, None) is None                                  # nothing to reach: not measured


def test_spread_is_the_sample_std_with_a_t_interval():
    d = describe([1.0, 2.0, 3.0])
    assert d["std"] == pytest.approx(1.0)                               # ddof 1 (ddof 0 gives 0.816)
    assert d["ci95"] == pytest.approx([2 - 4.302653 / math.sqrt(3), 2 + 4.302653 / math.sqrt(3)], rel=1e-5)
    assert math.isnan(describe([1.0])["std"])


def test_the_paired_test_says_when_it_cannot_be_significant():
    lower = np.linspace(1.0, 2.0, 10)
    ten = paired_test(lower, lower + 0.5)
    assert ten["significant"] and ten["p"] == pytest.approx(2 / 2 ** 10) and ten["median_diff"] == -0.5
    five = paired_test(lower[:5], lower[:5] + 0.5)
    assert five["p"] == pytest.approx(0.0625) and not five["significant"] and not five["reachable"]


def test_methods_are_ranked_by_the_evaluated_loss_and_held_out_seeds_apart():
    # causal's training best is the worst, its loss on fresh draws the best: the ranking follows the latter
    runs = []
    for s in range(6):
        runs.append(_run("excavate-1", "causal", s, [4e-3, 2.0e-3], evaluated=1.5e-3 + 1e-5 * s))
        runs.append(_run("excavate-1", "rmsprop-0.1", s, [4e-3, 1.5e-3], evaluated=2.0e-3 + 2e-5 * s))
    summary = analyse(runs, {"held_out_seeds": [3, 4, 5]})
    assert summary["ranking"] == {"excavate-1/design": ["causal", "rmsprop-0.1"],
                                  "excavate-1/held-out": ["causal", "rmsprop-0.1"]}
    groups = {(r["group"], r["method"]): r["seeds"] for r in summary["rows"]}
    assert groups[("held-out", "causal")] == [3, 4, 5] and groups[("design", "causal")] == [0, 1, 2]
    assert "cannot reach p < 0.05" in significance_markdown(summary)          # three pairs: never significant


def test_a_variant_of_causal_guidance_is_tested_against_each_baseline_and_the_overview_ignores_it():
    """A revised rule is judged against the baselines, not only against the frozen rule it changes."""
    from celebi.experiments.report import overview_markdown

    runs = []
    for s in range(10):
        runs.append(_run("level-1", "causal", s, [4e-3, 3e-3], evaluated=3.0e-3 + 1e-5 * s))
        runs.append(_run("level-1", "causal@gradient-direction", s, [4e-3, 2e-3],
                         evaluated=1.8e-3 + 1e-5 * s))
        for base, value in (("rmsprop-0.1", 2.0e-3), ("rmsprop-0.01", 2.2e-3), ("cma-es", 2.1e-3)):
            runs.append(_run("level-1", base, s, [4e-3, 2e-3], evaluated=value + 2e-5 * s))
    summary = analyse(runs, {"held_out_seeds": list(range(10))})
    pairs = {(t["method"], t["against"]): t for t in summary["tests"]}
    assert set(pairs) == {("causal", b) for b in ("rmsprop-0.1", "rmsprop-0.01", "cma-es",
                                                   "causal@gradient-direction")} | {
        ("causal@gradient-direction", b) for b in ("rmsprop-0.1", "rmsprop-0.01", "cma-es")}
    variant = pairs[("causal@gradient-direction", "cma-es")]
    assert variant["significant"] and variant["median_diff"] < 0
    table = significance_markdown(summary)
    assert "| causal@gradient-direction − cma-es | 10 |" in table
    assert "significant: causal@gradient-direction lower" in table and "significant: causal higher" in table
    overview = overview_markdown([summary | {"folder": "f"}])
    assert "rmsprop-0.1: higher (p 0.002)" in overview and ": lower (" not in overview


def test_the_levelling_phases_are_counted_run_by_run():
    """Epochs per phase, the phase a run mostly sat in, a parameter at its bound, a run ending above its
    best (by more than 0.3 mm): from the epochs' records, for causal levelling runs only, each variant of
    causal guidance (an ablation) on its own row."""
    from celebi.experiments.report import phase_occupancy, phases_markdown

    def levelling(seed: int, phases: list[str], thetas: list[list[float]], losses: list[float],
                  method: str = "causal") -> dict:
        run = _run("level-1", method, seed, losses)
        for record, phase, theta in zip(run["records"], phases, thetas, strict=True):
            record.update(phase=phase, theta=theta,
                          reasons=["move: moves hole_area_m2 down → +", "descend: not causal → still"])
        return run

    runs = [levelling(0, ["Hole Not Filled", "Peak Pushed Back", "Peak Pushed Back"],
                      [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]], [3e-3, 2e-3, 2.5e-3]),      # ends 0.5 mm above
            levelling(5, ["No Holes", "No Holes", "Peak Pushed Back"],
                      [[0.0, 0.0], [0.1, -0.2], [0.2, -0.3]], [3e-3, 2e-3, 2.1e-3]),    # 0.1 mm: not above
            _run("level-1", "rmsprop-0.1", 0, [3e-3, 2e-3, 1e-3]),                       # no phases
            levelling(0, ["Peak Pushed Back"] * 3, [[0.0, 0.0]] * 3, [3e-3, 2e-3, 1e-3],
                      "causal@no-hole-goal")]
    (design, ablated, held_out) = phase_occupancy(runs, held_out={5})
    assert ablated == {"task": "level-1", "group": "design", "method": "causal@no-hole-goal", "runs": 1,
                       "epochs": {"Peak Pushed Back": 3}, "mostly": {"Peak Pushed Back": 1}, "at_bound": {},
                       "ends_above_best": 0}
    assert design == {"task": "level-1", "group": "design", "method": "causal", "runs": 1,
                      "epochs": {"Hole Not Filled": 1, "Peak Pushed Back": 2},
                      "mostly": {"Peak Pushed Back": 1}, "at_bound": {"move": 1}, "ends_above_best": 1}
    assert held_out["group"] == "held-out" and held_out["mostly"] == {"No Holes": 1}
    assert held_out["at_bound"] == {} and held_out["ends_above_best"] == 0
    assert "| level-1 | design | causal | 1 | Peak Pushed Back 2, Hole Not Filled 1 |" in phases_markdown(
        {"phases": [design, held_out]})
    assert phases_markdown({"phases": []}).startswith("No levelling runs")


def test_the_overview_counts_a_task_won_only_when_causal_beats_every_baseline():
    from celebi.experiments.report import overview_markdown

    def summary(task: str, causal_offset: float, folder: str) -> dict:
        """Causal guidance ``causal_offset`` (m) from rmsprop-0.1 on every seed; the other baselines above."""
        runs = []
        for s in range(8):  # seeds 2-7 held out: six pairs can reach p < 0.05
            value = [2.0e-3 + 1e-5 * (s + j) + 3e-6 * s * s for j in range(3)]
            runs.append(_run(task, "causal", s, [4e-3, 2e-3], evaluated=value[0] + causal_offset))
            for j, base in enumerate(("rmsprop-0.1", "rmsprop-0.01", "cma-es")):
                runs.append(_run(task, base, s, [4e-3, 2e-3], evaluated=value[j]))
        return analyse(runs, {"held_out_seeds": list(range(2, 8))}) | {"folder": f"docs/results/{folder}"}

    text = overview_markdown([summary("level-1", +1e-3, "b"), summary("excavate-1", -1e-3, "a"),
                              summary("excavate-2", 0.0, "a")])
    rows = [line for line in text.splitlines() if line.startswith("| excavate") or line.startswith("| level")]
    assert [r.split(" | ")[0] for r in rows] == ["| excavate-1", "| excavate-2", "| level-1"]
    assert rows[0].count("lower (p") == 3 and rows[0].split(" | ")[2].startswith("**")
    assert "rmsprop-0.1: no test" in rows[1] and "higher" not in rows[1]
    assert rows[2].count("higher (p") == 3 and " | b | " in rows[2]
    assert "Of 3 tasks, causal guidance is significantly lower than every baseline on 1 and significantly " \
           "higher than at least one on 1" in text
