"""Soil identification: fit the model's soil (friction angle, the tool's, walls' and floor's Coulomb
frictions; E and density optionally) to measured executions, by gradient descent through the
simulator, on the height-map yardstick every loss of Celebi reads (docs/identification.md).

- `execution`: what one execution is (soil before, tool path, soil after) and its ``.npz`` file;
- `parameters`: the parameters, their bounds and normalised units;
- `model`: an execution replayed on the model, its loss and gradient;
- `fit`: `IdentifyConfig` and `identify`, the fit and each parameter's loss profile;
- `result`: the JSON-serialisable `IdentificationResult`;
- `synthetic`: executions from a simulated world of known soil; `study`: the documented numbers;
- `plots`, `cli`: figures and ``celebi identify``.
"""

from celebi.identify.execution import Execution, load_execution, save_execution
from celebi.identify.fit import IdentifyConfig, identify
from celebi.identify.parameters import DEFAULT_PARAMETERS, PARAMETERS
from celebi.identify.result import IdentificationResult

__all__ = ["DEFAULT_PARAMETERS", "PARAMETERS", "Execution", "IdentificationResult", "IdentifyConfig",
           "identify",
           "load_execution", "save_execution"]
