"""Fit the model's soil to executions by gradient descent through the simulator.

The objective, in metres of height map:

    J(z) = mean over executions of L1(mean simulated map after, measured map after)
           + prior_weight_m · Σ_p ((z_p − z_p,start) / prior_sigma)²

over the normalised parameters z ∈ [−1, 1] (`celebi.identify.parameters`), started at the
scene's own values. The data term is the task yardstick (`celebi.identify.model`); the prior is
weak by default (0.02 mm at one σ = the whole half-range), enough to keep a parameter the data do
not see where it started instead of letting the sampling noise walk it to a bound. Steps are Adam's
(the gradient's scale differs by orders of magnitude between a friction angle and a wall's
friction; Adam's step is ~``learning_rate`` normalised units whatever the scale), projected onto
the bounds, with the step size decaying to 30 % over the iterations. The result is the iterate
with the lowest objective.

Granular flow is not smooth in its parameters (docs/simulator.md, "avalanche steps"), so the fit
is checked, not trusted: after it, every parameter's loss profile (the data loss along that
parameter, the others at the fit) and the floor of one reading (two samplings of the same start
soil at the fitted soil: the difference no fit can go below) and the loss's own sampling noise say
how well the data determine it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np
from pydantic import Field, field_validator, model_validator
from tqdm.auto import tqdm

from celebi.config_io import ConfigModel
from celebi.errors import ConfigError
from celebi.identify.execution import Execution
from celebi.identify.model import SEED_STRIDE, ExecutionModel, natural_count
from celebi.identify.parameters import DEFAULT_PARAMETERS, PARAMETERS, apply_values, current_values, parameter
from celebi.identify.result import (
    ExecutionReport,
    IdentificationResult,
    IterationRecord,
    ParameterReport,
    ProfilePoint,
)
from celebi.perception.floor import mean_floor
from celebi.perception.loss import l1_loss

ADAM_BETAS = (0.9, 0.999)
LR_FLOOR = 0.3  # the step size decays linearly to this fraction of ``learning_rate``


def check_parameter_names(names):
    """``names`` if they name parameters of `PARAMETERS`, at least one and each once; a `ValueError`
    naming the problem otherwise (the validators of every config that lists parameters)."""
    if not names:
        raise ValueError(f"name at least one parameter of {sorted(PARAMETERS)}")
    for name in names:
        if name not in PARAMETERS:
            raise ValueError(f"unknown parameter {name!r}; allowed: {sorted(PARAMETERS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"a parameter is named twice in {list(names)}")
    return names


class IdentifyConfig(ConfigModel):
    """Settings of a fit.

    ``parameters``: which to fit (`celebi.identify.parameters.PARAMETERS`); ``bounds``: physical
    bounds replacing a parameter's default range; ``prior_sigma`` (normalised units) and
    ``prior_weight_m`` (m of loss at one σ; 0: no prior); ``iterations`` and ``learning_rate``
    (normalised units per step, Adam); ``samplings``: K reconstructions of each start soil whose mean
    map is compared; ``gradient_samplings``: the steps' gradient from the first that many of them only
    (None: all K; the loss, the choice of the best iterate and the floor read all K — steps from a
    cheaper gradient, decisions on the K-mean); ``seed``: of the reconstructions; ``noise_samplings``:
    further reconstructions of each start read at the fit, whose spread of losses is the loss's
    sampling noise (what a parameter's change must beat to be seen, `ParameterReport.half_width`;
    None: max(3, samplings); at least ``samplings``, so that two K-reading means exist);
    ``profile_points`` along ±``profile_span`` normalised units around the fit (0: no profiles);
    ``n_particles``: the model's particle count (None: what the scene's sampling puts under the first
    execution's start surface).
    """

    parameters: tuple[str, ...] = DEFAULT_PARAMETERS
    bounds: dict[str, tuple[float, float]] = Field(default_factory=dict)
    prior_sigma: float = Field(1.0, gt=0.0, le=10.0)
    prior_weight_m: float = Field(2e-5, ge=0.0, le=1e-2)
    iterations: int = Field(15, ge=1, le=500)
    learning_rate: float = Field(0.1, gt=0.0, le=1.0)
    samplings: int = Field(1, ge=1, le=16)
    gradient_samplings: int | None = Field(None, ge=1, le=16)
    seed: int = Field(0, ge=0)
    noise_samplings: int | None = Field(None, ge=1, le=64)
    profile_points: int = Field(5, ge=0, le=21)
    profile_span: float = Field(0.3, gt=0.0, le=2.0)
    n_particles: int | None = Field(None, ge=1)

    @field_validator("parameters")
    @classmethod
    def _known(cls, names: tuple[str, ...]) -> tuple[str, ...]:
        return tuple(check_parameter_names(names))

    @model_validator(mode="after")
    def _bounds(self) -> IdentifyConfig:
        if self.gradient_samplings is not None and self.gradient_samplings > self.samplings:
            raise ValueError(f"gradient_samplings ({self.gradient_samplings}) must be <= samplings "
                             f"({self.samplings}): the gradient is taken over some of the K readings")
        if self.noise_samplings is not None and self.noise_samplings < self.samplings:
            raise ValueError(f"noise_samplings ({self.noise_samplings}) must be >= samplings "
                             f"({self.samplings}): "
                             "the loss's noise is the spread of independent means of K readings")
        for name, (lo, hi) in self.bounds.items():
            if name not in PARAMETERS:
                raise ValueError(f"bounds names unknown parameter {name!r}; allowed: {sorted(PARAMETERS)}")
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"bounds.{name} must be finite with lo < hi, got [{lo}, {hi}]")
            kind = PARAMETERS[name]
            if kind.kind == "friction" and lo < 0:
                raise ValueError(f"bounds.{name}: a Coulomb coefficient is >= 0, got lo = {lo}")
            if name == "friction_angle_deg" and not (0 < lo and hi < 90):
                raise ValueError(f"bounds.{name} must lie inside (0, 90) degrees, got [{lo}, {hi}]")
            if name in ("youngs_modulus", "density") and lo <= 0:
                raise ValueError(f"bounds.{name} must be > 0, got lo = {lo}")
        return self

    @property
    def extra_readings(self) -> int:
        return self.noise_samplings if self.noise_samplings is not None else max(3, self.samplings)

    def range_of(self, name: str) -> tuple[float, float]:
        return tuple(self.bounds.get(name, parameter(name).bounds))


def _to_z(value: float, lo: float, hi: float) -> float:
    return 2.0 * (value - lo) / (hi - lo) - 1.0


def _from_z(z: float, lo: float, hi: float) -> float:
    return lo + (z + 1.0) * (hi - lo) / 2.0


def _check_scene_limits(scene, config: IdentifyConfig) -> None:
    """The stiffest, lightest corner of the bounds must still be a stable scene (CFL)."""
    from celebi.sim.config import with_overrides

    corner = {}
    if "youngs_modulus" in config.parameters:
        corner["youngs_modulus"] = config.range_of("youngs_modulus")[1]
    if "density" in config.parameters:
        corner["density"] = config.range_of("density")[0]
    if corner:
        try:
            with_overrides(scene, material=corner)
        except ConfigError as e:
            raise ConfigError(f"bounds of youngs_modulus / density reach an unstable scene at {corner}: {e}; "
                              "lower bounds.youngs_modulus's upper end or raise bounds.density's lower "
                              "end") from None


class Identification:
    """A fit in progress: the model (a simulator and the executions on it) and the objective."""

    def __init__(self, executions: Sequence[Execution], scene, config: IdentifyConfig, sim=None,
                 runtime: dict | None = None):
        from celebi.sim import Simulator

        if not executions:
            raise ConfigError("identification needs at least one execution")
        _check_scene_limits(scene, config)
        self.config, self.executions = config, list(executions)
        n = config.n_particles
        if sim is not None:
            if n is not None and n != sim.n_particles:
                raise ConfigError(f"n_particles = {n} but the given simulator holds {sim.n_particles}")
            n = sim.n_particles
        elif n is None:
            n = natural_count(self.executions[0], scene, config.seed)
        self.models = [ExecutionModel(e, scene, n, config.samplings, config.seed) for e in self.executions]
        if sim is None:  # K > 1: a batch of environments runs the K reconstructions together
            from celebi.tasks.rollout import default_batch_size

            sim = Simulator(scene, particles=self.models[0].starts[0], particle_volume=scene.particle_volume,
                            n_envs=default_batch_size(config.samplings, n), **(runtime or {}))
        self.sim = sim
        self.n_particles = n
        self.names = config.parameters
        self.ranges = {name: config.range_of(name) for name in self.names}
        held = current_values(self.sim)
        missing = [name for name in self.names if name not in held]
        if missing:
            raise ConfigError(f"the scene's material {self.sim.scene.material.model!r} has no {missing}")
        self.start = {name: held[name] for name in self.names}
        for name, value in self.start.items():
            lo, hi = self.ranges[name]
            if not lo <= value <= hi:
                raise ConfigError(f"the model's {name} = {value} lies outside bounds.{name} = [{lo}, {hi}]")
        self.z_start = np.array([_to_z(self.start[n], *self.ranges[n]) for n in self.names])
        self.maps_start: list[np.ndarray] = []  # each execution's mean simulated map at the start values
        self.maps_fit: list[np.ndarray] = []  # ... and at the fit (set by `run`)

    def values_at(self, z: np.ndarray) -> dict[str, float]:
        return {n: _from_z(float(zi), *self.ranges[n]) for n, zi in zip(self.names, z, strict=True)}

    def prior(self, z: np.ndarray) -> tuple[float, np.ndarray]:
        """The prior's penalty (m) and its gradient per normalised unit."""
        c = self.config
        d = (z - self.z_start) / c.prior_sigma
        return float(c.prior_weight_m * (d @ d)), 2.0 * c.prior_weight_m * d / c.prior_sigma

    def evaluate(self, values: dict[str, float], with_grad: bool = False):
        """Every execution's `Evaluation` at ``values`` (the others as the model holds them)."""
        apply_values(self.sim, values)
        return [m.evaluate(self.sim, with_grad=with_grad, names=self.names,
                           gradient_draws=self.config.gradient_samplings) for m in self.models]

    def objective(self, z: np.ndarray,
                  with_grad: bool = True) -> tuple[float, float, list, np.ndarray | None]:
        """(data loss, prior, evaluations, d(objective)/dz — None without ``with_grad``) at ``z``."""
        values = self.values_at(z)
        evals = self.evaluate(values, with_grad=with_grad)
        k = len(evals)
        loss = sum(e.loss for e in evals) / k
        prior, g_prior = self.prior(z)
        if not with_grad:
            return loss, prior, evals, None
        half = np.array([(self.ranges[n][1] - self.ranges[n][0]) / 2.0 for n in self.names])
        g = np.array([sum(e.gradient[n] for e in evals) / k for n in self.names]) * half
        return loss, prior, evals, g + g_prior

    def run(self, progress: bool = False,
            on_iteration: Callable[[IterationRecord], None] | None = None) -> IdentificationResult:
        c, t0 = self.config, time.perf_counter()
        z = self.z_start.copy()
        m, v = np.zeros_like(z), np.zeros_like(z)
        records: list[IterationRecord] = []
        best = (math.inf, 0, z.copy(), None)
        bar = tqdm(range(c.iterations), desc="identifying", unit="it", disable=not progress, leave=False)
        for it in bar:
            t = time.perf_counter()
            # the last iterate takes no step: it is read forward only (a reverse pass is ~2/3 of a step)
            last = it == c.iterations - 1
            loss, prior, evals, g = self.objective(z, with_grad=not last)
            gradient = None if g is None else {n: float(gi) for n, gi in zip(self.names, g, strict=True)}
            rec = IterationRecord(iteration=it, loss_m=loss, prior_m=prior, losses_m=[e.loss for e in evals],
                                  values=self.values_at(z), gradient_z=gradient,
                                  wall_s=time.perf_counter() - t)
            records.append(rec)
            if it == 0:
                self.maps_start = [e.mean_map for e in evals]
            if on_iteration is not None:
                on_iteration(rec)
            if loss + prior < best[0]:
                best = (loss + prior, it, z.copy(), evals)
            bar.set_postfix(loss_mm=f"{loss * 1e3:.3f}",
                            **{n[:12]: f"{val:.3g}" for n, val in rec.values.items()})
            if last:
                break
            b1, b2 = ADAM_BETAS
            m = b1 * m + (1 - b1) * g
            v = b2 * v + (1 - b2) * g * g
            m_hat, v_hat = m / (1 - b1 ** (it + 1)), v / (1 - b2 ** (it + 1))
            frac = it / max(c.iterations - 2, 1)
            lr = c.learning_rate * (1.0 - (1.0 - LR_FLOOR) * frac)
            z = np.clip(z - lr * m_hat / (np.sqrt(v_hat) + 1e-12), -1.0, 1.0)
        bar.close()
        _, best_it, z_best, evals_best = best
        self.maps_fit = [e.mean_map for e in evals_best]
        values = self.values_at(z_best)
        floors, noise = self.floors(values, evals_best)
        reports = self.profiles(values, z_best, noise)
        start_losses = records[0].losses_m
        executions = [ExecutionReport(name=e.name, loss_start_m=ls, loss_fit_m=ev.loss, floor_m=f)
                      for e, ls, ev, f in zip(self.executions, start_losses, evals_best, floors, strict=True)]
        apply_values(self.sim, values)  # the model holds the fit
        known = [f for f in floors if f is not None]
        return IdentificationResult(
            parameters=list(self.names), start=self.start, values=values, best_iteration=best_it,
            loss_start_m=records[0].loss_m, loss_fit_m=records[best_it].loss_m,
            floor_m=float(np.mean(known)) if known else None, loss_noise_m=noise, iterations=records,
            executions=executions,
            reports=reports, config=c.model_dump(mode="json"), n_particles=self.n_particles,
            wall_s=time.perf_counter() - t0)

    def floors(self, values: dict[str, float], evals) -> tuple[list[float], float]:
        """Each execution's floor at the fitted soil, and the sampling noise of the objective's data
        term (m, a standard deviation).

        The start soil is reconstructed ``noise_samplings`` more ways (other seeds) and read at the
        fit: K + that many readings. The floor of the fit's mean of K maps is `mean_floor` of the
        readings (with K = 1: the mean |Δh| expected between two single readings). The noise is the
        spread of the losses of independent K-reading means, the data term averaged over executions."""
        from celebi.perception.reconstruct import reconstruct_fixed_count

        apply_values(self.sim, values)
        c, floors, losses = self.config, [], []
        for model, ev in zip(self.models, evals, strict=True):
            ex = model.execution
            extra = [reconstruct_fixed_count(ex.heights_before, ex.grid, model.scene, self.n_particles,
                                             c.seed + SEED_STRIDE * (c.samplings + j) + 1)
                     for j in range(c.extra_readings)]
            maps = np.concatenate([ev.maps, model.evaluate(self.sim, starts=extra).maps])
            k = c.samplings
            single = mean_floor(maps)  # of the mean of all; a K-map mean's is larger by √(n / K)
            floors.append(float(single * math.sqrt(len(maps) / k)))
            # losses of the available K-reading means (the fit's own and those of the extra readings)
            groups = [maps[i:i + k] for i in range(0, len(maps) - k + 1, k)]
            losses.append([l1_loss(g.mean(axis=0), ex.heights_after)[0] for g in groups])
        per = np.array([np.mean(ls) for ls in zip(*losses, strict=False)])  # data term per group
        noise = float(np.std(per, ddof=1)) if len(per) >= 2 else float("nan")
        return floors, noise

    def profiles(self, values: dict[str, float], z_fit: np.ndarray,
                 noise: float) -> dict[str, ParameterReport]:
        """Each parameter's data-loss profile around the fit, its curvature and half-width (the move
        that raises the loss by its sampling noise ``noise``)."""
        c = self.config
        reports = {}
        for i, name in enumerate(self.names):
            lo, hi = self.ranges[name]
            points: list[ProfilePoint] = []
            if c.profile_points:
                offsets = np.linspace(-c.profile_span, c.profile_span, c.profile_points)
                zs = np.unique(np.clip(z_fit[i] + offsets, -1.0, 1.0))
                for zi in zs:
                    z = z_fit.copy()
                    z[i] = zi
                    evals = self.evaluate(self.values_at(z))
                    points.append(ProfilePoint(value=_from_z(float(zi), lo, hi), z=float(zi),
                                               loss_m=sum(e.loss for e in evals) / len(evals)))
            curvature = half = None
            if len(points) >= 3:
                a = np.polyfit([p.z - z_fit[i] for p in points], [p.loss_m for p in points], 2)[0]
                curvature = float(2.0 * a)
                if a > 0 and math.isfinite(noise):
                    half = float(math.sqrt(noise / a) * (hi - lo) / 2.0)
            reports[name] = ParameterReport(
                name=name, unit=parameter(name).unit, lo=lo, hi=hi, start=self.start[name],
                value=values[name],
                profile=points, curvature_m=curvature, half_width=half,
                determined=half is not None and half < (hi - lo) / 4.0)
        apply_values(self.sim, values)
        return reports


def identify(executions: Sequence[Execution], scene, config: IdentifyConfig | None = None, *, sim=None,
             runtime: dict | None = None, progress: bool = False,
             on_iteration: Callable[[IterationRecord], None] | None = None) -> IdentificationResult:
    """Fit ``config.parameters`` of ``scene``'s soil to ``executions`` (see the module docstring).

    ``sim``: a simulator of ``scene`` to use (its particle count is the model's; it is left holding
    the fit), else one is built with ``runtime`` (`Simulator`'s arch, precision, deterministic), a batch
    of `celebi.tasks.rollout.default_batch_size` environments for K > 1."""
    fit = Identification(executions, scene, config or IdentifyConfig(), sim=sim, runtime=runtime)
    return fit.run(progress=progress, on_iteration=on_iteration)
