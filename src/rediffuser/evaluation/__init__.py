"""Evaluation: one rollout harness for every planner and task (batched episodes, the task's control scheme),
normalized scores with spread over seeds, tables and plots."""

from rediffuser.evaluation.harness import evaluate, rollout_seed, run_episodes
from rediffuser.evaluation.maze2d import evaluate_maze2d
from rediffuser.evaluation.results import summarize_seeds

__all__ = ["evaluate", "evaluate_maze2d", "rollout_seed", "run_episodes", "summarize_seeds"]
