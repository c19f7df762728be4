"""Evaluation: batched rollouts of any planner, normalized scores with spread over seeds, tables and plots."""

from rediffuser.evaluation.maze2d import evaluate_maze2d
from rediffuser.evaluation.results import summarize_seeds

__all__ = ["evaluate_maze2d", "summarize_seeds"]
