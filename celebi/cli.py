"""`celebi`: the offline command line (simulation, rollouts, tasks, benchmarks).

Each command group lives beside the code it drives and is registered here, so this file stays
an index. Hardware and Zenoh commands belong to `celebi-agent`, not here.
"""

from __future__ import annotations

import typer

from celebi.sim.cli import bench_app, sim_app
from celebi.tasks.cli import rollout_command, tasks_app

app = typer.Typer(
    name="celebi",
    help="Celebi offline tools: differentiable soil simulation, skill rollouts, tasks and benchmarks.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.add_typer(sim_app, name="sim")
app.add_typer(bench_app, name="bench")
app.add_typer(tasks_app, name="tasks")
app.command("rollout")(rollout_command)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
