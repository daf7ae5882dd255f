"""A fit with its report folder: the one way `celebi identify fit` and `celebi-agent calibrate soil`
fit executions and show the result.

``out`` receives ``result.json`` (the `IdentificationResult`), ``iterations.jsonl`` (one line per
iteration, written as the fit goes), ``iterations.csv``, ``maps.png`` (measured vs simulated height
maps at the start values and at the fit), ``profiles.png`` (each parameter's loss profile) and
``history.png``; the summary (each parameter from start to fit with how well it is determined, the
loss before and after with its floor and noise) is said through ``echo``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

from celebi.identify.execution import Execution
from celebi.identify.fit import Identification, IdentifyConfig
from celebi.identify.result import IdentificationResult


def fit_and_report(executions: Sequence[Execution], scene, config: IdentifyConfig, out: Path, *,
                   runtime: dict | None = None, echo: Callable[[str], None] = print) -> IdentificationResult:
    """Fit ``config.parameters`` of ``scene``'s soil to ``executions``, writing the report into ``out``."""
    from celebi.identify.plots import save_maps_png, save_result_figures

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    live = out / "iterations.jsonl"
    live.write_text("")

    def on_iteration(record) -> None:
        with live.open("a") as f:
            f.write(json.dumps(record.model_dump(mode="json")) + "\n")

    fit = Identification(list(executions), scene, config, runtime=runtime)
    result = fit.run(progress=True, on_iteration=on_iteration)
    result.save_json(out / "result.json")
    result.save_csv(out / "iterations.csv")
    save_maps_png(out / "maps.png", list(executions), fit.maps_start, fit.maps_fit, result)
    save_result_figures(result, out)
    for name in result.parameters:
        rep = result.reports[name]
        width = "not determined" if rep.half_width is None else f"±{rep.half_width:.3g} {rep.unit}"
        echo(f"{name}: {rep.start:.4g} → {rep.value:.4g} {rep.unit} ({width})")
    floor = "" if result.floor_m is None else f", floor {result.floor_m * 1e3:.3f} mm"
    echo(f"L1 {result.loss_start_m * 1e3:.3f} → {result.loss_fit_m * 1e3:.3f} mm{floor}, loss noise "
         f"{result.loss_noise_m * 1e3:.3f} mm; wrote {out}")
    return result
