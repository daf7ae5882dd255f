"""What a fit reports, as pydantic models that serialise to JSON (and the iterations to CSV)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from pydantic import BaseModel


class IterationRecord(BaseModel):
    """One iteration: the data loss (mean over executions, m), the prior's penalty (m), the
    parameters (physical units) it was evaluated at, and the gradient of the objective per
    normalised unit (None for the last iteration, which takes no step: read forward only)."""

    iteration: int
    loss_m: float
    prior_m: float
    losses_m: list[float]
    values: dict[str, float]
    gradient_z: dict[str, float] | None = None
    wall_s: float


class ProfilePoint(BaseModel):
    value: float
    z: float
    loss_m: float


class ParameterReport(BaseModel):
    """How well the data determine one parameter.

    ``profile``: the data loss with this parameter moved and the others held at the fit.
    ``curvature_m``: d²L/dz² of a parabola through the profile (m per normalised unit²).
    ``half_width``: how far (physical units) the parameter must move from the fit for the loss to
    rise by its sampling noise (`IdentificationResult.loss_noise_m`): changes smaller than this are
    not seen by the data (None: the profile is flat or falls away, i.e. not determined).
    ``determined``: the half-width is under a quarter of the bounds' range."""

    name: str
    unit: str
    lo: float
    hi: float
    start: float
    value: float
    profile: list[ProfilePoint]
    curvature_m: float | None
    half_width: float | None
    determined: bool


class ExecutionReport(BaseModel):
    """One execution's loss (m) at the start values and at the fit, and the floor of its reading."""

    name: str
    loss_start_m: float
    loss_fit_m: float
    floor_m: float | None


class IdentificationResult(BaseModel):
    """A fit of soil parameters to executions: start and fitted values (physical units), the
    iteration at which the objective was lowest (its values are the fit), the floor of a reading
    (mean over executions) and the sampling noise of the loss (a standard deviation, m), every
    iteration, every execution's loss, each parameter's determination, and the settings it ran with."""

    parameters: list[str]
    start: dict[str, float]
    values: dict[str, float]
    best_iteration: int
    loss_start_m: float
    loss_fit_m: float
    floor_m: float | None
    loss_noise_m: float
    iterations: list[IterationRecord]
    executions: list[ExecutionReport]
    reports: dict[str, ParameterReport]
    config: dict
    n_particles: int
    wall_s: float

    def save_json(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.model_dump(mode="json"), indent=2))
        return path

    @classmethod
    def load_json(cls, path: str | Path) -> IdentificationResult:
        return cls.model_validate_json(Path(path).read_text())

    def save_csv(self, path: str | Path) -> Path:
        """The iterations as a table: iteration, loss, prior, each parameter's value and z-gradient."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        names = self.parameters
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["iteration", "loss_m", "prior_m", *names, *(f"dobj_dz_{n}" for n in names), "wall_s"])
            for r in self.iterations:
                w.writerow([r.iteration, f"{r.loss_m:.9g}", f"{r.prior_m:.9g}",
                            *(f"{r.values[n]:.9g}" for n in names),
                            *(f"{r.gradient_z[n]:.9g}" if r.gradient_z else "" for n in names),
                            f"{r.wall_s:.3f}"])
        return path
