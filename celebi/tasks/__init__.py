"""Tasks: the four excavation and four levelling tasks, rollouts of a skill on them, and their plots."""

from celebi.tasks.rollout import (
    RolloutResult,
    default_batch_size,
    expected_rollout,
    make_simulator,
    rollout,
    rollout_many,
    rollout_with_grad,
)
from celebi.tasks.task import DATA_DIR, Task, TaskSpec, list_tasks

__all__ = ["DATA_DIR", "RolloutResult", "Task", "TaskSpec", "default_batch_size", "expected_rollout",
           "list_tasks", "make_simulator", "rollout", "rollout_many", "rollout_with_grad"]
