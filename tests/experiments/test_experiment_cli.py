"""Bad input to `celebi optimise`, `celebi experiment` and `celebi causal` is a clear error (exit 2)."""

import pytest
from typer.testing import CliRunner

from celebi.cli import app


@pytest.mark.parametrize("args, message", [
    (["optimise", "--task", "excavate-1", "--method", "adam"], "--method must be one of"),
    (["experiment", "--executor", "dask", "--out", "{tmp}"], "--executor must be"),
    (["experiment", "--arch", "gpu", "--out", "{tmp}"], "--arch must be 'auto', 'cpu' or 'cuda', got 'gpu'"),
    (["optimise", "--task", "excavate-1", "--arch", "metal"], "--arch must be 'auto', 'cpu' or 'cuda'"),
    (["experiment", "--methods", "causal,adam", "--out", "{tmp}"], "unknown method 'adam'"),
    (["experiment", "--tasks", "dig-9", "--out", "{tmp}"], "unknown task 'dig-9'"),
    (["experiment", "--seeds", "a-b", "--out", "{tmp}"], "--seeds must be like"),
    (["experiment", "--profile", "gpu-farm", "--out", "{tmp}"], "unknown profile 'gpu-farm'"),
    (["causal", "--task", "excavate-1", "--betas", "-1,0.5,1"], "must contain 0.0"),
    (["causal", "--task", "excavate-1", "--betas", "-1,x,1"], "--betas must be comma-separated"),
    (["causal", "--task", "excavate-1", "--samples", "1"], "samples"),
])
def test_bad_input_names_the_option(tmp_path, args, message):
    result = CliRunner().invoke(app, [a.replace("{tmp}", str(tmp_path / "exp")) for a in args])
    assert result.exit_code == 2, result.output
    assert message in result.output
